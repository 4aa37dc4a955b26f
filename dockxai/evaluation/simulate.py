"""`dockxai simulate`: run the agent from one pose (trace and plots) or from many random starts."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from dockxai import ACTION_COLUMNS, POSE_COLUMNS, STATE_COLUMNS
from dockxai.agent.policy import AgentFile
from dockxai.errors import DockxaiError
from dockxai.evaluation.metrics import rate_summary
from dockxai.progress import progress_bar
from dockxai.report.figures import actions_figure, save_figure, states_figure, trajectory_figure
from dockxai.simulation.harbour import BERTH, Harbour
from dockxai.simulation.phases import start_region
from dockxai.simulation.rollout import Controller, Rollout, rollout
from dockxai.simulation.vessel import physical_actions
from dockxai.storage import provenance, write_table

PHYSICAL_COLUMNS = ("f1_kN", "f2_kN", "f3_kN", "a1_rad", "a2_rad")


def check_pose(pose: tuple[float, ...], harbour: Harbour | None = None) -> np.ndarray:
    """Validate a start state x, y, psi, u, v, r: finite, in the water, hull clear of land."""
    state = np.asarray(pose, dtype=float)
    if state.shape != (6,) or not np.all(np.isfinite(state)):
        raise DockxaiError("--pose needs six finite numbers x,y,psi,u,v,r (m, m, rad, m/s, m/s, rad/s)")
    harbour = harbour or Harbour()
    if not harbour.contains(state[None, :2])[0]:
        raise DockxaiError(f"pose ({state[0]:g}, {state[1]:g}) lies outside the water; pick a point inside the harbour")
    if harbour.on_land(state[None, :3])[0]:
        raise DockxaiError("the hull touches land at that pose; move it further from the shore")
    return state


def trace_frame(result: Rollout, vessel: int = 0) -> pd.DataFrame:
    """One vessel's episode as a table: t, pose, states, actions (normalized and physical), reward."""
    alive = result.alive[:, vessel]
    last = int(np.flatnonzero(alive)[-1]) + (1 if result.collided[vessel] else 0)
    last = min(last, len(result.actions))
    frame = pd.DataFrame({"t": np.arange(last + 1, dtype=np.int64)})
    for j, name in enumerate(POSE_COLUMNS):
        frame[name] = result.poses[: last + 1, vessel, j]
    for j, name in enumerate(STATE_COLUMNS):
        frame[name] = result.states[: last + 1, vessel, j]
    actions = np.vstack([result.actions[:last, vessel], np.full((1, 5), np.nan)])  # no action in the last state
    for j, name in enumerate(ACTION_COLUMNS):
        frame[name] = actions[:, j]
    physical = physical_actions(np.nan_to_num(actions))
    physical[-1] = np.nan
    for j, name in enumerate(PHYSICAL_COLUMNS):
        frame[name] = physical[:, j]
    frame["reward"] = np.r_[np.nan, result.rewards[:last, vessel]]
    return frame


@dataclass
class EpisodeSummary:
    """What `simulate` from one pose reports."""

    collided: bool
    docked: bool
    time_to_dock: float
    least_d_obs: float
    trace_path: Path
    figure_paths: list[Path]


def simulate_pose(
    agent: AgentFile, controller: Controller, pose: tuple[float, ...], steps: int, out_dir: Path, *,
    label: str = "agent", parameters: dict | None = None, seed: int = 0, quiet: bool = False,
) -> EpisodeSummary:
    """One episode from `pose`; writes trace.parquet and trajectory/actions/states PNGs to out_dir."""
    if steps < 1:
        raise DockxaiError(f"--steps must be at least 1, got {steps}")
    state = check_pose(pose)
    berth = np.array(BERTH)
    with progress_bar(quiet=quiet) as bar:
        task = bar.add_task("simulating", total=steps, status=label)
        result = rollout(controller, state[None, :3], state[None, 3:], berth, steps,
                         on_step=lambda k: bar.update(task, completed=k))
    frame = trace_frame(result)
    record = provenance("simulate", parameters={"pose": list(pose), "steps": steps, "controller": label,
                                                **(parameters or {})}, seed=seed, inputs=[agent.path] if agent.path else [])
    trace_path = write_table(frame, out_dir / "trace.parquet", record)
    times = frame["t"].to_numpy()
    figures = [
        save_figure(trajectory_figure({label: frame[list(POSE_COLUMNS)].to_numpy()}, berth,
                                      title=f"Trajectory ({label})"), out_dir / "trajectory.png"),
        save_figure(actions_figure(times[:-1], {label: frame[list(PHYSICAL_COLUMNS)].to_numpy()[:-1]},
                                   title=f"Actions ({label})"), out_dir / "actions.png"),
        save_figure(states_figure(times, {label: frame[list(STATE_COLUMNS)].to_numpy()},
                                  title=f"States ({label})"), out_dir / "states.png"),
    ]
    return EpisodeSummary(bool(result.collided[0]), bool(result.docked[0]), float(result.time_to_dock[0]),
                          float(result.least_d_obs[0]), trace_path, figures)


def simulate_episodes(
    agent: AgentFile, controller: Controller, episodes: int, phase: str, steps: int, out_dir: Path, *,
    label: str = "agent", seed: int = 0, quiet: bool = False,
) -> dict[str, dict[str, float] | float | Path]:
    """`episodes` random starts of `phase`, batched; writes episodes.parquet, returns the summary."""
    if episodes < 1:
        raise DockxaiError(f"--episodes must be at least 1, got {episodes}")
    if steps < 1:
        raise DockxaiError(f"--steps must be at least 1, got {steps}")
    try:
        region = start_region(phase)
    except ValueError as error:
        raise DockxaiError(str(error)) from None
    eta, nu, target = region.sample(np.random.default_rng(seed), episodes)
    with progress_bar(quiet=quiet) as bar:
        task = bar.add_task(f"{episodes} episodes", total=steps, status=label)
        result = rollout(controller, eta, nu, target, steps, record=False, on_step=lambda k: bar.update(task, completed=k))
    frame = episode_table(eta, nu, result)
    record = provenance("simulate", parameters={"episodes": episodes, "phase": phase, "steps": steps, "controller": label},
                        seed=seed, inputs=[agent.path] if agent.path else [])
    path = write_table(frame, out_dir / "episodes.parquet", record)
    return {
        "collided": rate_summary(result.collided),
        "docked": rate_summary(result.docked),
        "mean_time_to_dock": float(np.nanmean(result.time_to_dock)) if result.docked.any() else float("nan"),
        "path": path,
    }


def episode_table(eta: np.ndarray, nu: np.ndarray, result: Rollout) -> pd.DataFrame:
    """One row per episode: start state, outcome, time to dock (s), least d_obs (m)."""
    return pd.DataFrame({
        "episode": np.arange(len(eta), dtype=np.int64),
        "x0": eta[:, 0], "y0": eta[:, 1], "psi0": eta[:, 2], "u0": nu[:, 0],
        "collided": result.collided, "docked": result.docked,
        "time_to_dock": result.time_to_dock, "least_d_obs": result.least_d_obs,
    })
