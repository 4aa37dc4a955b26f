"""`dockxai evaluate`: every fitted model judged offline and in closed loop, and scenario traces.

Offline: MAE, MSE and R^2 on the test split for each model, action and depth, and for the LMT
and the five chosen ORTs over all actions pooled. Closed loop: every configuration (the agent
alone; the LMT replacing each action and all five; each ORT and NNRT depth replacing its action;
the five chosen ORTs together) sails the same starts, drawn once from the seed, batched in one
rollout. The chosen ORT depth of an action is the one with the lowest single-action collision
rate, ties going to the shallower tree (thesis Table 4.9).
"""

from __future__ import annotations

import fnmatch
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from dockxai import ACTION_COLUMNS, POSE_COLUMNS, STATE_COLUMNS
from dockxai.agent.policy import AgentFile
from dockxai.dataset import episodes_path, load_episodes, split_arrays
from dockxai.errors import DockxaiError
from dockxai.evaluation.metrics import rate_summary, regression_scores
from dockxai.evaluation.models import Configuration, GroupedController, ModelLibrary
from dockxai.progress import progress_bar
from dockxai.simulation.harbour import BERTH
from dockxai.simulation.phases import TABLE_4_1_POSE, start_region
from dockxai.simulation.rollout import rollout
from dockxai.storage import provenance, write_table

OUTPUT_DIR = Path("evaluation")
FIVE_ORTS = "ort:all:chosen"
SCENARIOS = ("agent", "lmt:all", "ort:f3:1", "ort:f3:8", FIVE_ORTS)
"""Configurations traced from the thesis' Table 4.1 pose (the nearest fitted f3 depth stands in)."""


@dataclass(frozen=True)
class EvaluateConfig:
    """What the closed-loop runs are made of."""

    episodes: int = 100
    """Random starts shared by every configuration."""
    seconds: int = 1000
    """Episode length (s)."""
    phase: str = "LP4"
    """Learning phase whose start region gives the starts."""
    only: tuple[str, ...] = ()
    """Configuration names or shell patterns to run (e.g. `agent`, `ort:f3:*`); empty runs all."""
    seed: int = 0


def single_configurations(library: ModelLibrary) -> list[Configuration]:
    """The agent alone, then each model replacing the action(s) it was fitted for."""
    configurations = [Configuration("agent")]
    if any(r.kind == "lmt" for r in library.refs):
        configurations += [Configuration(f"lmt:{a}", {a: library.get("lmt", a)}) for a in ACTION_COLUMNS]
        configurations.append(Configuration("lmt:all", {a: library.get("lmt", a) for a in ACTION_COLUMNS}))
    for ref in library.refs:
        if ref.kind != "lmt":
            configurations.append(Configuration(ref.label, {ref.action: library.get(ref.kind, ref.action, ref.depth)}))
    return configurations


def selected(configurations: list[Configuration], only: tuple[str, ...]) -> list[Configuration]:
    if not only:
        return configurations
    return [c for c in configurations if any(fnmatch.fnmatchcase(c.name, pattern) for pattern in only)]


def closed_loop(agent: AgentFile, configurations: list[Configuration], eta, nu, target, seconds: int, *,
                quiet: bool, description: str) -> pd.DataFrame:
    """Run every configuration on the same starts in one batched rollout; one row per configuration."""
    episodes = len(eta)
    controller = GroupedController(agent.policy.act, configurations, episodes)
    repeat = len(configurations)
    with progress_bar(quiet=quiet) as bar:
        task = bar.add_task(description, total=seconds, status=f"{repeat} configurations x {episodes} episodes")
        result = rollout(controller, np.tile(eta, (repeat, 1)), np.tile(nu, (repeat, 1)), np.tile(target, (repeat, 1)),
                         seconds, record=False, on_step=lambda k: bar.update(task, completed=k))
    rows = []
    for g, configuration in enumerate(configurations):
        group = slice(g * episodes, (g + 1) * episodes)
        collided, docked = rate_summary(result.collided[group]), rate_summary(result.docked[group])
        kinds = sorted({m.ref.kind for m in configuration.models.values()}) or ["agent"]
        depths = sorted({m.ref.depth for m in configuration.models.values() if m.ref.depth is not None})
        rows.append({
            "configuration": configuration.name, "kind": "+".join(kinds), "replaced": configuration.replaced,
            "depth": depths[0] if len(depths) == 1 else -1, "episodes": episodes,
            "collisions": int(result.collided[group].sum()),
            "collision_rate": collided["rate"], "collision_low": collided["low"], "collision_high": collided["high"],
            "docked_rate": docked["rate"], "docked_low": docked["low"], "docked_high": docked["high"],
            "mean_time_to_dock": float(np.nanmean(result.time_to_dock[group])) if result.docked[group].any() else np.nan,
            "least_d_obs": float(result.least_d_obs[group].min()),
            "mean_least_d_obs": float(result.least_d_obs[group].mean()),
        })
    return pd.DataFrame(rows)


def choose_depths(results: pd.DataFrame, library: ModelLibrary) -> pd.DataFrame:
    """Per action, the ORT depth with the lowest single-action collision rate (ties: shallower)."""
    rows = []
    for action in ACTION_COLUMNS:
        mine = results[results["configuration"].str.fullmatch(f"ort:{action}:\\d+")]
        if mine.empty:
            continue
        best = mine.sort_values(["collision_rate", "depth"]).iloc[0]
        rows.append({"action": action, "depth": int(best["depth"]), "collision_rate": float(best["collision_rate"]),
                     "fitted_depths": ",".join(map(str, library.available("ort", action)))})
    return pd.DataFrame(rows, columns=["action", "depth", "collision_rate", "fitted_depths"])


def offline_metrics(library: ModelLibrary, episodes: pd.DataFrame, chosen: pd.DataFrame) -> pd.DataFrame:
    """Test-split MAE, MSE, R^2 per model and action, plus LMT and chosen ORTs over all actions."""
    X, Y = split_arrays(episodes, "test")
    rows = []
    for ref in library.refs:
        actions = ACTION_COLUMNS if ref.kind == "lmt" else (ref.action,)
        predictions = {a: library.get(ref.kind, a, ref.depth).predict(X) for a in actions}
        for action, prediction in predictions.items():
            rows.append({"model": ref.kind, "action": action, "depth": ref.depth or -1,
                         **regression_scores(Y[:, ACTION_COLUMNS.index(action)], prediction)})
        if ref.kind == "lmt":
            rows.append({"model": "lmt", "action": "all", "depth": -1,
                         **regression_scores(Y, np.column_stack([predictions[a] for a in ACTION_COLUMNS]))})
    if len(chosen) == len(ACTION_COLUMNS):
        depths = dict(zip(chosen["action"], chosen["depth"]))
        prediction = np.column_stack([library.get("ort", a, depths[a]).predict(X) for a in ACTION_COLUMNS])
        rows.append({"model": "ort-five", "action": "all", "depth": -1, **regression_scores(Y, prediction)})
    return pd.DataFrame(rows, columns=["model", "action", "depth", "mae", "mse", "r2"])


def scenario_configurations(library: ModelLibrary, single: list[Configuration], five: Configuration | None) -> list[Configuration]:
    """The traced configurations that exist; ORT f3 depth 1 and 8 fall back to the nearest fitted depth."""
    by_name = {c.name: c for c in single}
    depths = library.available("ort", "f3")
    traced = []
    for name in SCENARIOS:
        if name.startswith("ort:f3:") and depths:
            wanted = int(name.rsplit(":", 1)[1])
            name = f"ort:f3:{min(depths, key=lambda d: (abs(d - wanted), d))}"
        configuration = five if name == FIVE_ORTS else by_name.get(name)
        if configuration is not None and configuration.name not in [c.name for c in traced]:
            traced.append(configuration)
    return traced


def scenario_traces(agent: AgentFile, configurations: list[Configuration], seconds: int, *, quiet: bool) -> pd.DataFrame:
    """Per step of each traced configuration from the Table 4.1 pose: pose, states, controller's and
    agent's actions, and the feature importance of each tree-driven action (NaN elsewhere)."""
    state = np.asarray(TABLE_4_1_POSE)
    n = len(configurations)
    controller = GroupedController(agent.policy.act, configurations, 1, record_agent=True)
    agent_actions: list[np.ndarray] = []

    def traced(states: np.ndarray) -> np.ndarray:
        actions = controller(states)
        agent_actions.append(controller.last_agent_actions)
        return actions

    with progress_bar(quiet=quiet) as bar:
        task = bar.add_task("scenario traces", total=seconds, status=f"{n} configurations from Table 4.1")
        result = rollout(traced, np.tile(state[:3], (n, 1)), np.tile(state[3:], (n, 1)), np.array(BERTH), seconds,
                         on_step=lambda k: bar.update(task, completed=k))
    frames = []
    for i, configuration in enumerate(configurations):
        alive = result.alive[:, i]
        last = min(int(np.flatnonzero(alive)[-1]) + (1 if result.collided[i] else 0), seconds)
        states = result.states[: last + 1, i]
        frame = pd.DataFrame({"configuration": configuration.name, "t": np.arange(last + 1, dtype=np.int64)})
        for j, name in enumerate(POSE_COLUMNS):
            frame[name] = result.poses[: last + 1, i, j]
        for j, name in enumerate(STATE_COLUMNS):
            frame[name] = states[:, j]
        acted = np.vstack([result.actions[:last, i], np.full((1, 5), np.nan)])
        by_agent = np.vstack([np.array(agent_actions[:last])[:, i], np.full((1, 5), np.nan)]) if last else np.full((1, 5), np.nan)
        for j, name in enumerate(ACTION_COLUMNS):
            frame[name] = acted[:, j]
            frame[f"agent_{name}"] = by_agent[:, j]
            model = configuration.models.get(name)
            importance = model.importance(states) if model is not None else np.full(states.shape, np.nan)
            importance[-1] = np.nan  # no action is taken in the last state
            for k, state_name in enumerate(STATE_COLUMNS):
                frame[f"importance_{name}_{state_name}"] = importance[:, k]
        frame["collided"] = bool(result.collided[i])
        frame["docked"] = bool(result.docked[i])
        frames.append(frame)
    return pd.concat(frames, ignore_index=True)


def best_depth(data_dir: Path, kind: str, action: str) -> int:
    """The depth `best` stands for: evaluate's chosen ORT depth when there is one, else the fitted
    depth with the best validation R^2 in the learner's search log."""
    data_dir = Path(data_dir)
    chosen_path = data_dir / OUTPUT_DIR / "chosen_depths.parquet"
    if kind == "ort" and chosen_path.exists():
        chosen = pd.read_parquet(chosen_path)
        if action in set(chosen["action"]):
            return int(chosen.loc[chosen["action"] == action, "depth"].iloc[0])
    log_path = data_dir / "metrics" / f"{kind}_{action}.parquet"
    if not log_path.exists():
        raise DockxaiError(f"no {kind.upper()} search log for {action} at {log_path}; run `dockxai fit-{kind} --action {action}`")
    log = pd.read_parquet(log_path)
    log = log[log["chosen"]] if "chosen" in log.columns else log
    return int(log.sort_values(["validation_r2", "depth"], ascending=[False, True])["depth"].iloc[0])


@dataclass
class EvaluateSummary:
    closed_loop: pd.DataFrame
    chosen: pd.DataFrame
    offline: pd.DataFrame
    paths: list[Path]


def evaluate(agent: AgentFile, data_dir: Path, config: EvaluateConfig, *, quiet: bool = False) -> EvaluateSummary:
    """Run the whole evaluation and write its tables into `data_dir/evaluation/`."""
    if config.episodes < 1:
        raise DockxaiError(f"--episodes must be at least 1, got {config.episodes}")
    if config.seconds < 1:
        raise DockxaiError(f"--seconds must be at least 1, got {config.seconds}")
    try:
        region = start_region(config.phase)
    except ValueError as error:
        raise DockxaiError(str(error)) from None
    data_dir = Path(data_dir)
    library = ModelLibrary(data_dir)
    episodes = load_episodes(data_dir)
    single = single_configurations(library)
    run = selected(single, config.only)
    wants_five = not config.only or any(fnmatch.fnmatchcase(FIVE_ORTS, p) for p in config.only)
    if not run and not wants_five:
        raise DockxaiError(f"--only {','.join(config.only)} matches no configuration; there are: "
                           f"{', '.join(c.name for c in single)}, {FIVE_ORTS}")
    eta, nu, target = region.sample(np.random.default_rng(config.seed), config.episodes)
    results = closed_loop(agent, run, eta, nu, target, config.seconds, quiet=quiet, description="closed loop") if run else pd.DataFrame()
    chosen = choose_depths(results, library) if len(results) else choose_depths(pd.DataFrame({"configuration": []}), library)
    five = None
    if len(chosen) == len(ACTION_COLUMNS):
        depths = dict(zip(chosen["action"], chosen["depth"]))
        five = Configuration(FIVE_ORTS, {a: library.get("ort", a, depths[a]) for a in ACTION_COLUMNS})
        if wants_five:
            results = pd.concat([results, closed_loop(agent, [five], eta, nu, target, config.seconds, quiet=quiet,
                                                      description="five ORTs")], ignore_index=True)
    offline = offline_metrics(library, episodes, chosen)
    traces = scenario_traces(agent, scenario_configurations(library, single, five), config.seconds, quiet=quiet)

    inputs = [agent.path] if agent.path else []
    inputs += [episodes_path(data_dir)] + [r.path for r in library.refs]
    record = provenance("evaluate", parameters=asdict(config), seed=config.seed, inputs=inputs)
    out = data_dir / OUTPUT_DIR
    paths = [
        write_table(offline, out / "offline.parquet", record),
        write_table(chosen, out / "chosen_depths.parquet", record),
        write_table(traces, out / "scenarios.parquet", record),
        write_table(results, out / "closed_loop.parquet", record),  # last: the Makefile's target
    ]
    return EvaluateSummary(results, chosen, offline, paths)
