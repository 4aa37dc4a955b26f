"""Interpretable regression trees with linear leaves, their shared node arrays and exporters.

Learners are imported on first use, so that loading one (e.g. an LMT) never imports another's
dependencies (NNRT needs torch).
"""

from importlib import import_module
from typing import Any

from dockxai.trees.export import export_graphviz, export_text, load_model, save_model
from dockxai.trees.structure import LEAF, TreeArrays

_LEARNERS = {
    "LinearModelTreeRegressor": "dockxai.trees.lmt",
    "OptimalTreeRegressor": "dockxai.trees.ort",
    "NNRTRegressor": "dockxai.trees.nnrt",
}

__all__ = [
    "LEAF",
    "TreeArrays",
    "save_model",
    "load_model",
    "export_text",
    "export_graphviz",
    *_LEARNERS,
]


def __getattr__(name: str) -> Any:
    if name in _LEARNERS:
        return getattr(import_module(_LEARNERS[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
