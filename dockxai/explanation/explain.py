"""Explain one decision: a fitted model at one raw state, every action it drives, beside the agent."""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from dockxai import ACTION_COLUMNS
from dockxai.explanation.models import ExplainableModel, as_explainable
from dockxai.explanation.results import (
    ActionExplanation,
    ShapleyAttribution,
    StateExplanation,
)
from dockxai.explanation.shapley import DEFAULT_MAX_ROWS, exact_shapley
from dockxai.trees.structure import prediction_bounds

Agent = Callable[[np.ndarray], np.ndarray]
"""The agent as a function: raw states (n, 9) -> normalized actions (n, 5) in ACTION_COLUMNS order,
e.g. `dockxai.agent.policy.load_policy().policy.act`."""


def eq_229_importance(gradient: np.ndarray, state: np.ndarray) -> np.ndarray:
    """Thesis eq. 2.29 at one state: `I_f = a_f x_f / sum_j |a_j x_j|` (d,), NaN if every a_j x_j is 0.

    `gradient` is `a`: the leaf's raw-unit coefficients for a linear leaf (for a nonlinear model,
    the gradient of its output, which is the same thing for a linear leaf).
    """
    contribution = np.asarray(gradient, dtype=np.float64) * np.asarray(state, dtype=np.float64)
    total = math.fsum(np.abs(contribution))
    if total == 0:
        return np.full(contribution.shape, np.nan)
    return contribution / total


def explain_state(
    model: Any,
    state: np.ndarray | Mapping[str, float],
    *,
    background: np.ndarray | None = None,
    agent: Agent | None = None,
    actions: Sequence[str] | None = None,
    label: str | None = None,
    agent_actions: Sequence[str] = ACTION_COLUMNS,
    max_rows: int = DEFAULT_MAX_ROWS,
) -> StateExplanation:
    """Explain `model` at one raw `state` for every action it drives (or just `actions`).

    model: a fitted LMT, ORT or NNRT estimator (a DAgger tree is one of these), or anything
        `as_explainable` accepts; pass `as_explainable(model)` when explaining many states, so
        that the raw-unit tree is built once.
    state: the raw state, (n_features,) in the model's feature order or a mapping name -> value.
    background: raw states (n, n_features), e.g. `background_sample` of the training split; with
        it each action gets exact Shapley values of the model's (unclipped) prediction, one
        batched predict of 2^d * n rows for all actions at once. None skips them.
    agent: states -> actions in `agent_actions` order; gives each action's agent value.
    label: the model's name in the output, e.g. "ort:f3:3" (default: its kind).
    One action in `actions` also names the action of a single-output model fitted on unnamed
    targets.
    """
    single = actions[0] if actions is not None and len(actions) == 1 else None
    explainable: ExplainableModel = as_explainable(model, action=single)
    names = explainable.feature_names
    state = _state_vector(state, names)
    chosen = tuple(explainable.output_names if actions is None else actions)
    unknown = [a for a in chosen if a not in explainable.output_names]
    if unknown:
        raise ValueError(f"the model drives {', '.join(explainable.output_names)}; it cannot explain "
                         f"{', '.join(unknown)}")
    prediction = np.asarray(explainable.predict(state[None, :]), dtype=np.float64).reshape(-1)
    shapley = None
    if background is not None:
        background = np.asarray(background, dtype=np.float64)
        if background.ndim != 2 or background.shape[1] != len(names):
            raise ValueError(f"background must be (n, {len(names)}) raw states, got shape {background.shape}")
        shapley = exact_shapley(explainable.predict, state, background, max_rows=max_rows)
    agent_row = None
    if agent is not None:
        agent_row = np.asarray(agent(state[None, :]), dtype=np.float64).reshape(-1)
        if agent_row.shape[0] != len(agent_actions):
            raise ValueError(f"the agent gave {agent_row.shape[0]} actions, expected {len(agent_actions)} "
                             f"({', '.join(agent_actions)})")
    explained = []
    for action in chosen:
        k = explainable.output_names.index(action)
        local = explainable.local_model(state, k)
        attribution = None
        if shapley is not None:
            attribution = ShapleyAttribution(values=tuple(shapley.values[k].tolist()),
                                             base_value=float(shapley.base_value[k]),
                                             prediction=float(shapley.prediction[k]),
                                             n_background=shapley.n_background)
        agent_value = None
        if agent_row is not None and action in agent_actions:
            agent_value = float(agent_row[list(agent_actions).index(action)])
        importance = None if local.gradient is None else tuple(eq_229_importance(local.gradient, state).tolist())
        explained.append(ActionExplanation(
            action=action, model=label or explainable.kind, kind=explainable.kind, feature_names=names,
            state=tuple(state.tolist()), prediction=float(prediction[k]), path=local.path, leaf=local.leaf,
            importance=importance, importance_basis=local.importance_basis, shapley=attribution,
            agent_action=agent_value, bounds=prediction_bounds(model)))
    return StateExplanation(model=label or explainable.kind, kind=explainable.kind, feature_names=names,
                            state=tuple(state.tolist()), actions=tuple(explained))


def parse_state(text: str, feature_names: Sequence[str]) -> np.ndarray:
    """A raw state from 'x_tilde=12.5,y_tilde=-3,...' (every feature once, any order) -> (d,).

    Raises ValueError naming the missing, unknown, repeated or unreadable entries.
    """
    values: dict[str, float] = {}
    for part in filter(None, (p.strip() for p in text.split(","))):
        match = re.fullmatch(r"([A-Za-z_]\w*)\s*=\s*(\S+)", part)
        if not match:
            raise ValueError(f"state entry {part!r} is not NAME=VALUE, e.g. d_obs=12.5")
        name, number = match.groups()
        if name in values:
            raise ValueError(f"state names {name} twice; give each state once")
        try:
            values[name] = float(number)
        except ValueError:
            raise ValueError(f"state {name}={number!r} is not a number") from None
    return _state_vector(values, feature_names)


def _state_vector(state: np.ndarray | Mapping[str, float], names: Sequence[str]) -> np.ndarray:
    if isinstance(state, Mapping):
        missing = [n for n in names if n not in state]
        unknown = [n for n in state if n not in names]
        if missing or unknown:
            problems = []
            if missing:
                problems.append(f"missing {', '.join(missing)}")
            if unknown:
                problems.append(f"unknown {', '.join(map(str, unknown))}")
            raise ValueError(f"state has {'; '.join(problems)}; give every one of {', '.join(names)}")
        state = np.array([float(state[n]) for n in names])
    vector = np.array(state, dtype=np.float64)  # an owned, writable copy (torch agents warn on read-only rows)
    if vector.shape != (len(names),):
        raise ValueError(f"state must hold {len(names)} values ({', '.join(names)}), got shape {vector.shape}")
    if not np.all(np.isfinite(vector)):
        bad = [n for n, v in zip(names, vector) if not np.isfinite(v)]
        raise ValueError(f"state values must be finite; {', '.join(bad)} are not")
    return vector
