"""DAgger with VIPER-style weights: trees that learn on the states they visit themselves.

Plain imitation fits on the states the expert visits. A small tree errs a little, the errors
compound, and the tree drives into states the expert never visits and where it has no data.
DAgger (Ross, Gordon and Bagnell 2011) closes that gap by aggregation:

    iteration 0:  fit the learner on the initial dataset (the expert's own episodes)
    iteration i:  roll out the mixture policy: at each vessel-step the expert acts with
                  probability beta**i, the current learner otherwise
                  label every visited state with the expert's deterministic action
                  append the labelled episodes to the aggregate and refit on all of it
                  judge the new learner in closed loop on fixed validation starts

and keeps the best iteration by closed loop (fewest collisions, then most docked, then shortest
mean time to dock; an adversarial run also judges every iteration near the failures its searches
found, `select_iteration`). VIPER (Bastani, Pu and Solar-Lezama 2018) also weights each state by how
much the outcome depends on the action there (`dockxai.distillation.criticality`).

Bookkeeping: new episodes go to train or validation whole (by episode); the test split stays the
initial dataset's, so offline numbers of every iteration compare. Iteration 0 is fitted
unweighted (it is plain imitation, the comparison arm); weights apply from iteration 1 on.
Every iteration refits on the aggregate, from scratch as DAgger's definition does, unless
`warm_start`: then an estimator with a `warm_start` parameter (the ORT) starts its search from
the last iteration's model. `max_rows` caps the rows a fit sees (the aggregate grows by an
iteration's episodes each time): a larger training split is subsampled, the weights kept in the
draw (`capped_rows`). Estimators whose `fit` takes no `sample_weight` (ORT, LMT) get the weights
by weighted resampling of the training rows (with replacement, seeded; as many draws as rows).

The loop is generic over its parts: an expert (states -> actions, deterministic), a `Learner`
(one model per action, or one for all), and an `Environment` that draws starts and rolls out N
vessels from them (`DockingEnvironment` in `dockxai.distillation.docking`; a toy in the tests).
Every random choice comes from `numpy.random.SeedSequence([seed, stream, iteration])`, so a run
can stop after any iteration and continue from its `DaggerState` (aggregate, table rows and
models so far) with the same result: `dagger(..., on_iteration=save)` hands the state out after
every iteration, `dagger(..., resume=state)` continues from it.

`dagger(..., task_map=...)` and `Learner(task_map=...)` take a parallel map (`TaskMap`, e.g. one
that runs its tasks on a Dask cluster): the models of an iteration are then fitted as one task
each, and the closed-loop validation rolls out in tasks of `EPISODES_PER_TASK` starts (when the
environment can `split` its starts; without a map, the same chunks roll out here), with the same
results. The mixture rollouts stay in this process: one random stream chooses between expert and
learner for every vessel at once.
"""

from __future__ import annotations

import copy
import inspect
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
import pandas as pd
from joblib import Parallel, delayed
from sklearn.base import clone
from sklearn.utils.validation import has_fit_parameter

from dockxai.distillation.criticality import normalise_weights
from dockxai.evaluation.closed_loop import outcome_summary, run_chunks
from dockxai.evaluation.metrics import regression_scores
from dockxai.simulation.rollout import Rollout
from dockxai.trees.structure import clip_to_bounds, prediction_bounds

if TYPE_CHECKING:
    from dockxai.parallel import TaskMap

Policy = Callable[[np.ndarray], np.ndarray]
"""States (N, n_states) -> actions (N, n_actions)."""

SPLITS = ("train", "validation", "test")
WEIGHTINGS = ("none", "criticality", "proximity")
AGENT_SOURCE = "agent"
"""`source` of the initial dataset's rows; later rows have "iteration i"."""

# Random streams: each purpose and iteration draws from its own SeedSequence.
_STARTS, _MIXTURE, _SPLIT, _FIT, _WEIGHTS, _VALIDATION, _FAILURES = range(7)
_LABEL_BATCH = 65536
EPISODES_PER_TASK = 250
"""Validation starts that one task of a mapped closed loop rolls out."""



@dataclass(frozen=True)
class DaggerConfig:
    """Settings of one DAgger run; every field is worth recording in provenance."""

    iterations: int = 20
    """DAgger iterations after iteration 0 (the plain fit on the initial dataset). A learner of
    fixed capacity need not settle: once the expert's share has decayed its closed-loop rates can
    swing between iterations, and more iterations give the choice of the kept one more candidates."""
    episodes: int = 100
    """New episodes rolled out per iteration."""
    seconds: int = 1000
    """Length of every new episode (s, 1 Hz), and of the validation episodes unless
    `validation_seconds` is given."""
    validation_seconds: int | None = None
    """Length of the closed-loop validation episodes (s); None: `seconds`."""
    beta: float = 0.5
    """The expert acts with probability beta**i at each vessel-step of iteration i (0: never)."""
    validation_episodes: int = 200
    """Closed-loop validation starts, the same for every iteration (not the evaluation starts)."""
    validation_fraction: float = 1.0 / 17.0
    """Share of each iteration's new episodes in the validation split; the rest train. The
    default keeps collect's 80 : 5 train : validation ratio."""
    weighting: str = "none"
    """State weights from iteration 1: "none", "criticality" or "proximity" (see criticality.py)."""
    warm_start: bool = False
    """Refit each iteration's models from the last iteration's (estimators with a `warm_start`
    parameter); False: from scratch, as DAgger's definition does."""
    max_rows: int | None = None
    """Most training rows a fit sees: a larger training split is subsampled to this many, drawn
    in proportion to the weights (`capped_rows`); None: every row."""
    adversarial: float = 0.0
    """Share of each iteration's new episodes that start where the current models fail: the
    environment's `failure_starts` searches for failures (`adversarial_budget` rollouts) and draws
    starts near them; the rest are random starts. 0: all random (plain DAgger). With a share, the
    kept iteration is also judged near failures (`failure_validation`)."""
    adversarial_budget: int = 256
    """Rollouts of each iteration's failure search (with `adversarial` > 0)."""
    evaluate_expert: bool = True
    """Also roll out the expert on the validation starts (its rates, for reference)."""
    seed: int = 0
    """Seed of the starts, mixture choices, splits, resampling and weights."""

    def __post_init__(self) -> None:
        def whole(name: str, low: int) -> None:
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < low:
                raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")

        whole("iterations", 0)
        whole("episodes", 1)
        whole("seconds", 1)
        whole("validation_episodes", 1)
        if self.validation_seconds is not None:
            whole("validation_seconds", 1)
        whole("seed", 0)
        if self.max_rows is not None:
            whole("max_rows", 1)
        whole("adversarial_budget", 1)
        if not 0.0 <= self.adversarial <= 1.0:
            raise ValueError(f"adversarial must be in [0, 1], got {self.adversarial!r}")
        if not 0.0 <= self.beta <= 1.0:
            raise ValueError(f"beta must be in [0, 1], got {self.beta!r}")
        if not 0.0 <= self.validation_fraction < 1.0:
            raise ValueError(f"validation_fraction must be in [0, 1), got {self.validation_fraction!r}")
        if self.weighting not in WEIGHTINGS:
            raise ValueError(f"unknown weighting '{self.weighting}'; valid: {', '.join(WEIGHTINGS)}")

    @property
    def judged_seconds(self) -> int:
        """Length of the closed-loop validation episodes (s)."""
        return self.seconds if self.validation_seconds is None else self.validation_seconds

    def expert_probability(self, iteration: int) -> float:
        """Probability that the expert acts at a vessel-step of `iteration` (>= 1): beta**i."""
        return float(self.beta**iteration)


class Environment(Protocol):
    """Where episodes happen: draws starts and rolls out N vessels from them, batched."""

    state_columns: tuple[str, ...]
    action_columns: tuple[str, ...]
    pose_columns: tuple[str, ...]
    """Columns of `Rollout.poses` copied into the episodes table (may be empty)."""

    def sample_starts(self, rng: np.random.Generator, n: int) -> Any:
        """n starts, in whatever form `rollout` takes."""

    def rollout(self, controller: Policy, starts: Any, seconds: int, *, record: bool = True,
                on_step: Callable[[int], None] | None = None) -> Rollout:
        """Drive every start for `seconds` steps; with `record`, `states`, `alive` (and `poses`)
        are filled; `collided`, `docked` and `time_to_dock` always."""

    def weigh(self, kind: str, rows: pd.DataFrame, expert: Policy, rng: np.random.Generator) -> np.ndarray:
        """Raw, non-negative importance of each row's state (`kind` one of WEIGHTINGS but "none")."""

    # Optional: `split(starts, size)`, the starts in consecutive chunks of at most `size`, lets
    # a mapped closed loop roll them out in tasks. With `DaggerConfig.adversarial` > 0:
    # `failure_starts(controller, rng, n, seconds, budget) -> (starts, found)`, n starts where
    # the controller fails and a dict of what the search found (rollouts, failures, basins),
    # `join(list of starts)`, several sets of starts as one, and `starts_of(rows)`, the starts of
    # episodes read back from their rows at t = 0.


@dataclass(frozen=True)
class DaggerProgress:
    """A progress report: `completed` of `total` units of `phase` in `iteration`."""

    iteration: int
    phase: str
    """"expert", "rollout", "falsify", "label", "weights", "fit", "validate" or (after the last
    iteration of an adversarial run) "near failures"."""
    completed: int
    total: int


ProgressCallback = Callable[[DaggerProgress], None]


# ---------------------------------------------------------------------------------------------
# The learner: one model per action (or one for all), and the controller they make


class ModelController:
    """The fitted models as one policy: states (N, n_states) -> actions (N, n_actions) in [-1, 1].

    A dockxai tree is evaluated through its raw-unit node arrays (`raw_tree()`), any other
    estimator through `predict`, fed a named frame if it was fitted on one: the controller runs
    once per simulated second, where the input checks of `predict` would dominate.
    """

    def __init__(self, models: dict[str, Any], state_columns: Sequence[str], action_columns: Sequence[str]) -> None:
        self.models = models
        self.state_columns = list(state_columns)
        self.action_columns = list(action_columns)
        self._predictors = {key: _predictor(model) for key, model in models.items()}

    def raw_predict(self, states: np.ndarray) -> np.ndarray:
        """The models' predictions (N, n_actions) before the clip to [-1, 1], as the offline metrics
        see them (an ORT's within its training targets)."""
        states = np.asarray(states, dtype=float)
        if "all" in self._predictors:
            return self._predictors["all"](states).reshape(len(states), -1)
        return np.column_stack([self._predictors[a](states).reshape(len(states)) for a in self.action_columns])

    def __call__(self, states: np.ndarray) -> np.ndarray:
        return np.clip(self.raw_predict(states), -1.0, 1.0)


def _predictor(model: Any) -> Callable[[np.ndarray], np.ndarray]:
    for name in ("raw_tree", "raw_tree_"):  # `raw_tree_` is the name of earlier releases
        raw_tree = getattr(model, name, None)
        if callable(raw_tree):
            tree, bounds = raw_tree(), prediction_bounds(model)  # an ORT's clip to its targets
            return lambda X: clip_to_bounds(np.asarray(tree.predict(X), dtype=float), bounds)
    names = getattr(model, "feature_names_in_", None)
    if names is not None:
        columns = list(names)
        return lambda X: np.asarray(model.predict(pd.DataFrame(X, columns=columns)), dtype=float)
    return lambda X: np.asarray(model.predict(X), dtype=float)


@dataclass
class Learner:
    """Fits the models of one iteration on the aggregate.

    `make(target)` returns a new unfitted estimator for `target`: an action name, or "all" when
    `joint` (one multi-output model for every action, e.g. the LMT). An estimator whose `fit`
    takes `X_val, y_val` (the ORT with cp="auto") gets the validation split; one that takes
    `sample_weight` gets the weights, the others a weighted resample of the training rows.
    """

    make: Callable[[str], Any]
    joint: bool = False
    frames: bool = True
    """Fit on named frames (the models then record the state and action names) or on arrays."""
    n_jobs: int = 1
    """Models of one iteration fit in parallel over this many processes (joblib)."""
    task_map: TaskMap | None = None
    """Or one task per model through this parallel map (then `n_jobs` has no effect)."""

    def fit(self, train: pd.DataFrame, validation: pd.DataFrame, state_columns: Sequence[str],
            action_columns: Sequence[str], weights: np.ndarray | None, rng: np.random.Generator, *,
            previous: dict[str, Any] | None = None, max_rows: int | None = None) -> dict[str, Any]:
        """Models keyed by action (or "all"), fitted on `train` with optional row `weights` (mean 1).

        `previous` (the last iteration's models, same keys): an estimator with a `warm_start`
        parameter is refitted from a copy of its previous model with warm_start on, so its search
        begins where the last fit ended. `max_rows`: a larger `train` is subsampled to that many
        rows first (see `capped_rows`).
        """
        targets = ["all"] if self.joint else list(action_columns)
        estimators = {target: self._estimator(target, None if previous is None else previous.get(target))
                      for target in targets}
        if max_rows is not None and len(train) > max_rows:
            chosen, weights = capped_rows(len(train), weights, max_rows, rng)
            train = train.iloc[chosen]
        resample = None
        if weights is not None and not all(has_fit_parameter(e, "sample_weight") for e in estimators.values()):
            resample = weighted_resample(weights, rng)
        columns = [*state_columns, *action_columns]  # all that the fits read
        shared = (train[columns], validation[columns], weights, resample)
        arguments = [(estimators[t], list(state_columns), list(action_columns) if t == "all" else t, self.frames)
                     for t in targets]
        if self.task_map is not None:
            fitted = list(self.task_map(_fit_one, arguments, shared=shared, name="dagger-fit"))
        elif self.n_jobs == 1:
            fitted = [_fit_one(*shared, *a) for a in arguments]
        else:
            fitted = Parallel(n_jobs=self.n_jobs)(delayed(_fit_one)(*shared, *a) for a in arguments)
        return dict(zip(targets, fitted))

    def _estimator(self, target: str, previous: Any) -> Any:
        fresh = self.make(target)
        if previous is None or "warm_start" not in fresh.get_params() or type(previous) is not type(fresh):
            return fresh
        warm = copy.deepcopy(previous)
        warm.set_params(**{**fresh.get_params(), "warm_start": True})
        return warm


def capped_rows(n_rows: int, weights: np.ndarray | None, max_rows: int,
                rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray | None]:
    """`max_rows` of `n_rows` training rows (sorted indices) and the weights the fit then takes,
    keeping the weighted distribution of the rows: unweighted, a uniform draw without replacement;
    weighted, a draw with replacement in proportion to the weights, which are then all equal
    (None), as `weighted_resample` draws but fewer."""
    if weights is None:
        return np.sort(rng.choice(n_rows, size=max_rows, replace=False)), None
    weights = np.asarray(weights, dtype=float)
    return np.sort(rng.choice(n_rows, size=max_rows, replace=True, p=weights / weights.sum())), None


def weighted_resample(weights: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Row indices drawn with replacement with probability proportional to `weights`, as many as rows."""
    weights = np.asarray(weights, dtype=float)
    return np.sort(rng.choice(len(weights), size=len(weights), replace=True, p=weights / weights.sum()))


def _fit_one(train: pd.DataFrame, validation: pd.DataFrame, weights: np.ndarray | None, resample: np.ndarray | None,
             estimator: Any, state_columns: list[str], target: str | list[str], frames: bool) -> Any:
    def data(rows: pd.DataFrame) -> tuple[Any, Any]:
        X, y = rows[state_columns].reset_index(drop=True), rows[target].reset_index(drop=True)
        return (X, y) if frames else (X.to_numpy(dtype=float), y.to_numpy(dtype=float))

    options: dict[str, Any] = {}
    if weights is not None and resample is None:
        options["sample_weight"] = np.asarray(weights, dtype=float)
    if "X_val" in inspect.signature(estimator.fit).parameters and not validation.empty:
        options.update(zip(("X_val", "y_val"), data(validation)))
    return estimator.fit(*data(train if resample is None else train.iloc[resample]), **options)


def sklearn_learner(estimator: Any, *, joint: bool = False, frames: bool = True, n_jobs: int = 1) -> Learner:
    """A Learner that clones `estimator` (unfitted, with its parameters) for every target."""
    return Learner(lambda target: clone(estimator), joint=joint, frames=frames, n_jobs=n_jobs)


# ---------------------------------------------------------------------------------------------
# The mixture policy


class MixturePolicy:
    """At every call, each vessel is driven by the expert with probability `p_expert`, by the
    learner otherwise; the choices (True: expert) are kept in `choices`, one (N,) array per step."""

    def __init__(self, expert: Policy, learner: Policy, p_expert: float, rng: np.random.Generator) -> None:
        self.expert, self.learner, self.p_expert, self.rng = expert, learner, p_expert, rng
        self.choices: list[np.ndarray] = []

    def __call__(self, states: np.ndarray) -> np.ndarray:
        by_expert = self.rng.random(len(states)) < self.p_expert
        self.choices.append(by_expert)
        if by_expert.all():
            return self.expert(states)
        if not by_expert.any():
            return self.learner(states)
        expert_actions = self.expert(states[by_expert])
        actions = np.empty((len(states), expert_actions.shape[1]))
        actions[by_expert] = expert_actions
        actions[~by_expert] = self.learner(states[~by_expert])
        return actions


# ---------------------------------------------------------------------------------------------
# Closed-loop judgement and the choice of iteration


def closed_loop(environment: Environment, controller: Policy, starts: Any, seconds: int,
                on_step: Callable[[int], None] | None = None, task_map: TaskMap | None = None) -> dict[str, float]:
    """Collision and docked counts and rates (Wilson 95 %) and mean time to dock (s) of a rollout.

    When the environment can `split` the starts, they sail in chunks of `EPISODES_PER_TASK`, one
    rollout each, through the closed-loop runner (`dockxai.evaluation.closed_loop.run_chunks`):
    the agent's products round a row a little differently with the rows beside it, so the same
    chunks every way give the same counts.
    """
    split = getattr(environment, "split", None)
    if split is None:
        result = environment.rollout(controller, starts, seconds, record=False, on_step=on_step)
        return outcome_summary(result.collided, result.docked, result.time_to_dock)
    chunks = [(chunk,) for chunk in split(starts, EPISODES_PER_TASK)]
    parts = run_chunks(_chunk_outcomes, chunks, shared=(environment, controller, seconds), task_map=task_map,
                       name="dagger-closed-loop",
                       on_chunk=None if on_step is None else lambda done: on_step(seconds * done // len(chunks)))
    return outcome_summary(*(np.concatenate(column) for column in zip(*parts)))


def _chunk_outcomes(environment: Environment, controller: Policy, seconds: int,
                    starts: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One chunk of a closed loop: (collided, docked, time to dock) of rolling out `starts`."""
    result = environment.rollout(controller, starts, seconds, record=False)
    return result.collided, result.docked, result.time_to_dock


def select_iteration(table: pd.DataFrame) -> int:
    """The kept iteration: fewest collisions, then most docked, then shortest mean time to dock
    (none docked counts as longest), then the earliest iteration.

    A table with `failure_docked` and `failure_collisions` (an adversarial run, `failure_validation`)
    ranks by the validation starts and the failure starts together: most docked (the fewest
    failures of any kind, as the failure search counts them: a set of trees that holds off the
    berth collides rarely near failures but never docks), then fewest collisions, then as above."""
    time_to_dock = table["mean_time_to_dock"].fillna(math.inf).to_numpy()
    iteration, collisions, docked = (table[name].to_numpy() for name in ("iteration", "collisions", "docked"))
    if {"failure_docked", "failure_collisions"} <= set(table.columns):
        keys = (iteration, time_to_dock, collisions + table["failure_collisions"].to_numpy(),
                -(docked + table["failure_docked"].to_numpy()))
    else:
        keys = (iteration, time_to_dock, -docked, collisions)
    return int(table["iteration"].iloc[np.lexsort(keys)[0]])


def failure_validation(environment: Environment, aggregate: pd.DataFrame, last: Policy, config: DaggerConfig) -> Any:
    """The fixed starts near failures on which an adversarial run's iterations are also judged: the
    starts that every iteration's failure search drew (the episodes marked `failure_start`, read back
    through the environment's `starts_of`), and as many drawn by one more search of the last
    iteration's models, which no iteration searched (its own stream, so a resumed run draws the same)."""
    first = aggregate[aggregate["failure_start"].astype(bool) & (aggregate["t"] == 0)].sort_values("episode")
    extra, _ = environment.failure_starts(last, _rng(config.seed, _FAILURES, config.iterations + 1),
                                          int(round(config.adversarial * config.episodes)), config.judged_seconds,
                                          config.adversarial_budget)
    return environment.join([environment.starts_of(first), extra]) if len(first) else extra


# ---------------------------------------------------------------------------------------------
# The loop


@dataclass
class DaggerResult:
    """What a DAgger run produced."""

    table: pd.DataFrame
    """One row per iteration: aggregate size, seconds, offline test metrics per action,
    closed-loop validation counts, rates and Wilson intervals, and `kept`."""
    aggregate: pd.DataFrame
    """The initial dataset and every labelled episode, with `source` ("agent", "iteration i")."""
    models: dict[str, Any]
    """The kept iteration's fitted models, keyed by action (or "all")."""
    kept_iteration: int
    iteration_models: list[dict[str, Any]] = field(default_factory=list)
    """The models of every iteration, by iteration."""
    expert: dict[str, float] | None = None
    """The expert's closed-loop summary on the same validation starts, when evaluated."""


@dataclass
class DaggerState:
    """Where a run stands after its iteration `iteration`: enough to continue it."""

    iteration: int
    """The last finished iteration."""
    aggregate: pd.DataFrame
    """The aggregate after it (as `DaggerResult.aggregate`)."""
    records: list[dict[str, Any]]
    """The table rows of iterations 0..iteration."""
    models: list[dict[str, Any]]
    """The fitted models of iterations 0..iteration."""
    expert: dict[str, float] | None
    """The expert's closed-loop summary on the validation starts, when evaluated."""


def dagger(
    initial: pd.DataFrame,
    expert: Policy,
    learner: Learner,
    environment: Environment,
    config: DaggerConfig = DaggerConfig(),
    *,
    progress: ProgressCallback | None = None,
    resume: DaggerState | None = None,
    on_iteration: Callable[[DaggerState], None] | None = None,
    task_map: TaskMap | None = None,
) -> DaggerResult:
    """Run DAgger from the `initial` episodes table (columns episode, t, split, the
    environment's states and actions); see the module docstring for the algorithm.

    `on_iteration` receives the state after every iteration; `resume` (such a state of a run with
    the same inputs and config, `iterations` aside) continues after its last iteration. The
    closed-loop validations run through `task_map` when one is given (the same results).
    """
    states, actions = list(environment.state_columns), list(environment.action_columns)
    report = progress or (lambda event: None)
    validation_starts = environment.sample_starts(_rng(config.seed, _VALIDATION, 0), config.validation_episodes)
    if resume is None:
        aggregate = _initial_aggregate(initial, states, actions)
        expert_summary = None
        if config.evaluate_expert:
            expert_summary = closed_loop(environment, expert, validation_starts, config.judged_seconds,
                                         _stepper(report, 0, "expert", config.judged_seconds), task_map)
        if config.weighting != "none":
            aggregate["criticality"] = _weigh(environment, config, aggregate, expert, 0, report)
        rows: list[dict[str, Any]] = []
        iteration_models: list[dict[str, Any]] = []
        models: dict[str, Any] | None = None
    else:
        if resume.iteration > config.iterations or len(resume.records) != resume.iteration + 1 \
                or len(resume.models) != resume.iteration + 1:
            raise ValueError(f"cannot resume from iteration {resume.iteration} with {len(resume.records)} table rows "
                             f"and {len(resume.models)} model sets in a run of {config.iterations} iterations")
        aggregate, expert_summary = resume.aggregate, resume.expert
        if "failure_start" not in aggregate.columns:  # a state written before episodes were marked
            aggregate = aggregate.assign(failure_start=False)
        rows, iteration_models = list(resume.records), list(resume.models)
        models = iteration_models[-1]
    test = aggregate[aggregate["split"] == "test"]

    first = 0 if resume is None else resume.iteration + 1
    for iteration in range(first, config.iterations + 1):
        record: dict[str, Any] = {"iteration": iteration, "expert_probability": 0.0 if iteration == 0 else
                                  config.expert_probability(iteration)}
        if iteration >= 1:
            controller = ModelController(models, states, actions)
            new, rollout_record = _aggregate_iteration(environment, expert, controller, config, iteration,
                                                       aggregate, report)
            if config.weighting != "none":
                started = time.perf_counter()
                new["criticality"] = _weigh(environment, config, new, expert, iteration, report)
                rollout_record["weight_seconds"] = time.perf_counter() - started
            aggregate = pd.concat([aggregate, new], ignore_index=True)
            record.update(rollout_record)
        train = aggregate[aggregate["split"] == "train"]
        validation = aggregate[aggregate["split"] == "validation"]
        weights = None
        if iteration >= 1 and config.weighting != "none":
            weights = normalise_weights(train["criticality"].to_numpy())
        report(DaggerProgress(iteration, "fit", 0, 1))
        started = time.perf_counter()
        models = learner.fit(train, validation, states, actions, weights, _rng(config.seed, _FIT, iteration),
                             previous=models if config.warm_start else None, max_rows=config.max_rows)
        record["fit_seconds"] = time.perf_counter() - started
        report(DaggerProgress(iteration, "fit", 1, 1))
        controller = ModelController(models, states, actions)
        record.update(rows=len(aggregate), train_rows=len(train), validation_rows=len(validation),
                      episodes_in_aggregate=int(aggregate["episode"].nunique()))
        record.update(_offline_scores(controller, test, states, actions))
        started = time.perf_counter()
        record.update(closed_loop(environment, controller, validation_starts, config.judged_seconds,
                                  _stepper(report, iteration, "validate", config.judged_seconds), task_map))
        record["validation_seconds"] = time.perf_counter() - started
        rows.append(record)
        iteration_models.append(models)
        if on_iteration is not None:
            on_iteration(DaggerState(iteration, aggregate, list(rows), list(iteration_models), expert_summary))

    table = pd.DataFrame(rows)
    if round(config.adversarial * config.episodes) > 0:  # else no iteration searched for failures
        near = failure_validation(environment, aggregate, ModelController(iteration_models[-1], states, actions), config)
        judged = [closed_loop(environment, ModelController(models, states, actions), near, config.judged_seconds,
                              _stepper(report, i, "near failures", config.judged_seconds), task_map)
                  for i, models in enumerate(iteration_models)]
        table["failure_episodes"] = [j["episodes"] for j in judged]
        table["failure_collisions"] = [j["collisions"] for j in judged]
        table["failure_docked"] = [j["docked"] for j in judged]
    kept = select_iteration(table)
    table["kept"] = table["iteration"] == kept
    return DaggerResult(table, aggregate, iteration_models[kept], kept, iteration_models, expert_summary)


def _initial_aggregate(initial: pd.DataFrame, states: list[str], actions: list[str]) -> pd.DataFrame:
    missing = [c for c in ["episode", "t", "split", *states, *actions] if c not in initial.columns]
    if missing:
        raise ValueError(f"the initial dataset lacks the columns {', '.join(missing)}")
    unknown = set(initial["split"].unique()) - set(SPLITS)
    if unknown:
        raise ValueError(f"the initial dataset has unknown splits {sorted(unknown)}; valid: {', '.join(SPLITS)}")
    for split in ("train", "test"):
        if not (initial["split"] == split).any():
            raise ValueError(f"the initial dataset has no '{split}' rows")
    if initial.groupby("episode")["split"].nunique().max() > 1:
        raise ValueError("an episode of the initial dataset lies in more than one split")
    aggregate = initial.reset_index(drop=True).copy()
    aggregate["expert_acted"] = True  # the expert drove every initial episode
    aggregate["source"] = AGENT_SOURCE
    aggregate["failure_start"] = False
    return aggregate


def _aggregate_iteration(environment: Environment, expert: Policy, learner: Policy, config: DaggerConfig,
                         iteration: int, aggregate: pd.DataFrame,
                         report: ProgressCallback) -> tuple[pd.DataFrame, dict[str, Any]]:
    """Roll out the mixture from new starts and label the visited states by the expert."""
    started = time.perf_counter()
    from_failures = int(round(config.adversarial * config.episodes))
    starts = environment.sample_starts(_rng(config.seed, _STARTS, iteration), config.episodes - from_failures)
    search: dict[str, Any] = {}
    if from_failures:
        report(DaggerProgress(iteration, "falsify", 0, 1))
        found, search = environment.failure_starts(learner, _rng(config.seed, _FAILURES, iteration), from_failures,
                                                   config.judged_seconds, config.adversarial_budget)
        starts = environment.join([starts, found]) if from_failures < config.episodes else found
        report(DaggerProgress(iteration, "falsify", 1, 1))
    mixture = MixturePolicy(expert, learner, config.expert_probability(iteration),
                            _rng(config.seed, _MIXTURE, iteration))
    result = environment.rollout(mixture, starts, config.seconds,
                                 on_step=_stepper(report, iteration, "rollout", config.seconds))
    rollout_seconds = time.perf_counter() - started
    report(DaggerProgress(iteration, "label", 0, 1))
    started = time.perf_counter()
    splits = assign_new_splits(config.episodes, config.validation_fraction, _rng(config.seed, _SPLIT, iteration))
    first_episode = int(aggregate["episode"].max()) + 1
    new = labelled_episodes(result, np.stack(mixture.choices), expert, splits, environment, first_episode,
                            f"iteration {iteration}")
    new["failure_start"] = new["episode"] >= first_episode + config.episodes - from_failures
    report(DaggerProgress(iteration, "label", 1, 1))
    acted = result.alive[: config.seconds]
    return new, {
        "new_rows": len(new), "expert_share": float(np.stack(mixture.choices)[acted].mean()) if acted.any() else math.nan,
        "mixture_collisions": int(result.collided.sum()), "mixture_docked": int(result.docked.sum()),
        "rollout_seconds": rollout_seconds, "label_seconds": time.perf_counter() - started,
        **{f"adversarial_{name}": value for name, value in search.items()},
    }


def assign_new_splits(n_episodes: int, validation_fraction: float, rng: np.random.Generator) -> np.ndarray:
    """Split of each new episode: a seeded shuffle, round(fraction * n) to validation, the rest train."""
    labels = np.full(n_episodes, "train", dtype=object)
    labels[rng.permutation(n_episodes)[: round(validation_fraction * n_episodes)]] = "validation"
    return labels


def labelled_episodes(result: Rollout, expert_acted: np.ndarray, expert: Policy, splits: np.ndarray,
                      environment: Environment, first_episode: int, source: str) -> pd.DataFrame:
    """Every state in which a vessel acted, labelled with the expert's action, one row per second."""
    steps = expert_acted.shape[0]
    second, vessel = np.nonzero(result.alive[:steps])
    order = np.lexsort((second, vessel))
    second, vessel = second[order], vessel[order]
    visited = result.states[second, vessel]
    labels = np.concatenate([expert(visited[k : k + _LABEL_BATCH]) for k in range(0, len(visited), _LABEL_BATCH)]) \
        if len(visited) else np.empty((0, len(environment.action_columns)))
    frame = pd.DataFrame({"episode": (first_episode + vessel).astype(np.int64), "t": second.astype(np.int64),
                          "split": pd.Series(splits[vessel], dtype=str)})
    for j, name in enumerate(environment.pose_columns):
        frame[name] = result.poses[second, vessel, j]
    for j, name in enumerate(environment.state_columns):
        frame[name] = visited[:, j]
    for j, name in enumerate(environment.action_columns):
        frame[name] = labels[:, j]
    frame["collided"] = result.collided[vessel]
    frame["docked"] = result.docked[vessel]
    frame["expert_acted"] = expert_acted[second, vessel]
    frame["source"] = source
    return frame


def _offline_scores(controller: ModelController, test: pd.DataFrame, states: list[str],
                    actions: list[str]) -> dict[str, float]:
    """`test_<metric>_<action>` (MAE, MSE, R^2) of the unclipped predictions on the test split."""
    prediction = controller.raw_predict(test[states].to_numpy())
    truth = test[actions].to_numpy()
    scores = {}
    for k, action in enumerate(actions):
        for name, value in regression_scores(truth[:, k], prediction[:, k]).items():
            scores[f"test_{name}_{action}"] = value
    return scores


def _weigh(environment: Environment, config: DaggerConfig, rows: pd.DataFrame, expert: Policy, iteration: int,
           report: ProgressCallback) -> np.ndarray:
    report(DaggerProgress(iteration, "weights", 0, 1))
    raw = np.asarray(environment.weigh(config.weighting, rows, expert, _rng(config.seed, _WEIGHTS, iteration)),
                     dtype=float)
    if raw.shape != (len(rows),) or not np.all(np.isfinite(raw)) or np.any(raw < 0):
        raise ValueError(f"the environment's '{config.weighting}' weights must be finite, non-negative, one per row")
    report(DaggerProgress(iteration, "weights", 1, 1))
    return raw


def _rng(seed: int, stream: int, iteration: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([seed, stream, iteration]))


def _stepper(report: ProgressCallback, iteration: int, phase: str, total: int) -> Callable[[int], None]:
    return lambda k: report(DaggerProgress(iteration, phase, k, total))
