"""`dockxai dagger`: five trees of one depth that learn on the states they visit themselves (DAgger).

Iteration 0 fits the five trees on the episodes of `collect` (plain imitation). Each further
iteration rolls out a mixture of the agent (probability beta**i at each vessel-step) and the
current trees from new starts of the phase's region, labels every visited state with the agent's
deterministic action, appends those episodes to the aggregate (train or validation by episode;
the test split stays `collect`'s), refits the five trees on all of it and sails them in closed
loop from fixed validation starts (drawn from their own seed stream, not the evaluation starts).
New episodes last `collect`'s 500 s, validation episodes evaluate's 1000 s: the trees fail on the
way in, and a longer new episode adds only seconds of holding the berth, which cost fit time and
pull the least-squares fits towards states the collected episodes already cover.
The algorithm is `dockxai.distillation.dagger`; this stage supplies the trees and the files.

`--model sr` learns one formula per action instead (`dockxai.distillation.formula.FormulaLearner`:
the Operon search of `fit-sr` with a smaller budget per iteration, `--sr-evaluations`, and its
best member of at most `--length` nodes); its files are named by the length
(`models/dagger-sr/<action>/length_<L>.json`, `metrics/dagger_sr_<L>.parquet`, `n_leaves_*` -1).
It has no warm start (see that module): every iteration searches afresh.

The kept iteration (fewest validation collisions, then most docked, then shortest mean time to
dock; with `--adversarial`, see below) is written as `models/dagger-<model>/<action>/depth_<d>.json`;
every iteration as a row of `metrics/dagger_<model>_<d>.parquet`, and the aggregate as
`dagger/<model>_<d>_episodes.parquet`.

The trees are fitted with the settings of the fit commands, read from their Configs:
`--model ort` as `fit-ort` (min_samples_leaf, max_bins, cp tuned on the validation split), with
one lasso weight instead of fit-ort's grid and `--restarts` local-search restarts; `--model lmt`
as `fit-lmt` (min_samples_leaf, n_thresholds, max_bins, ridge), one LMT per action whose
maximum depth is `--depth` (so at most 2**depth leaves), so that a dagger-lmt and a dagger-ort
of one depth compare tree for tree. Each iteration's ORTs start their local search from the last
iteration's trees (`--no-warm-start`: from greedy trees), and a fit sees at most `--max-rows`
training rows, drawn from the aggregate in proportion to the weights: the aggregate grows by an
iteration's episodes each time, and refitting all of it made the late iterations the slow ones.

`--adversarial SHARE` starts that share of each iteration's new episodes near failures of the
current trees, found by a falsification search of the phase's box (`dockxai falsify`'s search,
`--adversarial-budget` rollouts): the trees then learn in the states where they fail. Its kept
iteration is judged near failures too: every iteration's trees also sail the starts those searches
drew (with as many from a search of the last iteration's trees), and the kept one docks most over
both sets of starts, then collides least. Such a run writes its own kind, `dagger-adv-<model>`, and
tables `dagger_adv-<model>_<d>`.

While it runs, every finished iteration is kept under `dagger/<model>_<d>_checkpoint/`; a rerun
with the same options and inputs (a larger `--iterations` included) resumes after the last one
and gives the same files as an uninterrupted run. The folder is removed when the stage ends.
"""

from __future__ import annotations

import json
import math
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from dockxai import ACTION_COLUMNS, STATE_COLUMNS
from dockxai.catalogue import ADVERSARIAL_DAGGER_KINDS, DAGGER_KINDS, MODEL_KINDS, model_name
from dockxai.errors import DockxaiError
from dockxai.layout import DataDir
from dockxai.locking import episodes_resource, model_resources
from dockxai.memory import EPISODE_ROW, FIT_ROW, RECORDED_VESSEL_SECOND, SAILING_VESSEL, Footprint, require
from dockxai.stages._config import (
    at_least,
    between,
    check_agent,
    check_jobs,
    check_penalties,
    check_phase,
    normalize,
    one_of,
)
from dockxai.stages._fitting import ORT_DEPTH_LIMIT, ORT_LAMBDAS, LmtSettings, OrtLeafSettings
from dockxai.stages._output import Output, ResultTable, rate, seconds
from dockxai.symbolic.expression import MAX_NODES

if TYPE_CHECKING:
    import pandas as pd

    from dockxai.distillation import DaggerConfig, DaggerProgress, DaggerState, Learner
    from dockxai.parallel import TaskMap

MODELS = tuple(DAGGER_KINDS)
"""Learners `--model` accepts (tree families and formulas)."""
WEIGHTINGS = ("none", "criticality", "proximity")
"""`--weighting` values (those of `dockxai.distillation.dagger.WEIGHTINGS`)."""
DEPTH_LIMIT = ORT_DEPTH_LIMIT
"""Deepest tree `dagger` accepts."""
SR_SAMPLES = 5_000
"""Training rows the formula search of `--model sr` reads per fit (a seeded subset; fit-sr reads 10,000)."""
PHASES = {"expert": "agent on the validation starts", "rollout": "mixture rollout", "label": "agent labels",
          "weights": "state weights", "fit": "fitting the trees", "validate": "closed-loop validation",
          "falsify": "failure search", "near failures": "judged near the failures"}
"""What each phase of `DaggerProgress` is called on the progress bar."""


COMMAND = "dagger"
HELP = """Distil the agent into five trees of one depth (or five formulas of one length, --model sr) by dataset
aggregation (DAgger); writes DATA_DIR/models/dagger-MODEL/ACTION/depth_D.json (length_L.json),
metrics/dagger_MODEL_D.parquet and dagger/MODEL_D_episodes.parquet."""
RESUME_HINT = "the finished iterations were kept: rerun the same command to continue after them"


@dataclass(frozen=True)
class Config:
    """A DAgger run for one tree family and depth; every field but `agent` and `jobs` is recorded."""

    model: str = "ort"
    """Learner: ort (optimal regression trees, fitted as fit-ort does), lmt (linear model trees, as fit-lmt) or sr (one
    formula per action by symbolic regression, as fit-sr, of at most --length nodes)."""
    depth: int = 3
    """Depth of every tree: the ORT's maximum depth; for lmt, the maximum depth of each action's LMT (at most 2^depth leaves)."""
    iterations: int = 20
    """DAgger iterations after iteration 0 (plain imitation of the collected episodes); the kept one is chosen on the
    validation starts, and the trees' rates keep swinging between iterations once the agent's share has decayed."""
    episodes: int = 100
    """New episodes rolled out per iteration."""
    seconds: int = 500
    """Length of every new episode (s), as collect's: later seconds only add rows of holding the berth, which abound already."""
    validation_seconds: int = 1000
    """Length of every closed-loop validation episode (s), as long as evaluate's."""
    beta: float = 0.5
    """The agent acts with probability beta^i at each vessel-step of iteration i, the trees otherwise (0: trees only)."""
    weighting: str = "criticality"
    """State weights from iteration 1: criticality (rollouts: what a wrong action there costs), proximity to the shore, or
    none (plain DAgger)."""
    validation_episodes: int = 1000
    """Fixed closed-loop validation starts on which the iterations are compared (not the evaluation starts): the trees
    sail them alone, which is cheap, and fewer let a lucky iteration win."""
    regression_lambda: float = ORT_LAMBDAS[0]
    """ORT only: lasso weight of the leaves (the first of fit-ort's grid; the whole grid would multiply the fit time)."""
    restarts: int = 1
    """ORT only: local-search restarts per fit (fewer than fit-ort's: DAgger fits five trees every iteration)."""
    leaf_features: int | None = None
    """Most states each leaf's linear model may use (0-9), the best set of that many chosen by the fit (for lmt, per
    action). Default: all nine."""
    adversarial: float = 0.0
    """Share of each iteration's new episodes (0-1) that start near failures of the current trees, found by a
    falsification search of their start box (as `dockxai falsify`); the rest start at random. The kept iteration is then
    chosen on the validation starts and on the starts near failures together, and the trees are written as kind
    dagger-adv-<model>."""
    adversarial_budget: int = 256
    """Rollouts of each iteration's failure search (with --adversarial)."""
    warm_start: bool = True
    """ORT only: each iteration's local search starts from the last iteration's trees (--no-warm-start: from greedy
    trees, as plain DAgger refits)."""
    max_rows: int = 300_000
    """Most training rows a fit sees: a larger aggregate is subsampled to this many each iteration, drawn in
    proportion to the weights (0: every row). The aggregate file keeps every row."""
    length: int = 15
    """sr only: longest formula of each action, in nodes (its size); the files are named by it."""
    sr_evaluations: int = 20_000
    """sr only: the engine's evaluation budget per action and iteration (fit-sr's is 100,000 for one fit)."""
    sr_population: int = 200
    """sr only: formulas in the engine's population."""
    jobs: int = -1
    """The five trees of an iteration fit in parallel over this many processes; -1: all cores (with --scheduler: the
    cluster's workers). The files do not depend on it."""
    phase: str = "LP4"
    """Learning phase whose start region gives the new and the validation starts."""
    seed: int = 0
    """Seed of the starts, mixture choices, splits, weights and tree searches."""
    agent: Path | None = field(default=None, compare=False)
    """Agent file (default: the shipped agent); it must be the agent that collected the episodes."""

    def __post_init__(self) -> None:
        normalize(self, "model", str.lower)
        normalize(self, "weighting", str.lower)
        normalize(self, "phase", str.upper)
        check_agent(self.agent)
        one_of("model", self.model, MODELS)
        between("depth", self.depth, 1, DEPTH_LIMIT)
        at_least("iterations", self.iterations, 0)
        at_least("episodes", self.episodes, 1)
        at_least("seconds", self.seconds, 1)
        at_least("validation_seconds", self.validation_seconds, 1)
        if not (isinstance(self.beta, (int, float)) and 0.0 <= self.beta <= 1.0):
            raise DockxaiError(f"--beta must be between 0 and 1 (the agent's share at iteration 1), got {self.beta}")
        one_of("weighting", self.weighting, WEIGHTINGS)
        at_least("validation_episodes", self.validation_episodes, 1)
        check_penalties("regression_lambda", (self.regression_lambda,))
        at_least("restarts", self.restarts, 1)
        at_least("max_rows", self.max_rows, 0)
        if not (isinstance(self.adversarial, (int, float)) and 0.0 <= self.adversarial <= 1.0):
            raise DockxaiError(f"--adversarial must be a share between 0 and 1 of the new episodes, got {self.adversarial}")
        at_least("adversarial_budget", self.adversarial_budget, 2)
        if self.leaf_features is not None:
            between("leaf_features", self.leaf_features, 0, len(STATE_COLUMNS))
            if self.model == "sr":
                raise DockxaiError("--leaf-features applies to the trees (--model ort or lmt); a formula's size is --length")
        if self.model == "sr":
            between("length", self.length, 3, MAX_NODES, "a formula needs an operator and its arguments")
            at_least("sr_population", self.sr_population, 2)
            if self.sr_evaluations < self.sr_population:
                raise DockxaiError(f"--sr-evaluations must be at least the population ({self.sr_population}), got "
                                   f"{self.sr_evaluations}: the first generation alone evaluates every member")
        check_jobs(self.jobs)
        check_phase(self.phase)
        if self.seed < 0:
            raise DockxaiError(f"--seed must be at least 0, got {self.seed}")

    @property
    def kind(self) -> str:
        """The model kind of the written models: `dagger-ort`, `dagger-lmt` or `dagger-sr` (`dagger-adv-...` with
        --adversarial)."""
        return (ADVERSARIAL_DAGGER_KINDS if self.adversarial else DAGGER_KINDS)[self.model]

    @property
    def run_name(self) -> str:
        """The name of the run's tables and checkpoint: the model, `adv-<model>` with --adversarial."""
        return f"adv-{self.model}" if self.adversarial else self.model

    @property
    def number(self) -> int:
        """The number of the written files and tables: the depth of the trees, the length of the formulas."""
        return self.length if self.model == "sr" else self.depth

    def fit_settings(self) -> dict[str, Any]:
        """The estimator's settings: those of the fit command's Config, with this run's depth (and
        `max_leaf_features` only when limited, so that unlimited runs record what they did before)."""
        sparse = {} if self.leaf_features is None else {"max_leaf_features": self.leaf_features}
        if self.model == "sr":
            return {"length": self.length, "max_evaluations": self.sr_evaluations,
                    "population_size": self.sr_population, "max_samples": SR_SAMPLES}
        if self.model == "ort":
            return {**OrtLeafSettings().ort_params(max_depth=self.depth, regression_lambda=self.regression_lambda,
                                                   n_restarts=self.restarts), **sparse}
        lmt = LmtSettings()
        return {**lmt.estimator_params(), "max_depth": self.depth, "max_leaves": min(lmt.max_leaves, 2**self.depth),
                **sparse}

    def settings(self) -> dict[str, Any]:
        """What the provenance of every file records."""
        return {"model": self.model, "depth": self.depth, "iterations": self.iterations, "episodes": self.episodes,
                "seconds": self.seconds, "validation_seconds": self.validation_seconds, "beta": self.beta,
                "weighting": self.weighting, "validation_episodes": self.validation_episodes, "phase": self.phase,
                "warm_start": self.warm_start, "max_rows": self.max_rows,
                **({"adversarial": self.adversarial, "adversarial_budget": self.adversarial_budget} if self.adversarial else {}),
                "fit": self.fit_settings(), **({"length": self.length} if self.model == "sr" else {})}

    def dagger_config(self) -> DaggerConfig:
        from dockxai.distillation import DaggerConfig

        return DaggerConfig(iterations=self.iterations, episodes=self.episodes, seconds=self.seconds,
                            validation_seconds=self.validation_seconds, beta=float(self.beta),
                            validation_episodes=self.validation_episodes, weighting=self.weighting, seed=self.seed,
                            warm_start=self.warm_start, max_rows=self.max_rows or None,
                            adversarial=float(self.adversarial), adversarial_budget=self.adversarial_budget)


@dataclass(frozen=True)
class Summary:
    """The per-iteration table (`TABLES["dagger_metrics"]`) and what was written."""

    config: Config
    table: pd.DataFrame
    agent: dict[str, float] | None
    """The agent's closed-loop summary on the same validation starts."""
    kept: int
    model_paths: list[Path]
    metrics_path: Path
    episodes_path: Path
    resumed_after: int | None
    """The last finished iteration a checkpoint held, when the run resumed."""
    wall_seconds: float

    def output(self) -> Output:
        import numpy as np

        c = self.config
        near = bool(self.table["failure_episodes"].gt(0).any())  # an adversarial run judged near failures
        rows = []
        for row in self.table.itertuples(index=False):
            steps = [row.rollout_seconds, row.label_seconds, row.weight_seconds, row.fit_seconds, row.validation_seconds]
            judged = (f"{row.failure_collisions} / {row.failure_docked}",) if near else ()
            rows.append((str(row.iteration), f"{row.expert_probability:.3g}", str(row.rows),
                         *(f"{getattr(row, f'test_r2_{a}'):.3f}" for a in ACTION_COLUMNS),
                         rate(row.collision_rate, row.collision_low, row.collision_high),
                         rate(row.docked_rate, row.docked_low, row.docked_high), seconds(row.mean_time_to_dock),
                         *judged, f"{row.fit_seconds:.0f}", f"{np.nansum(steps):.0f}", "kept" if row.kept else ""))
        models = f"formulas of length {c.length}" if c.model == "sr" else f"trees of depth {c.depth}"
        title = (f"DAgger, five {c.kind} {models}: {c.validation_episodes} validation starts of "
                 f"{c.validation_seconds} s ({c.phase}), {c.episodes} new episodes of {c.seconds} s per iteration, "
                 f"beta {c.beta:g}, weighting {c.weighting}")
        near_column = (f"near failures: collided / docked of {int(self.table['failure_episodes'].max())}",) if near else ()
        columns = ("iteration", "p agent", "rows", *(f"test R^2 {a}" for a in ACTION_COLUMNS), "collided [95 %]",
                   "docked [95 %]", "dock (s)", *near_column, "fit s", "iteration s", "")
        lines: Output = [ResultTable(title, columns, tuple(rows), labels=0)]
        if self.agent is not None:
            a = self.agent
            collided = rate(a["collision_rate"], a["collision_low"], a["collision_high"])
            docked = rate(a["docked_rate"], a["docked_low"], a["docked_high"])
            lines.append(f"agent on the same starts: collided {collided}, docked {docked}, "
                         f"mean time to dock {seconds(a['mean_time_to_dock'])} s")
        if self.resumed_after is not None:
            lines.append(f"resumed after iteration {self.resumed_after} from the checkpoint")
        folder = self.model_paths[0].parent.parent if self.model_paths else Path()
        file_name = MODEL_KINDS[c.kind].file_name(c.number)
        lines.append(f"kept iteration {self.kept}: {folder}/<action>/{file_name} "
                     f"(use it as --replace all={model_name(c.kind, number=c.number)})")
        lines.append(f"written: {self.metrics_path}, {self.episodes_path}; wall time {self.wall_seconds:.0f} s")
        return lines


def locks(config: Config) -> tuple[list[str], list[str]]:
    """(read, written) resources of the data directory."""
    return [episodes_resource()], model_resources([config.kind])


def run(config: Config, data: DataDir, *, quiet: bool = False, scheduler: str | None = None) -> Summary:
    """Run DAgger from the collected episodes and write the kept trees, the per-iteration table
    and the aggregate; resume from a checkpoint of the same run when there is one. With a
    `scheduler` address the fits and the closed-loop validations run on that Dask cluster
    (`dockxai.parallel`), with the same files."""
    from dockxai.parallel import tasks

    with tasks(scheduler, jobs=config.jobs) as runner:
        return _run(config, data, quiet, runner.map if runner.distributed else None)


def _run(config: Config, data: DataDir, quiet: bool, task_map: TaskMap | None) -> Summary:
    from dockxai.distillation import DockingEnvironment, dagger
    from dockxai.progress import progress_bar
    from dockxai.simulation.phases import start_region
    from dockxai.storage import file_hash

    started = time.perf_counter()
    episodes_file = data.episodes
    require(_footprint(config, episodes_file.row_count()))
    initial, agent = collected_episodes(data, config.agent)
    inputs = [episodes_file.path, agent.path]
    checkpoint = _Checkpoint(data, config, {
        "settings": {k: v for k, v in config.settings().items() if k != "iterations"}, "seed": config.seed,
        "inputs": {"episodes": file_hash(episodes_file.path), "agent": agent.sha256}})
    resume = checkpoint.load()
    environment = DockingEnvironment(region=start_region(config.phase), phase=config.phase)
    dagger_config = config.dagger_config()
    with progress_bar(quiet=quiet) as bar:
        view = _ProgressView(bar, config, 0 if resume is None else resume.iteration + 1)

        def finished(state: DaggerState) -> None:
            checkpoint.save(state)
            view.finished(state)

        try:
            result = dagger(initial, agent.policy.act, _learner(config, task_map), environment, dagger_config,
                            progress=view, resume=resume, on_iteration=finished, task_map=task_map)
        except ValueError as error:  # a formula search that found nothing short enough says so in one line
            if config.model != "sr":
                raise
            raise DockxaiError(f"dagger --model sr --length {config.length}: {error}") from None

    table = _iteration_table(result.table, result.iteration_models, config)
    aggregate = _aggregate_table(result.aggregate, data.dagger_episodes(config.run_name, config.number).spec.schema)
    record = data.provenance("dagger", parameters={**config.settings(), "kept_iteration": result.kept_iteration},
                        seed=config.seed, inputs=inputs)
    episodes_out = data.dagger_episodes(config.run_name, config.number)
    episodes_out.write(aggregate, {**record, "agent_validation": result.expert})
    model_paths = _save_models(data, config, result.models, record)
    metrics = data.dagger_metrics(config.run_name, config.number)
    metrics.write(table, {**record, "agent_validation": result.expert})
    checkpoint.remove()
    return Summary(config, table, result.expert, result.kept_iteration, model_paths, metrics.path, episodes_out.path,
                   None if resume is None else resume.iteration, time.perf_counter() - started)


def collected_episodes(data: DataDir, agent_file: Path | None) -> tuple[pd.DataFrame, Any]:
    """The episodes of `collect` (checked to hold train and test rows) and the loaded agent, which must be
    the one that collected them; the agent's inference set to one thread."""
    from dockxai.agent.policy import load_policy, use_one_thread
    from dockxai.dataset import split_arrays

    episodes_file = data.episodes
    initial = episodes_file.read()
    for split in ("train", "test"):  # the trees fit on train; the offline scores are those of test
        split_arrays(initial, split)
    agent = load_policy(agent_file)
    collected_by = episodes_file.provenance().get("parameters", {}).get("agent_sha256")
    if collected_by is not None and collected_by != agent.sha256:
        raise DockxaiError(f"{episodes_file.path} was collected by another agent than {agent.path}; pass that agent "
                           "with --agent or rerun `dockxai collect --force` with this one")
    use_one_thread()
    return initial, agent


def _footprint(config: Config, initial_rows: int) -> Footprint:
    """The aggregate at its largest (the collected rows and every iteration's new ones), an
    iteration's recorded rollout, and the closed-loop validation of the agent and the trees."""
    row = 2 * EPISODE_ROW + FIT_ROW[config.model]
    per_episode = RECORDED_VESSEL_SECOND * (config.seconds + 1) + config.iterations * config.seconds * row
    fixed = initial_rows * row + 2 * config.validation_episodes * SAILING_VESSEL
    return Footprint(f"dagger --episodes {config.episodes} --seconds {config.seconds} --iterations {config.iterations}",
                     "--episodes", config.episodes, per_episode, fixed,
                     fix=f"at most --episodes {{largest}} fits at --seconds {config.seconds} and "
                         f"--iterations {config.iterations}")


def _learner(config: Config, task_map: TaskMap | None = None) -> Learner:
    """One estimator per action, with the fit command's settings (fitted through `task_map` if given)."""
    from dockxai.distillation import Learner

    settings = config.fit_settings()
    if config.model == "sr":
        from dockxai.distillation.formula import FormulaLearner

        def make(target: str) -> Any:
            return FormulaLearner(**settings, random_state=config.seed)
    elif config.model == "ort":
        from dockxai.trees.ort import OptimalTreeRegressor

        def make(target: str) -> Any:
            return OptimalTreeRegressor(**settings, random_state=config.seed)
    else:
        from dockxai.trees.lmt import LinearModelTreeRegressor

        def make(target: str) -> Any:
            return LinearModelTreeRegressor(**settings, standardize=True, random_state=config.seed)
    return Learner(make, n_jobs=config.jobs, task_map=task_map)


def _save_models(data: DataDir, config: Config, models: dict[str, Any], record: dict[str, Any]) -> list[Path]:
    paths = []
    for action in ACTION_COLUMNS:
        path = data.model(config.kind, action, config.number)
        data.create(path.parent)
        provenance = {**record, "parameters": {**record["parameters"], "action": action}}
        paths.append(save_fitted(models[action], path, provenance))
    return paths


def save_fitted(model: Any, path: Path, provenance: dict[str, Any]) -> Path:
    """Write one fitted model of a DAgger learner: a tree as a tree model file, a formula
    (`FormulaLearner`) as a formula file with its size and the engine's record."""
    from dockxai.trees.export import save_model

    expression = getattr(model, "expression_", None)
    if expression is None:
        return save_model(model, path, provenance=provenance)
    from dockxai.symbolic import save_expression

    return save_expression(expression, path, {**provenance, "size": expression.length, "engine": model.engine_})


def load_fitted(path: Path) -> Any:
    """A model `save_fitted` wrote, as its learner fitted it (a formula as a `FormulaLearner`)."""
    from dockxai.distillation.candidates import load_candidate
    from dockxai.distillation.formula import FormulaLearner
    from dockxai.symbolic.expression import Expression

    model = load_candidate(path)
    if not isinstance(model, Expression):
        return model
    from dockxai.symbolic import read_document

    learner = FormulaLearner.from_expression(model)
    learner.engine_ = read_document(path)["provenance"].get("engine", {})  # the search's record, kept with the formula
    return learner


# ---------------------------------------------------------------------------------------------
# The tables


_ZERO_AT_START = ("new_episodes", "new_rows", "mixture_collisions", "mixture_docked", "adversarial_rollouts",
                  "adversarial_failures", "adversarial_basins", "failure_episodes", "failure_collisions", "failure_docked")
"""Counts that iteration 0 (which rolls nothing out) has as 0, and a run without --adversarial in its failure columns."""


def _iteration_table(library_table: pd.DataFrame, models: list[dict[str, Any]], config: Config) -> pd.DataFrame:
    """The library's per-iteration table in the schema of `TABLES["dagger_metrics"]`."""
    import numpy as np

    from dockxai.tables import TABLES

    table = library_table.copy()
    table["new_episodes"] = np.where(table["iteration"] > 0, config.episodes, 0)
    for action in ACTION_COLUMNS:
        table[f"n_leaves_{action}"] = [int(m[action].tree_.n_leaves) if hasattr(m[action], "tree_") else -1
                                       for m in models]
    schema = TABLES["dagger_metrics"].schema
    for name in schema:
        if name not in table.columns:
            table[name] = 0 if name in _ZERO_AT_START else math.nan
        elif name in _ZERO_AT_START:
            table[name] = table[name].fillna(0)
    return table[list(schema)].astype({name: {"int": "int64", "float": "float64", "bool": "bool"}.get(kind, "object")
                                       for name, kind in schema.items()})


def _aggregate_table(aggregate: pd.DataFrame, schema: dict[str, str]) -> pd.DataFrame:
    """The library's aggregate in the schema of `TABLES["dagger_episodes"]` (its `criticality`
    column, the raw weight whatever the weighting, as `raw_weight`)."""
    frame = aggregate.rename(columns={"criticality": "raw_weight"})
    if "raw_weight" not in frame.columns:
        frame["raw_weight"] = math.nan
    frame["expert_acted"] = frame["expert_acted"].astype(bool)
    return frame[list(schema)].reset_index(drop=True)


# ---------------------------------------------------------------------------------------------
# Progress


class _ProgressView:
    """Two bars on stderr: iterations done, and the current phase of the current iteration."""

    def __init__(self, bar: Any, config: Config, first: int) -> None:
        self.bar = bar
        size = f"--length {config.length}" if config.model == "sr" else f"--depth {config.depth}"
        self.overall = bar.add_task(f"dagger --model {config.model} {size}", total=config.iterations + 1,
                                    completed=first, status="resumed" if first else "")
        self.phase = bar.add_task("starting", total=1, status="")

    def __call__(self, event: DaggerProgress) -> None:
        unit = "s" if event.phase in ("expert", "rollout", "validate", "near failures") else ""
        self.bar.update(self.phase, description=f"iteration {event.iteration}: {PHASES.get(event.phase, event.phase)}",
                        completed=event.completed, total=max(event.total, 1),
                        status=f"{event.completed}/{event.total} {unit}".strip() if unit else "")

    def finished(self, state: DaggerState) -> None:
        last = state.records[-1]
        self.bar.update(self.overall, completed=state.iteration + 1,
                        status=f"iteration {state.iteration}: collided {last['collision_rate']:.1%}, "
                               f"docked {last['docked_rate']:.1%}")


# ---------------------------------------------------------------------------------------------
# Checkpoints


class _Checkpoint:
    """The finished iterations of a run, one folder each (`iteration_<i>/`: the rows it added,
    its trees, its table row written last), and `run.json` naming the run they belong to."""

    def __init__(self, data: DataDir, config: Config, key: dict[str, Any]) -> None:
        self.data, self.config, self.key = data, config, key
        self.folder = data.dagger_checkpoint(config.run_name, config.number)

    def _iteration(self, i: int) -> Path:
        return self.folder / f"iteration_{i}"

    def load(self) -> DaggerState | None:
        """The state after the last finished iteration of the same run, or None (and a stale
        checkpoint is removed)."""
        import pandas as pd

        from dockxai.distillation import DaggerState
        from dockxai.storage import read_table

        run_file = self.folder / "run.json"
        try:
            run = json.loads(run_file.read_text())
        except (OSError, ValueError):
            run = None
        if run is None or run.get("key") != json.loads(json.dumps(self.key)):
            self.remove()
            return None
        finished = 0
        while finished <= self.config.iterations and (self._iteration(finished) / "record.json").exists():
            finished += 1
        if finished == 0:
            return None
        try:
            frames, records, models = [], [], []
            for i in range(finished):
                folder = self._iteration(i)
                frames.append(read_table(folder / "rows.parquet"))
                records.append(json.loads((folder / "record.json").read_text()))
                models.append({action: load_fitted(folder / f"{action}.json") for action in ACTION_COLUMNS})
        except (OSError, ValueError, DockxaiError):
            self.remove()  # an unreadable checkpoint is started afresh
            return None
        aggregate = pd.concat(frames, ignore_index=True)
        return DaggerState(finished - 1, aggregate, records, models, run.get("expert"))

    def save(self, state: DaggerState) -> None:
        """Keep iteration `state.iteration`: its rows, trees and table row (last)."""
        from dockxai.storage import write_table

        self.data.create(self.folder)
        if state.iteration == 0:
            _write_json(self.folder / "run.json", {"key": self.key, "expert": state.expert})
        folder = self._iteration(state.iteration)
        self.data.create(folder)
        source = state.aggregate["source"]
        rows = state.aggregate[source == ("agent" if state.iteration == 0 else f"iteration {state.iteration}")]
        write_table(rows.reset_index(drop=True), folder / "rows.parquet", {"stage": "dagger", "checkpoint": True})
        for action, model in state.models[-1].items():
            save_fitted(model, folder / f"{action}.json", {"stage": "dagger", "checkpoint": True})
        _write_json(folder / "record.json", state.records[-1])

    def remove(self) -> None:
        shutil.rmtree(self.folder, ignore_errors=True)


def _write_json(path: Path, document: Any) -> None:
    """Write `document` as JSON atomically (numpy scalars as numbers, NaN as JSON's NaN)."""
    import numpy as np

    from dockxai.storage import atomic_path

    def plain(value: Any) -> Any:
        if isinstance(value, np.generic):
            return value.item()
        raise TypeError(f"cannot write {type(value).__name__} to a checkpoint")

    with atomic_path(path) as temporary:
        temporary.write_text(json.dumps(document, default=plain))
