"""`dockxai distill`: the smallest DAgger-trained controller that drives as safely as the agent.

A grid of candidates (`--learners` ort, lmt, sr; for the trees every `--depths` x `--leaf-features`,
for the formulas every `--lengths`) is trained one by one with DAgger (`dockxai.distillation.dagger`
with the learner of `dockxai dagger`, `--iterations` per candidate, its kept iteration chosen on
DAgger's own validation starts) and written as `models/distill/<action>/candidate_<n>.json`, n
encoding the candidate's settings (`dockxai.distillation.candidates`: 1023 is ORT depth 2 with 3
states per leaf, 3010 formulas of length 10; `--replace all=distill:1023`). Each candidate, read
back from its files, then sails the sweep's validation starts (`SeedSequence([seed, 3])`, apart
from DAgger's and from evaluate's starts) beside the agent, so that its collisions and dockings
pair with the agent's; its size is that of `dockxai.evaluation.size`.

`distill/front.parquet` holds one row per candidate: its size, the paired differences to the agent
with their intervals, `passes` (`--collision-margin`, `--docked-margin`), `chosen` (the smallest
passing candidate, `dockxai.evaluation.front`) and `on_front` (Pareto-optimal in size against the
collision difference). The chosen controller then sails `--confirm-episodes` starts of a stream of
their own (`SeedSequence([seed, 4])`) beside the agent: `distill/confirmation.parquet`. When no
candidate passes, nothing is chosen and the confirmation table has no row.

Every finished candidate (its files, its outcomes on the validation starts) is kept under
`distill/checkpoint/`; a rerun with the same options and inputs trains only the others. A
candidate whose five files were trained with the same DAgger settings, seed and inputs (their
provenance says so) is not trained again but only sailed: a sweep that changes how it judges
(`--validation-episodes`, the margins, `--confirm-episodes`) or widens the grid reuses the models. With
`--scheduler` the fits and closed loops run on that Dask cluster, with the same files.
"""

from __future__ import annotations

import json
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from dockxai import ACTION_COLUMNS
from dockxai.catalogue import ALL, model_name
from dockxai.errors import DockxaiError
from dockxai.layout import DataDir
from dockxai.locking import episodes_resource, model_resources
from dockxai.stages._config import (
    MarginSettings,
    at_least,
    check_agent,
    check_jobs,
    check_phase,
    cli,
    flag,
    normalize,
    one_of,
)
from dockxai.stages._output import Output, ResultTable, difference, rate

if TYPE_CHECKING:
    import numpy as np
    import pandas as pd

    from dockxai.distillation.candidates import Candidate
    from dockxai.evaluation.depth_choice import Outcome
    from dockxai.parallel import TaskMap

COMMAND = "distill"
HELP = """Sweep DAgger-trained controllers over sizes (tree depths, states per leaf, formula lengths) and choose the
smallest that drives as safely as the agent; writes DATA_DIR/distill/front.parquet, distill/confirmation.parquet and
models/distill/ACTION/candidate_N.json."""
RESUME_HINT = "the finished candidates were kept: rerun the same command to train only the others"

LEARNERS = ("ort", "lmt", "sr")
"""`--learners` values, in the order the grid lists them."""
WEIGHTINGS = ("none", "criticality", "proximity")
VALIDATION_STREAM = 3
"""The sweep's validation starts come from `SeedSequence([seed, VALIDATION_STREAM])` (evaluate's use 1 and 2)."""
CONFIRMATION_STREAM = 4
"""The confirmation starts of the chosen candidate come from `SeedSequence([seed, CONFIRMATION_STREAM])`."""
KIND = "distill"


def _whole_numbers(name: str) -> Any:
    """The `cli(...)` of a comma list of whole numbers."""
    def parse(text: str) -> tuple[int, ...]:
        parts = [part.strip() for part in text.split(",") if part.strip()]
        if not all(part.isascii() and part.isdigit() for part in parts):
            raise DockxaiError(f"{flag(name)} {text!r} is not a comma list of whole numbers; pass e.g. 1,2,3")
        return tuple(int(part) for part in parts)

    return cli(parse=parse, show=lambda values: ",".join(map(str, values)))


@dataclass(frozen=True)
class Config(MarginSettings):
    """The grid of candidates, their DAgger runs and the closed loops that judge them."""

    learners: tuple[str, ...] = ("ort", "sr")
    """Comma list of learners: ort, lmt (trees of every --depths x --leaf-features), sr (formulas of every --lengths)."""
    depths: tuple[int, ...] = field(default=(1, 2, 3), metadata=_whole_numbers("depths"))
    """Comma list of tree depths."""
    leaf_features: tuple[int, ...] = field(default=(2, 3, 8), metadata=_whole_numbers("leaf_features"))
    """Comma list of the most states each leaf's linear model may use (0-9; 9: all nine; the contact flag l is 0 on
    almost every row, so 8 is about as many as a leaf can use)."""
    lengths: tuple[int, ...] = field(default=(5, 9, 15), metadata=_whole_numbers("lengths"))
    """Comma list of formula lengths in nodes (with --learners sr)."""
    collision_margin: float = 0.005
    """Paired test: the upper 95 % bound of (collision rate - the agent's) may be at most this (the sweep claims
    parity at a resolution its 10,000 confirmation starts give, so its margins are half of evaluate's)."""
    docked_margin: float = 0.01
    """Paired test: the lower 95 % bound of (docked rate - the agent's) may be no lower than minus this."""
    iterations: int = 20
    """DAgger iterations per candidate after iteration 0 (plain imitation), as `dockxai dagger` runs them."""
    episodes: int = 100
    """New DAgger episodes rolled out per iteration."""
    seconds: int = 500
    """Length of every new DAgger episode (s)."""
    validation_seconds: int = 1000
    """Length of every closed-loop episode (s): DAgger's validation, the sweep's and the confirmation."""
    dagger_validation_episodes: int = 1000
    """Starts on which each DAgger run chooses its kept iteration (its own stream, not the sweep's)."""
    validation_episodes: int = 5000
    """The sweep's validation starts, paired with the agent, on which the candidates are compared and chosen (sailing
    is cheap beside DAgger, and 1000 starts leave the collision difference an interval about 1 pp wide)."""
    confirm_episodes: int = 10_000
    """Starts of a stream of their own on which the chosen candidate is sailed again beside the agent."""
    beta: float = 0.5
    """The agent acts with probability beta^i at each vessel-step of DAgger iteration i."""
    weighting: str = "criticality"
    """DAgger's state weights from iteration 1: criticality, proximity or none."""
    restarts: int = 1
    """ORT only: local-search restarts per fit."""
    sr_evaluations: int = 20_000
    """sr only: the engine's evaluation budget per action and iteration."""
    jobs: int = -1
    """Fits and closed loops run over this many processes; -1: all cores (with --scheduler: the cluster's workers).
    The files do not depend on it."""
    phase: str = "LP4"
    """Learning phase whose start region gives every start."""
    seed: int = 0
    """Seed of the starts, the DAgger runs and the searches."""
    agent: Path | None = field(default=None, compare=False)
    """Agent file (default: the shipped agent); it must be the agent that collected the episodes."""

    def __post_init__(self) -> None:
        normalize(self, "learners", lambda names: tuple(str(n).strip().lower() for n in names))
        normalize(self, "weighting", str.lower)
        normalize(self, "phase", str.upper)
        super().__post_init__()
        check_agent(self.agent)
        for learner in self.learners:
            one_of("learners", learner, LEARNERS)
        if len(set(self.learners)) != len(self.learners):
            raise DockxaiError(f"--learners {','.join(self.learners)} names a learner twice; name each once")
        one_of("weighting", self.weighting, WEIGHTINGS)
        at_least("iterations", self.iterations, 0)
        for name in ("episodes", "seconds", "validation_seconds", "dagger_validation_episodes", "validation_episodes",
                     "confirm_episodes", "restarts"):
            at_least(name, getattr(self, name), 1)
        if not (isinstance(self.beta, (int, float)) and 0.0 <= self.beta <= 1.0):
            raise DockxaiError(f"--beta must be between 0 and 1 (the agent's share at iteration 1), got {self.beta}")
        check_jobs(self.jobs)
        check_phase(self.phase)
        if self.seed < 0:
            raise DockxaiError(f"--seed must be at least 0, got {self.seed}")
        if not self.learners:
            raise DockxaiError("--learners is empty: the grid has no candidate; pass e.g. --learners ort,sr")
        trees = [learner for learner in self.learners if learner != "sr"]
        if trees and not (self.depths and self.leaf_features):
            empty = "--depths" if not self.depths else "--leaf-features"
            raise DockxaiError(f"{empty} is empty: the grid has no {trees[0]} candidate; pass e.g. {empty} 1,2")
        if "sr" in self.learners and not self.lengths:
            raise DockxaiError("--lengths is empty: the grid has no formula candidate; pass e.g. --lengths 5,9,15")
        for candidate in self.candidates():  # every setting checked as `dagger` checks it
            self.dagger(candidate)

    def candidates(self) -> list[Candidate]:
        """The grid, in order: by learner as listed, then depth and leaf features (trees) or length (formulas)."""
        from dockxai.distillation.candidates import Candidate

        grid = []
        for learner in self.learners:
            try:
                if learner == "sr":
                    grid += [Candidate("sr", length=length) for length in sorted(set(self.lengths))]
                else:
                    grid += [Candidate(learner, depth=d, leaf_features=k) for d in sorted(set(self.depths))
                             for k in sorted(set(self.leaf_features))]
            except ValueError as error:
                option = "--lengths" if learner == "sr" else "--depths or --leaf-features"
                raise DockxaiError(f"{option}: {error}") from None
        return grid

    def dagger(self, candidate: Candidate) -> Any:
        """The `dockxai dagger` settings of one candidate (its Config; DockxaiError for a bad value)."""
        from dockxai.stages import dagger as dagger_stage

        tree = candidate.learner != "sr"
        return dagger_stage.Config(
            model=candidate.learner, depth=candidate.depth if tree else 1,
            leaf_features=candidate.max_leaf_features if tree else None,
            length=candidate.length if not tree else dagger_stage.Config.length, iterations=self.iterations,
            episodes=self.episodes, seconds=self.seconds, validation_seconds=self.validation_seconds, beta=self.beta,
            weighting=self.weighting, validation_episodes=self.dagger_validation_episodes, restarts=self.restarts,
            sr_evaluations=self.sr_evaluations,
            sr_population=min(dagger_stage.Config.sr_population, self.sr_evaluations), jobs=self.jobs,
            phase=self.phase, seed=self.seed, agent=self.agent)

    def parameters(self) -> dict[str, Any]:
        """What the provenance of every file records."""
        return {"learners": list(self.learners), "depths": list(self.depths), "leaf_features": list(self.leaf_features),
                "lengths": list(self.lengths), "iterations": self.iterations, "episodes": self.episodes,
                "seconds": self.seconds, "validation_seconds": self.validation_seconds,
                "dagger_validation_episodes": self.dagger_validation_episodes,
                "validation_episodes": self.validation_episodes, "confirm_episodes": self.confirm_episodes,
                "beta": self.beta, "weighting": self.weighting, "restarts": self.restarts,
                "sr_evaluations": self.sr_evaluations, "phase": self.phase, "collision_margin": self.collision_margin,
                "docked_margin": self.docked_margin}


def controller_text(number: int) -> str:
    """The `--replace` text of candidate `number`: `all=distill:<n>`."""
    return f"{ALL}={model_name(KIND, number=number)}"


@dataclass(frozen=True)
class Summary:
    """The front, the confirmation and what was written."""

    config: Config
    front: pd.DataFrame
    confirmation: pd.DataFrame
    agent_size: int
    paths: tuple[Path, ...]
    resumed: int
    """Candidates a checkpoint held."""
    reused: int
    """Candidates whose model files were trained with the same DAgger settings and inputs (only sailed again)."""
    wall_seconds: float

    def output(self) -> Output:
        c = self.config
        rows = []
        for row in self.front.itertuples(index=False):
            settings = (f"length {row.length}" if row.learner == "sr" else
                        f"depth {row.depth}, k {'all' if row.leaf_features == 9 else row.leaf_features}")
            rows.append((row.controller, f"{row.learner} {settings}", f"{row.size:,}",
                         rate(row.collision_rate, row.collision_low, row.collision_high),
                         rate(row.docked_rate, row.docked_low, row.docked_high),
                         difference(row.collision_diff, row.collision_diff_low, row.collision_diff_high),
                         difference(row.docked_diff, row.docked_diff_low, row.docked_diff_high),
                         "yes" if row.passes else "no", "chosen" if row.chosen else "", "front" if row.on_front else "",
                         f"{row.dagger_seconds:.0f}"))
        first = self.front.iloc[0] if len(self.front) else None
        title = (f"distill: {len(self.front)} candidates, {c.iterations} DAgger iterations each, judged on "
                 f"{c.validation_episodes} validation starts paired with the agent"
                 + ("" if first is None else f" (agent: collided {first.agent_collision_rate:.1%}, docked "
                                             f"{first.agent_docked_rate:.1%}; size {self.agent_size:,})")
                 + f"; margins {c.margins_text()}")
        lines: Output = [ResultTable(title, ("controller", "candidate", "size", "collided [95 %]", "docked [95 %]",
                                             "collision diff", "docked diff", "passes", "", "", "dagger s"),
                                     tuple(rows), labels=2)]
        if self.confirmation.empty:
            lines.append("no candidate passes on the validation starts: nothing chosen, nothing confirmed")
        else:
            row = self.confirmation.iloc[0]
            lines.append(f"chosen {row['controller']} (size {row['size']:,}) on {row['episodes']:,} confirmation starts: "
                         "collided "
                         f"{rate(row.collision_rate, row.collision_low, row.collision_high, 2)} against the agent's "
                         f"{row.agent_collision_rate:.2%}, difference "
                         f"{difference(row.collision_diff, row.collision_diff_low, row.collision_diff_high)}; docked "
                         f"{rate(row.docked_rate, row.docked_low, row.docked_high, 2)} against "
                         f"{row.agent_docked_rate:.2%}, difference "
                         f"{difference(row.docked_diff, row.docked_diff_low, row.docked_diff_high)}: "
                         f"{'passes' if row.passes else 'fails'} {c.margins_text()}")
        if self.resumed:
            lines.append(f"resumed: {self.resumed} candidates came from the checkpoint")
        if self.reused:
            lines.append(f"reused: {self.reused} candidates' model files were trained with the same DAgger settings and "
                         "inputs, so they were only sailed again")
        models = self.paths[0].parent.parent / "models" / KIND if self.paths else Path()
        lines.append(f"written: {', '.join(map(str, self.paths))}, {models}/<action>/candidate_<n>.json; "
                     f"wall time {self.wall_seconds:.0f} s")
        return lines


def locks(config: Config) -> tuple[list[str], list[str]]:
    """(read, written) resources of the data directory."""
    return [episodes_resource()], [*model_resources([KIND]), "distill"]


def run(config: Config, data: DataDir, *, quiet: bool = False, scheduler: str | None = None) -> Summary:
    """Train, sail and judge every candidate, write the front, confirm the chosen one. With a
    `scheduler` address the fits and the closed loops run on that Dask cluster (the same files)."""
    from dockxai.parallel import tasks

    with tasks(scheduler, jobs=config.jobs) as runner:
        return _run(config, data, quiet, runner.map if runner.distributed else None)


def _run(config: Config, data: DataDir, quiet: bool, task_map: TaskMap | None) -> Summary:
    import numpy as np

    from dockxai.evaluation.closed_loop import outcome_of, sail
    from dockxai.evaluation.models import Configuration
    from dockxai.evaluation.size import agent_size
    from dockxai.memory import require
    from dockxai.simulation.phases import start_region
    from dockxai.stages import dagger as dagger_stage
    from dockxai.storage import file_hash

    started = time.perf_counter()
    candidates = config.candidates()
    episodes_file = data.episodes
    rows = episodes_file.row_count()
    for candidate in candidates:
        require(dagger_stage._footprint(config.dagger(candidate), rows))
    initial, agent = dagger_stage.collected_episodes(data, config.agent)
    region = start_region(config.phase)
    seconds = config.validation_seconds

    def starts(stream: int, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return region.sample(np.random.default_rng(np.random.SeedSequence([config.seed, stream])), n)

    inputs = [episodes_file.path, agent.path]
    checkpoint = _Checkpoint(data, {"parameters": config.parameters(), "seed": config.seed,
                                    "inputs": {"episodes": file_hash(episodes_file.path), "agent": agent.sha256}})
    validation = starts(VALIDATION_STREAM, config.validation_episodes)
    agent_outcome = checkpoint.outcome("agent")
    if agent_outcome is None:
        sailed = sail(agent, [Configuration("agent")], *validation, seconds, quiet=quiet,
                      description="distill: the agent on the validation starts", task_map=task_map, jobs=config.jobs)
        agent_outcome = outcome_of(sailed, "agent")
        checkpoint.save_outcome("agent", agent_outcome, {})
    record = data.provenance("distill", parameters=config.parameters(), seed=config.seed, inputs=inputs)
    sailed_candidates, details, resumed, reused = [], [], 0, 0
    for index, candidate in enumerate(candidates, start=1):
        name = controller_text(candidate.number)
        outcome, detail = checkpoint.outcome(str(candidate.number)), checkpoint.detail(str(candidate.number))
        if outcome is not None and all(data.model(KIND, a, candidate.number).exists() for a in ACTION_COLUMNS):
            resumed += 1
        else:
            label = f"candidate {index}/{len(candidates)} ({candidate.describe()})"
            detail = _trained(data, candidate, config, record)
            if detail is None:
                detail = _train(config, data, candidate, initial, agent, label, record, quiet, task_map)
            else:
                reused += 1
            configuration = _configuration(data, candidate)
            sailed = sail(agent, [configuration], *validation, seconds, quiet=quiet,
                          description=f"{label}: validation", task_map=task_map, jobs=config.jobs)
            outcome = outcome_of(sailed, name)
            detail["size"] = _size(configuration)
            checkpoint.save_outcome(str(candidate.number), outcome, detail)
        sailed_candidates.append((candidate, outcome))
        details.append(detail)
    front = _front_table(config, sailed_candidates, details, agent_outcome)
    size = agent_size(agent)
    front_file = data.table("distill_front")
    paths = [front_file.write(front, {**record, "agent_size": size})]
    confirmation = _confirm(config, data, front, agent, starts(CONFIRMATION_STREAM, config.confirm_episodes), quiet,
                            task_map)
    paths.append(data.table("distill_confirmation").write(confirmation, {**record, "agent_size": size}))
    checkpoint.remove()
    return Summary(config, front, confirmation, size, tuple(paths), resumed, reused, time.perf_counter() - started)


def _train(config: Config, data: DataDir, candidate: Candidate, initial: pd.DataFrame, agent: Any, label: str,
           record: dict[str, Any], quiet: bool, task_map: TaskMap | None) -> dict[str, Any]:
    """DAgger for one candidate; its kept models written as `distill` files. Returns its details."""
    from dockxai.distillation import DockingEnvironment, dagger
    from dockxai.progress import progress_bar
    from dockxai.simulation.phases import start_region
    from dockxai.stages import dagger as dagger_stage

    settings = config.dagger(candidate)
    started = time.perf_counter()
    with progress_bar(quiet=quiet) as bar:
        task = bar.add_task(label, total=settings.iterations + 1, status="")

        def progress(event: Any) -> None:
            bar.update(task, completed=event.iteration, status=f"iteration {event.iteration}: "
                       f"{dagger_stage.PHASES.get(event.phase, event.phase)} {event.completed}/{event.total}")

        try:
            result = dagger(initial, agent.policy.act, dagger_stage._learner(settings, task_map),
                            DockingEnvironment(region=start_region(config.phase)), settings.dagger_config(),
                            progress=progress, task_map=task_map)
        except ValueError as error:
            if candidate.learner != "sr":
                raise
            raise DockxaiError(f"distill, {candidate.describe()}: {error}; drop that length from --lengths") from None
        bar.update(task, completed=settings.iterations + 1, status=f"kept iteration {result.kept_iteration}")
    seconds = time.perf_counter() - started
    parameters = {**record["parameters"], **candidate.settings(), "kept_iteration": result.kept_iteration,
                  "dagger": settings.settings(), "dagger_seconds": seconds}
    for action in ACTION_COLUMNS:
        path = data.model(KIND, action, candidate.number)
        data.create(path.parent)
        dagger_stage.save_fitted(result.models[action], path, {**record, "parameters": {**parameters, "action": action}})
    return {"kept_iteration": int(result.kept_iteration), "dagger_seconds": seconds}


def _trained(data: DataDir, candidate: Candidate, config: Config, record: dict[str, Any]) -> dict[str, Any] | None:
    """The details of the candidate's model files when all five were trained by DAgger with this
    run's settings, seed and inputs (a sweep that only changes how it judges reuses them), else None."""
    import numpy as np

    from dockxai.symbolic import read_document
    from dockxai.trees.export import read_model_document

    wanted = json.loads(json.dumps(config.dagger(candidate).settings()))
    kept = set()
    for action in ACTION_COLUMNS:
        path = data.model(KIND, action, candidate.number)
        if not path.exists():
            return None
        try:
            document = read_document(path) if candidate.learner == "sr" else read_model_document(path)
        except ValueError:
            return None
        provenance = document["provenance"]
        parameters = provenance.get("parameters", {})
        if (parameters.get("dagger") != wanted or provenance.get("seed") != record["seed"]
                or provenance.get("inputs") != record["inputs"] or parameters.get("action") != action):
            return None
        kept.add(parameters.get("kept_iteration"))
    if len(kept) != 1 or not isinstance(next(iter(kept)), int):
        return None
    return {"kept_iteration": kept.pop(), "dagger_seconds": float(parameters.get("dagger_seconds", np.nan))}


def _configuration(data: DataDir, candidate: Candidate) -> Any:
    """The candidate's five models read back from their files, as a closed-loop configuration."""
    from dockxai.evaluation.models import ModelLibrary

    name = controller_text(candidate.number)
    return ModelLibrary(data).controller(name, name=name)


def _size(configuration: Any) -> int:
    from dockxai.evaluation.size import configuration_size

    return int(configuration_size(configuration))


def _front_table(config: Config, sailed: list[tuple[Candidate, Outcome]], details: list[dict[str, Any]],
                 agent: Outcome) -> pd.DataFrame:
    from dockxai.evaluation.front import Sailed, front_rows
    from dockxai.tables import TABLES

    rows = front_rows([Sailed(controller_text(c.number), d["size"], o) for (c, o), d in zip(sailed, details)], agent,
                      config.margins)
    agent_rates = _agent_rates(agent)
    for row, (candidate, _), detail in zip(rows, sailed, details):
        row.update(candidate=candidate.number, learner=candidate.learner,
                   depth=-1 if candidate.depth is None else candidate.depth,
                   leaf_features=-1 if candidate.leaf_features is None else candidate.leaf_features,
                   length=-1 if candidate.length is None else candidate.length, kept_iteration=detail["kept_iteration"],
                   dagger_seconds=detail["dagger_seconds"], collision_margin=config.collision_margin,
                   docked_margin=config.docked_margin, **agent_rates)
    return TABLES["distill_front"].frame(rows)


def _agent_rates(agent: Outcome) -> dict[str, float]:
    return {"agent_collision_rate": agent.collisions / len(agent.collided),
            "agent_docked_rate": agent.dockings / len(agent.docked)}


def _confirm(config: Config, data: DataDir, front: pd.DataFrame, agent: Any, starts: tuple[np.ndarray, ...],
             quiet: bool, task_map: TaskMap | None) -> pd.DataFrame:
    """The chosen candidate and the agent on the confirmation starts: one row (none when nothing was chosen)."""
    from dockxai.distillation.candidates import Candidate
    from dockxai.evaluation.closed_loop import outcome_of, sail
    from dockxai.evaluation.front import Sailed, front_rows
    from dockxai.evaluation.models import Configuration
    from dockxai.tables import TABLES

    spec = TABLES["distill_confirmation"]
    chosen = front[front["chosen"]]
    if chosen.empty:
        return spec.empty()
    number = int(chosen["candidate"].iloc[0])
    configuration = _configuration(data, Candidate.of(number))
    sailed = sail(agent, [Configuration("agent"), configuration], *starts, config.validation_seconds, quiet=quiet,
                  description=f"distill: confirming {configuration.name}", task_map=task_map, jobs=config.jobs)
    agent_outcome = outcome_of(sailed, "agent")
    (row,) = front_rows([Sailed(configuration.name, int(chosen["size"].iloc[0]), outcome_of(sailed, configuration.name))],
                        agent_outcome, config.margins)
    row.update(candidate=number, collision_margin=config.collision_margin, docked_margin=config.docked_margin,
               **_agent_rates(agent_outcome))
    return spec.frame([{name: row[name] for name in spec.schema}])


class _Checkpoint:
    """The finished parts of a sweep under `distill/checkpoint/`: `run.json` naming the run, and per
    finished part (the agent, each candidate) its outcomes on the validation starts and its details."""

    def __init__(self, data: DataDir, key: dict[str, Any]) -> None:
        self.data, self.key = data, json.loads(json.dumps(key))
        self.folder = data.root / "distill" / "checkpoint"
        try:
            run = json.loads((self.folder / "run.json").read_text())
        except (OSError, ValueError):
            run = None
        if run != self.key:
            self.remove()

    def outcome(self, part: str) -> Outcome | None:
        """The outcome of a finished part, or None."""
        from dockxai.evaluation.depth_choice import Outcome
        from dockxai.storage import read_table

        path = self.folder / f"{part}.parquet"
        if not path.exists():
            return None
        try:
            frame = read_table(path)
            return Outcome(frame["collided"].to_numpy(bool), frame["docked"].to_numpy(bool))
        except (OSError, ValueError, KeyError, DockxaiError):
            return None

    def detail(self, part: str) -> dict[str, Any]:
        try:
            return json.loads((self.folder / f"{part}.json").read_text())
        except (OSError, ValueError):
            return {}

    def save_outcome(self, part: str, outcome: Outcome, detail: dict[str, Any]) -> None:
        """Keep a finished part: its details, then its outcomes (written last: they mark it finished)."""
        import pandas as pd

        from dockxai.stages import dagger as dagger_stage
        from dockxai.storage import write_table

        self.data.create(self.folder)
        if not (self.folder / "run.json").exists():
            dagger_stage._write_json(self.folder / "run.json", self.key)
        dagger_stage._write_json(self.folder / f"{part}.json", detail)
        frame = pd.DataFrame({"collided": outcome.collided, "docked": outcome.docked})
        write_table(frame, self.folder / f"{part}.parquet", {"stage": "distill", "checkpoint": True})

    def remove(self) -> None:
        shutil.rmtree(self.folder, ignore_errors=True)
