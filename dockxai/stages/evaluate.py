"""`dockxai evaluate`: every fitted model judged offline and in closed loop, and scenario traces.

Offline: MAE, MSE and R^2 on the test split for each model, action and depth, and for the LMT
and the five chosen ORTs over all actions pooled. Closed loop: every configuration (the agent
alone; the LMT replacing each action and all five; each ORT and NNRT depth replacing its action;
the five chosen ORTs together) sails the same starts, drawn once from the seed, batched in one
rollout. The chosen ORT depth of an action is the one with the lowest single-action collision
rate, ties going to the shallower tree (thesis Table 4.9). Writes the `evaluation/` tables.
"""

from __future__ import annotations

import fnmatch
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from dockxai.errors import DockxaiError
from dockxai.layout import DataDir
from dockxai.stages._config import at_least, check_agent, check_phase
from dockxai.stages._output import Output, ResultTable, seconds
from dockxai.storage import provenance


@dataclass(frozen=True)
class Config:
    """What the closed-loop runs are made of; every field but `agent` is recorded in the provenance."""

    episodes: int = 100
    """Random starts shared by every configuration (paired comparison)."""
    seconds: int = 1000
    """Episode length (s)."""
    phase: str = "LP4"
    """Learning phase whose start region gives the starts."""
    only: tuple[str, ...] = ()
    """Comma list of configuration names or patterns, e.g. agent,lmt:all,ort:f3:* (empty: all)."""
    seed: int = 0
    """Seed of the starts."""
    agent: Path | None = field(default=None, compare=False)
    """Agent file (default: the shipped agent)."""

    def __post_init__(self) -> None:
        check_agent(self.agent)
        at_least("episodes", self.episodes, 1)
        at_least("seconds", self.seconds, 1)
        check_phase(self.phase)

    def parameters(self) -> dict[str, object]:
        return {"episodes": self.episodes, "seconds": self.seconds, "phase": self.phase, "only": self.only,
                "seed": self.seed}


@dataclass(frozen=True)
class Summary:
    """The tables `run` wrote (closed loop last: it is the Makefile's target)."""

    config: Config
    closed_loop: pd.DataFrame
    chosen: pd.DataFrame
    offline: pd.DataFrame
    paths: list[Path]

    def output(self) -> Output:
        rows = tuple(
            (row.configuration, str(row.collisions),
             f"{row.collision_rate:.0%} [{row.collision_low:.0%}, {row.collision_high:.0%}]",
             f"{row.docked_rate:.0%}", seconds(row.mean_time_to_dock), f"{row.least_d_obs:.2f}")
            for row in self.closed_loop.itertuples(index=False))
        title = f"closed loop: {self.config.episodes} episodes of {self.config.seconds} s ({self.config.phase})"
        table = ResultTable(title, ("configuration", "hits", "collided [95 %]", "docked", "dock (s)", "min d_obs (m)"), rows)
        return [table, f"tables written to {self.paths[0].parent}"]


def run(config: Config, data: DataDir, *, quiet: bool = False) -> Summary:
    """Run the whole evaluation and write its tables into `data.evaluation_dir`."""
    from dockxai.agent.policy import load_policy, use_one_thread
    from dockxai.evaluation.closed_loop import FIVE_ORTS, choose_depths, closed_loop, five_orts, matching, single_configurations
    from dockxai.evaluation.models import ModelLibrary
    from dockxai.evaluation.offline import offline_metrics
    from dockxai.evaluation.scenarios import scenario_configurations, scenario_traces
    from dockxai.simulation.phases import start_region

    agent = load_policy(config.agent)
    use_one_thread()
    library = ModelLibrary(data)
    episodes = data.episodes.read()
    single = single_configurations(library)
    selected = matching(single, config.only)
    wants_five = not config.only or any(fnmatch.fnmatchcase(FIVE_ORTS, p) for p in config.only)
    if not selected and not wants_five:
        raise DockxaiError(f"--only {','.join(config.only)} matches no configuration; there are: "
                           f"{', '.join(c.name for c in single)}, {FIVE_ORTS}")
    eta, nu, target = start_region(config.phase).sample(np.random.default_rng(config.seed), config.episodes)
    results = closed_loop(agent, selected, eta, nu, target, config.seconds, quiet=quiet, description="closed loop")
    chosen = choose_depths(results, library)
    five = five_orts(library, chosen)
    if five is not None and wants_five:
        more = closed_loop(agent, [five], eta, nu, target, config.seconds, quiet=quiet, description="five ORTs")
        results = pd.concat([results, more], ignore_index=True) if len(results) else more
    offline = offline_metrics(library, episodes, five)
    traces = scenario_traces(agent, scenario_configurations(library, single, five), config.seconds, quiet=quiet)

    inputs = [agent.path] if agent.path else []
    inputs += [data.episodes.path] + [r.path for r in library.refs]
    record = provenance("evaluate", parameters=config.parameters(), seed=config.seed, inputs=inputs)
    paths = [
        data.offline.write(offline, record),
        data.chosen_depths.write(chosen, record),
        data.scenarios.write(traces, record),
        data.closed_loop.write(results, record),  # last: the Makefile's target
    ]
    return Summary(config, results, chosen, offline, paths)
