"""`dockxai evaluate`: every fitted model judged offline and in closed loop, and scenario traces.

Offline: MAE, MSE and R^2 on the test split for each model, action and depth (length for the
formulas of symbolic regression), and pooled over the actions for models of all five, the chosen
five ORTs and the five best formulas. Closed loop: every configuration (the agent alone; each
model replacing its action, every member of each action's formula front among them; the LMT
replacing all five; the ORTs of one depth replacing all five; the five `sr:best` formulas, as
`simulate --replace all=sr:best` resolves them: the front member each `fit-sr` flags `best`, the
shortest within 0.001 of the front's highest validation R^2; the five ORTs at the jointly chosen
depths) sails the same evaluation starts, paired with the agent. Without formula files in the
data directory, the formulas' rows are simply absent. The depths of the five-ORT controller are
chosen on separate validation starts (`dockxai.evaluation.depth_choice`): per action the
shallowest depth whose single replacement passes the paired test, then one-action moves until the
five pass together, so the rates reported on the evaluation starts are not the ones the choice
was made on. Each configuration sails the evaluation starts in looks (`dockxai.evaluation.sequential`)
and stops at the first look where its paired verdict is decided; the configurations that a choice
or claim rests on, and with `--full` every configuration, sail every start.
Writes the `evaluation/` tables.
"""

from __future__ import annotations

import fnmatch
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from dockxai import ACTION_COLUMNS
from dockxai.catalogue import MODEL_KINDS, model_name
from dockxai.errors import DockxaiError
from dockxai.layout import DataDir
from dockxai.locking import episodes_resource, model_resources
from dockxai.stages._config import MarginSettings, at_least, check_agent, check_jobs, check_phase, normalize
from dockxai.stages._output import Output, ResultTable, difference, rate, seconds
from dockxai.tables import TABLES

if TYPE_CHECKING:
    import numpy as np
    import pandas as pd

    from dockxai.parallel import TaskMap


COMMAND = "evaluate"
HELP = """Judge every fitted model offline (test split) and in closed loop, paired with the agent; choose the
five ORTs' depths jointly on validation starts; trace the Table 4.1 scenario."""


@dataclass(frozen=True)
class Config(MarginSettings):
    """What the closed-loop runs are made of; every field but `agent` is recorded in the provenance."""

    episodes: int = 1000
    """Evaluation starts shared by every configuration (paired with the agent)."""
    seconds: int = 1000
    """Episode length (s)."""
    phase: str = "LP4"
    """Learning phase whose start region gives the starts."""
    validation_episodes: int = 300
    """Validation starts on which the five ORTs' depths are chosen (drawn apart from the evaluation starts)."""
    confirmation_episodes: int = 1000
    """Starts apart from both on which the chosen depth set must pass too; if it fails there, the shallowest
    uniform depth that passes there is chosen instead."""
    search_rounds: int = 4
    """Most rounds of one-action moves in the joint depth search."""
    jobs: int = -1
    """The closed loops run over this many processes, each with one inference thread; -1: all cores (with
    --scheduler: the cluster's workers). The tables do not depend on it."""
    only: tuple[str, ...] = ()
    """Comma list of configuration names or patterns, e.g. agent,lmt:all,ort:f3:* (empty: all)."""
    full: bool = False
    """--full sails every configuration the full count, as before. Without it each configuration sails in looks
    (a quarter of the starts, then all) and stops at the first whose group-sequential paired test decides its verdict;
    the agent, every five-model controller, the searched depths and each kind's best always sail the full count."""
    seed: int = 0
    """Seed of the starts."""
    agent: Path | None = field(default=None, compare=False)
    """Agent file (default: the shipped agent)."""

    def __post_init__(self) -> None:
        normalize(self, "phase", str.upper)
        at_least("episodes", self.episodes, 1)
        at_least("seconds", self.seconds, 1)
        at_least("validation-episodes", self.validation_episodes, 1)
        at_least("confirmation-episodes", self.confirmation_episodes, 1)
        at_least("search-rounds", self.search_rounds, 0)
        check_jobs(self.jobs)
        super().__post_init__()
        check_phase(self.phase)
        check_agent(self.agent)

    def parameters(self) -> dict[str, object]:
        return {"episodes": self.episodes, "seconds": self.seconds, "phase": self.phase,
                "validation_episodes": self.validation_episodes, "confirmation_episodes": self.confirmation_episodes,
                "collision_margin": self.collision_margin,
                "docked_margin": self.docked_margin, "search_rounds": self.search_rounds, "only": self.only,
                "seed": self.seed, "full": self.full, "looks": list(self.design.looks)}

    @property
    def design(self):
        """The closed loop's looks and boundaries (`dockxai.evaluation.sequential.SequentialDesign`)."""
        from dockxai.evaluation.sequential import SequentialDesign

        return SequentialDesign.for_episodes(self.episodes)


VALIDATION_STREAM = 1
"""The validation starts come from `SeedSequence([seed, VALIDATION_STREAM])`; the evaluation
starts from `default_rng(seed)`, as `simulate --episodes` draws them."""
CONFIRMATION_STREAM = 2
"""The confirmation starts of the chosen depth set come from `SeedSequence([seed, CONFIRMATION_STREAM])`."""


@dataclass(frozen=True)
class Summary:
    """The tables `run` wrote (closed loop last: it is the Makefile's target)."""

    config: Config
    closed_loop: pd.DataFrame
    chosen: pd.DataFrame
    search: pd.DataFrame
    offline: pd.DataFrame
    paths: list[Path]

    def output(self) -> Output:
        rows = tuple(
            (row.configuration, f"{row.episodes}" + (" (stopped)" if row.stopped_early else ""), str(row.collisions),
             rate(row.collision_rate, row.collision_low, row.collision_high),
             rate(row.docked_rate, row.docked_low, row.docked_high),
             difference(row.collision_diff, row.collision_diff_low, row.collision_diff_high),
             difference(row.docked_diff, row.docked_diff_low, row.docked_diff_high),
             "yes" if row.passes else "no", seconds(row.mean_time_to_dock), f"{row.least_d_obs:.2f}")
            for row in self.closed_loop.itertuples(index=False))
        looks = self.config.design.looks
        sailed = (f"{self.config.episodes} episodes" if self.config.full or len(looks) == 1 else
                  f"up to {self.config.episodes} episodes (looks at {', '.join(map(str, looks))}: a configuration stops "
                  "at the first that decides its verdict)")
        title = f"closed loop: {sailed} of {self.config.seconds} s ({self.config.phase}), paired with the agent"
        table = ResultTable(title, ("configuration", "episodes", "hits", "collided [95 %]", "docked [95 %]",
                                    "collided - agent [95 %]", "docked - agent [95 %]", "as agent", "dock (s)",
                                    "min d_obs (m)"), rows)
        lines: Output = [table]
        if len(self.chosen):
            depths = ", ".join(f"{r.action} {r.depth}" for r in self.chosen.itertuples(index=False))
            passed = bool(self.chosen["joint_passed"].iloc[0])
            lines.append(f"five ORTs chosen on {self.config.validation_episodes} validation starts and checked on "
                         f"{self.config.confirmation_episodes} confirmation starts: {depths} "
                         f"({'passed' if passed else 'did not pass'} the paired test there)")
        lines.append(f"tables written to {self.paths[0].parent}")
        return lines


def locks(config: Config) -> tuple[list[str], list[str]]:
    """(read, written) resources of the data directory: the episodes and every model it judges."""
    evaluated = [kind.name for kind in MODEL_KINDS.values() if kind.evaluated]
    return [episodes_resource(), *model_resources(evaluated)], ["evaluation"]


def run(config: Config, data: DataDir, *, quiet: bool = False, scheduler: str | None = None) -> Summary:
    """Run the whole evaluation and write its tables into `data.evaluation_dir`. With a `scheduler`
    address the closed loops run on that Dask cluster, one task per configuration and chunk of
    starts (`dockxai.parallel`), with the same tables."""
    from dockxai.parallel import tasks

    with tasks(scheduler) as runner:
        return _run(config, data, quiet, runner.map if runner.distributed else None)


def _run(config: Config, data: DataDir, quiet: bool, task_map: TaskMap | None) -> Summary:
    import numpy as np

    from dockxai.agent.policy import load_policy
    from dockxai.evaluation.closed_loop import (
        FIVE_ORTS,
        matching,
        sail_sequential,
        single_configurations,
        summarize,
        uniform_sets,
    )
    from dockxai.evaluation.models import ModelLibrary
    from dockxai.evaluation.offline import offline_metrics
    from dockxai.evaluation.scenarios import scenario_configurations, scenario_traces
    from dockxai.simulation.phases import start_region

    agent = load_policy(config.agent)
    library = ModelLibrary(data)
    episodes = data.episodes.read()
    region = start_region(config.phase)
    single = single_configurations(library)
    formulas = _five_formulas(data, library)
    candidates = single + uniform_sets(library) + ([formulas] if formulas is not None else [])
    wants_five = not config.only or any(fnmatch.fnmatchcase(FIVE_ORTS, p) for p in config.only)
    selected = matching(candidates, config.only)
    if not selected and not wants_five:
        raise DockxaiError(f"--only {','.join(config.only)} matches no configuration; there are: "
                           f"{', '.join(c.name for c in candidates)}, {FIVE_ORTS}")
    _check_memory(config, len(selected) + 2, 1 + sum(len(library.available("ort", a)) for a in ACTION_COLUMNS),
                  2 + max((len(library.available("ort", a)) for a in ACTION_COLUMNS), default=0))

    chosen, search, five = _choose_five(config, library, agent, region, quiet, task_map)
    if five is not None and wants_five:
        selected.append(five)
    if selected and selected[0].name != "agent":
        selected.insert(0, next(c for c in single if c.name == "agent"))  # every row is paired with the agent
    eta, nu, target = region.sample(np.random.default_rng(config.seed), config.episodes)
    sailed = sail_sequential(agent, selected, eta, nu, target, config.seconds, quiet=quiet, description="closed loop",
                             design=config.design, margins=config.margins, full=config.full,
                             always_full=always_full(library, selected, chosen), task_map=task_map, jobs=config.jobs)
    outcomes = sailed.outcomes
    results = summarize(outcomes, selected, margins=config.margins, stops=sailed.stops)
    pooled = {name: c for name, c in (("ort-five", five), ("sr-best", formulas)) if c is not None}
    offline = offline_metrics(library, episodes, pooled)
    traces = scenario_traces(agent, scenario_configurations(library, single, five), config.seconds, quiet=quiet)

    inputs = [agent.path] if agent.path else []
    inputs += [data.episodes.path] + [r.path for r in library.refs]
    record = data.provenance("evaluate", parameters=config.parameters(), seed=config.seed, inputs=inputs)
    paths = [
        data.offline.write(offline, record),
        data.chosen_depths.write(chosen, record),
        data.depth_search.write(search, record),
        data.outcomes.write(outcomes, record),
        data.scenarios.write(traces, record),
        data.closed_loop.write(results, record),  # last: the Makefile's target
    ]
    return Summary(config, results, chosen, search, offline, paths)


def _five_formulas(data: DataDir, library):
    """`sr:all:best`: each action's best formula driving it, resolved as `simulate --replace
    all=sr:best` does; None unless every action has formula files."""
    from dockxai.evaluation.closed_loop import FIVE_FORMULAS

    if not all(library.available("sr", action) for action in ACTION_COLUMNS):
        return None
    return library.controller("all=sr:best", name=FIVE_FORMULAS)


def always_full(library, selected: list, chosen: pd.DataFrame) -> set[str]:
    """The configurations a choice or claim of the report rests on, which sail every start: the
    agent; every controller of five models (the uniform depths, DAgger's kept trees, the LMT, the
    five formulas, the chosen ORTs); each action's ORT at its searched and at its chosen depth;
    and each action's best of every other kind with a search log, as `--replace f3=KIND:best`
    resolves it."""
    names = {"agent"} | {c.name for c in selected if c.replaced == "all"}
    for row in chosen.itertuples(index=False):
        names |= {model_name("ort", row.action, int(row.single_depth)), model_name("ort", row.action, int(row.depth))}
    for kind, spec in MODEL_KINDS.items():
        if spec.chosen or not spec.per_action or spec.log is None:
            continue
        for action in ACTION_COLUMNS:
            if library.data.model_log(kind, action).exists():
                try:
                    names.add(model_name(kind, action, library.best_number(kind, action)))
                except DockxaiError:  # a log that flags no best: that kind's rows sail sequentially
                    pass
    return names


def _check_memory(config: Config, configurations: int, validation_configurations: int,
                  confirmation_configurations: int) -> None:
    """Refuse sizes whose rollouts (closed loop, validation, confirmation, scenario traces) cannot fit in memory."""
    from dockxai.evaluation.scenarios import SCENARIOS
    from dockxai.memory import RECORDED_VESSEL_SECOND, Footprint, require, rollout_footprint

    require(rollout_footprint(f"evaluate --episodes {config.episodes} ({configurations} configurations)",
                              episodes=config.episodes, seconds=config.seconds, groups=configurations))
    require(rollout_footprint(f"evaluate --validation-episodes {config.validation_episodes} "
                              f"({validation_configurations} configurations)", episodes=config.validation_episodes,
                              seconds=config.seconds, groups=validation_configurations, option="--validation-episodes"))
    require(rollout_footprint(f"evaluate --confirmation-episodes {config.confirmation_episodes} "
                              f"({confirmation_configurations} configurations)", episodes=config.confirmation_episodes,
                              seconds=config.seconds, groups=confirmation_configurations, option="--confirmation-episodes"))
    # a scenario trace's row has about twice the columns of a recorded episode's (the importances)
    require(Footprint(f"evaluate --seconds {config.seconds} (scenario traces)", "--seconds", config.seconds,
                      2 * RECORDED_VESSEL_SECOND * len(SCENARIOS)))


def _choose_five(config: Config, library, agent, region, quiet: bool, task_map: TaskMap | None):
    """The five ORTs' depths chosen on the validation starts: (chosen table, search steps, configuration)."""
    import numpy as np

    from dockxai.evaluation.closed_loop import FIVE_ORTS, depth_set
    from dockxai.evaluation.depth_choice import confirm_choice, search_joint_depths, search_single_depths
    from dockxai.evaluation.models import Configuration

    fitted = {a: library.available("ort", a) for a in ACTION_COLUMNS}
    if not all(fitted.values()):
        return TABLES["chosen_depths"].empty(), TABLES["depth_search"].empty(), None
    rng = np.random.default_rng(np.random.SeedSequence([config.seed, VALIDATION_STREAM]))
    validation = _PairedSail(agent, region.sample(rng, config.validation_episodes), config, quiet, task_map)

    def sail_singles(pairs: list[tuple[str, int]]) -> tuple:
        configurations = [Configuration(model_name("ort", a, d), {a: library.get("ort", a, d)}) for a, d in pairs]
        return validation(configurations, f"validation: single ORTs {', '.join(f'{a} {d}' for a, d in pairs)}")

    start, by_action = search_single_depths(fitted, sail_singles, config.margins)
    rounds = iter(range(1, 10**6))

    def sail_sets(sets: list[dict[str, int]]) -> list:
        configurations = [depth_set(library, s, f"set {i}") for i, s in enumerate(sets)]
        return validation(configurations, f"validation: joint depths, step {next(rounds)}")[1]

    searched = search_joint_depths(start, fitted, sail_sets, validation.agent_outcome, margins=config.margins,
                                   max_rounds=config.search_rounds)
    rng = np.random.default_rng(np.random.SeedSequence([config.seed, CONFIRMATION_STREAM]))
    confirmation = _PairedSail(agent, region.sample(rng, config.confirmation_episodes), config, quiet, task_map)

    def sail_confirmation(sets: list[dict[str, int]]) -> tuple:
        return confirmation([depth_set(library, s, f"set {i}") for i, s in enumerate(sets)], "confirmation: five ORTs")

    uniform = sorted(set.intersection(*(set(depths) for depths in fitted.values())))
    choice = confirm_choice(searched, sail_confirmation, uniform, margins=config.margins)
    rows = []
    for action in ACTION_COLUMNS:
        alone = by_action[action][start[action]]
        rows.append({"action": action, "depth": choice.depths[action], "single_depth": start[action],
                     "single_collision_rate": alone.collisions / len(alone.collided),
                     "single_docked_rate": alone.dockings / len(alone.docked),
                     "joint_passed": choice.passed, "validation_episodes": config.validation_episodes,
                     "fitted_depths": ",".join(map(str, fitted[action]))})
    chosen = TABLES["chosen_depths"].frame(rows)
    search = choice.steps.astype(TABLES["depth_search"].dtypes)
    return chosen, search, depth_set(library, choice.depths, FIVE_ORTS)


class _PairedSail:
    """Sails configurations on fixed starts, paired with the agent: the agent sails beside the
    first configurations only, and every call returns (its outcome, theirs in order)."""

    def __init__(self, agent, starts: tuple[np.ndarray, np.ndarray, np.ndarray], config: Config, quiet: bool,
                 task_map: TaskMap | None) -> None:
        self.agent, self.starts, self.config, self.quiet, self.task_map = agent, starts, config, quiet, task_map
        self.agent_outcome = None

    def __call__(self, configurations: list, description: str) -> tuple:
        from dockxai.evaluation.closed_loop import outcome_of, sail
        from dockxai.evaluation.models import Configuration

        first = self.agent_outcome is None
        sailed = sail(self.agent, ([Configuration("agent")] if first else []) + configurations, *self.starts,
                      self.config.seconds, quiet=self.quiet, description=description, task_map=self.task_map,
                      jobs=self.config.jobs)
        if first:
            self.agent_outcome = outcome_of(sailed, "agent")
        return self.agent_outcome, [outcome_of(sailed, c.name) for c in configurations]
