"""Interpretable regression trees with linear leaves, their shared node arrays and exporters.

A library: it imports nothing of the pipeline (dataset, storage, stages, evaluation). Learners
are imported on first use through the registry of model kinds (`dockxai.trees.kinds`), so that
loading one (e.g. an LMT) never imports another's dependencies (NNRT needs torch).
"""

from importlib import import_module
from typing import Any

from dockxai.trees.export import export_graphviz, export_text, load_model, save_model
from dockxai.trees.kinds import MODEL_KINDS, estimator_names, model_class, register_kind
from dockxai.trees.structure import LEAF, TreeArrays, clip_to_bounds, prediction_bounds

__all__ = [
    "LEAF",
    "MODEL_KINDS",
    "TreeArrays",
    "save_model",
    "load_model",
    "export_text",
    "export_graphviz",
    "prediction_bounds",
    "clip_to_bounds",
    "model_class",
    "register_kind",
    "LinearModelTreeRegressor",
    "OptimalTreeRegressor",
    "NNRTRegressor",
]


def __getattr__(name: str) -> Any:
    modules = estimator_names()
    if name in modules:
        return getattr(import_module(modules[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
