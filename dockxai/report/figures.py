"""The figures of the report, saved as PNG beside its pages (matplotlib, Agg; units on every axis)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.ticker import FuncFormatter, MaxNLocator, NullFormatter  # noqa: E402

from dockxai import ACTION_COLUMNS, STATE_COLUMNS  # noqa: E402
from dockxai.catalogue import model_name  # noqa: E402
from dockxai.simulation.harbour import Harbour  # noqa: E402
from dockxai.simulation.plots import (  # noqa: E402
    actions_figure,
    save_figure,
    series_figure,
    states_figure,
    trajectory_figure,
)
from dockxai.simulation.render import draw_harbour  # noqa: E402
from dockxai.trees.plotting import tree_figure  # noqa: E402


def start_points(episodes, path: Path) -> Path:
    """Start poses of the episodes over the harbour, coloured by split (thesis Figure 3.3)."""
    from dockxai.simulation.harbour import BERTH

    starts = episodes[episodes["t"] == 0]
    figure, ax = plt.subplots(figsize=(6.5, 7.5))
    draw_harbour(ax, Harbour(), np.array(BERTH))
    for split, marker in (("train", "o"), ("validation", "s"), ("test", "^")):
        mine = starts[starts["split"] == split]
        ax.scatter(mine["y"], mine["x"], s=10, marker=marker, label=f"{split} ({len(mine)})")
    collided = starts[starts["collided"]]
    ax.scatter(collided["y"], collided["x"], s=40, facecolors="none", edgecolors="red", label=f"collided ({len(collided)})")
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title("Start points of the episodes")
    return save_figure(figure, path)


def fit_time(logs: dict, path: Path) -> Path:
    """ORT fit time (s, summed over the lambda grid) against depth, one curve per action."""
    figure, ax = plt.subplots(figsize=(6.5, 4))
    for action, log in logs.items():
        per_depth = log.groupby("depth")["fit_seconds"].sum()
        ax.plot(per_depth.index, per_depth.values, marker="o", label=action)
    ax.set_xlabel("depth")
    ax.set_ylabel("fit time (s)")
    ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title("ORT fit time against depth")
    return save_figure(figure, path)


def depth_curves(best, closed: dict, action: str, thesis_r2, thesis_collisions, path: Path) -> Path:
    """Test R^2 (left) and closed-loop collision rate with its 95 % Wilson band (right) against
    depth for one action's best ORT per depth, ours beside the thesis' values."""
    figure, (left, right) = plt.subplots(1, 2, figsize=(10, 3.8))
    depths = best["depth"].to_numpy()
    left.plot(depths, best["test_r2"], marker="o", label="dockxai")
    reference = [thesis_r2[d - 1] if d <= len(thesis_r2) else np.nan for d in depths]
    left.plot(depths, reference, marker="s", linestyle="--", color="grey", label="thesis")
    left.set_xlabel("depth")
    left.set_ylabel("test R$^2$")
    left.set_title(f"{action}: test R$^2$")
    left.grid(alpha=0.3)
    left.legend()
    rows = [closed.get(model_name("ort", action, int(d))) for d in depths]
    shown = [(d, r) for d, r in zip(depths, rows) if r is not None]
    if shown:
        x = np.array([d for d, _ in shown])
        rate = np.array([100 * r["collision_rate"] for _, r in shown])
        low = np.array([100 * r["collision_low"] for _, r in shown])
        high = np.array([100 * r["collision_high"] for _, r in shown])
        right.fill_between(x, low, high, alpha=0.25, label="95 % interval")
        right.plot(x, rate, marker="o", label=f"dockxai ({int(shown[0][1]['episodes'])} episodes)")
        agent = closed.get("agent")
        if agent is not None:
            right.axhline(100 * agent["collision_rate"], color="green", linewidth=1, label="agent")
    if thesis_collisions is not None:
        right.plot(depths, [100 * thesis_collisions[d - 1] if d <= len(thesis_collisions) else np.nan for d in depths],
                   marker="s", linestyle="--", color="grey", label="thesis (100 episodes)")
    right.set_xlabel("depth")
    right.set_ylabel(f"collisions when the ORT drives {action} (%)")
    right.set_title(f"{action}: closed loop")
    right.grid(alpha=0.3)
    right.legend(fontsize=8)
    for ax in (left, right):
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    figure.tight_layout()
    return save_figure(figure, path)


def dagger_curves(metrics, agent, title: str, path: Path) -> Path:
    """Closed-loop collision and docked rates (%, with 95 % Wilson bands) of the five trees on the
    validation starts against DAgger iteration; the agent's rates on the same starts as lines."""
    figure, (left, right) = plt.subplots(1, 2, figsize=(10, 3.6))
    iterations = metrics["iteration"].to_numpy()
    for ax, what, label in ((left, "collision", "collisions"), (right, "docked", "docked")):
        ax.fill_between(iterations, 100 * metrics[f"{what}_low"], 100 * metrics[f"{what}_high"], alpha=0.25,
                        label="95 % interval")
        ax.plot(iterations, 100 * metrics[f"{what}_rate"], marker="o", label="five trees")
        kept = metrics["kept"].to_numpy(dtype=bool)
        ax.plot(iterations[kept], 100 * metrics.loc[kept, f"{what}_rate"], marker="*", markersize=14,
                linestyle="none", color="black", label="kept")
        if agent is not None:
            ax.axhline(100 * agent[f"{what}_rate"], color="green", linewidth=1, label="agent")
        ax.set_xlabel("DAgger iteration (0: plain imitation)")
        ax.set_ylabel(f"{label} on the validation starts (%)")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.grid(alpha=0.3)
    left.legend(fontsize=8)
    figure.suptitle(title)
    figure.tight_layout()
    return save_figure(figure, path)


def size_front(front, agent_size: int | None, references: dict[str, list[dict]], path: Path) -> Path:
    """Size (numbers, log axis) against the paired collision difference to the agent (pp, with 95 %
    intervals) of every candidate of `distill/front.parquet`; the Pareto-optimal ones joined, the
    chosen one starred, the collision margin as a line; the agent at its size and 0; each series of
    `references` (label -> points with size, diff, low, high, and an optional `note` written beside
    the point) as crosses."""
    figure, ax = plt.subplots(figsize=(7.5, 6.0))
    markers = {"ort": "o", "lmt": "s", "sr": "^"}
    for learner, rows in front.groupby("learner", sort=False):
        diff = 100 * rows["collision_diff"].to_numpy()
        errors = [diff - 100 * rows["collision_diff_low"].to_numpy(), 100 * rows["collision_diff_high"].to_numpy() - diff]
        ax.errorbar(rows["size"], diff, yerr=errors, fmt=markers.get(learner, "o"), capsize=3, label=f"{learner} candidates")
    on_front = front[front["on_front"]].sort_values("size")
    ax.plot(on_front["size"], 100 * on_front["collision_diff"], color="grey", linewidth=1, drawstyle="steps-post",
            label="Pareto front")
    chosen = front[front["chosen"]]
    ax.plot(chosen["size"], 100 * chosen["collision_diff"], marker="*", markersize=16, linestyle="none", color="black",
            label="chosen")
    for (label, points), colour in zip(references.items(), ("tab:red", "tab:purple", "tab:brown")):
        if not points:
            continue
        diff = np.array([100 * p["diff"] for p in points])
        errors = [diff - [100 * p["low"] for p in points], [100 * p["high"] for p in points] - diff]
        ax.errorbar([p["size"] for p in points], diff, yerr=errors, fmt="x", color=colour, capsize=3, label=label)
        for k, (point, value) in enumerate(zip(points, diff)):
            if "note" in point:  # alternately above and below, so that neighbours' notes do not overlap
                ax.annotate(point["note"], (point["size"], value), textcoords="offset points",
                            xytext=(-6, 6 if k % 2 == 0 else -12), ha="right", fontsize=7, color=colour)
    if agent_size is not None:
        ax.plot([agent_size], [0.0], marker="D", color="green", linestyle="none", label="agent")
    if len(front):
        ax.axhline(100 * front["collision_margin"].iloc[0], color="tab:orange", linestyle="--", linewidth=1,
                   label="collision margin")
    ax.axhline(0.0, color="green", linewidth=0.8)
    ax.set_xscale("log")
    ax.set_yscale("symlog", linthresh=2.0)  # linear around the margins, logarithmic out to plain imitation's drift
    shown = [100 * front["collision_diff_low"], 100 * front["collision_diff_high"],
             *([100 * p["low"], 100 * p["high"]] for points in references.values() for p in points)]
    values = np.concatenate([np.ravel(np.asarray(v, dtype=float)) for v in shown]) if shown else np.zeros(1)
    values = values[np.isfinite(values)]
    if values.size:
        ax.set_ylim(min(values.min(), 0.0) - 0.5, max(values.max(), 100 * front["collision_margin"].max()
                                                     if len(front) else 0.0) * 1.4 + 0.5)
    ax.yaxis.set_major_formatter(FuncFormatter(lambda value, _: f"{value:g}"))
    ax.set_xlabel("size (numbers a reader holds; log axis)")
    ax.set_ylabel("collisions - agent (pp, paired 95 %; linear within ±2)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2)
    ax.set_title("Size against safety")
    return save_figure(figure, path)


def training_curves(log, path: Path) -> Path:
    """Learning curves of `dockxai train-agent`, one colour per phase, against vessel-steps
    (millions): the deterministic policy's collision and docked rates (%, 95 % Wilson bands) on
    the evaluation starts of the current region (solid) and, where run, on the validation starts
    (dotted); the mean return of the training episodes. Dashed lines start each phase, triangles
    mark promotions, a star the exported policy."""
    figure, axes = plt.subplots(3, 1, figsize=(10, 8.5), sharex=True)
    panels = ((axes[0], "collided", "collisions (%)"), (axes[1], "docked", "docked (%)"))
    for k, (phase, rows) in enumerate(log.groupby("phase", sort=False)):
        colour = f"C{k % 10}"
        steps = rows["total_steps"].to_numpy() / 1e6
        begin = (rows["total_steps"].iloc[0] - rows["phase_steps"].iloc[0]) / 1e6
        for ax, what, _ in panels:
            for prefix, style, name in (("eval", "-", "evaluation"), ("val", ":", "validation")):
                values = rows[f"{prefix}_{what}"].to_numpy(dtype=float)
                if np.isnan(values).all():
                    continue
                ax.fill_between(steps, 100 * rows[f"{prefix}_{what}_low"], 100 * rows[f"{prefix}_{what}_high"],
                                color=colour, alpha=0.15)
                ax.plot(steps, 100 * values, style, marker=".", color=colour, label=f"{phase}, {name} starts")
            promoted = rows["promoted"].to_numpy(dtype=bool)
            if promoted.any():
                ax.plot(steps[promoted], 100 * rows.loc[promoted, f"eval_{what}"], "v", color="black")
        axes[2].plot(steps, rows["train_return"], marker=".", color=colour)
        for ax in axes:
            ax.axvline(begin, color="black", linestyle="--", linewidth=0.8)
        axes[0].text(begin, 1.02, f" {phase}", transform=axes[0].get_xaxis_transform(), fontsize=9)
    selected = np.flatnonzero(log["selected"].to_numpy(dtype=bool))
    if len(selected):
        last = log.iloc[selected[-1]]
        prefix = "eval" if np.isnan(last["val_episodes"]) else "val"
        for ax, what, _ in panels:
            ax.plot(last["total_steps"] / 1e6, 100 * last[f"{prefix}_{what}"], "*", markersize=14, color="red")
    for ax, _, label in panels:
        ax.set_ylabel(label)
    axes[2].set_ylabel("mean return of training episodes")
    axes[2].set_xlabel("vessel-steps (millions)")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="upper right")
    figure.tight_layout()
    return save_figure(figure, path)


def complexity_curves(fronts: dict, ort_logs: dict, lmt_test, path: Path) -> Path:
    """Test R^2 against complexity, one panel per action: each formula of the symbolic-regression
    front against its length (nodes), the chosen ORT of each depth and the LMT against their leaves.

    `fronts` and `ort_logs` map an action to its `sr_front` / `ort_log` table (or None);
    `lmt_test` is the LMT's test rows of `lmt_metrics` (or None). R^2 below -0.5 is drawn at the
    panel's lower edge.
    """
    actions = [a for a in ACTION_COLUMNS if fronts.get(a) is not None or ort_logs.get(a) is not None]
    figure, axes = plt.subplots(1, len(actions), figsize=(3.3 * len(actions), 3.6), sharey=True, squeeze=False)
    floor = -0.5
    lowest = [1.0]
    for ax, action in zip(axes[0], actions):
        front = fronts.get(action)
        if front is not None:
            lowest.append(front["test_r2"].min())
            ax.plot(front["length"], np.maximum(front["test_r2"], floor), marker="o", markersize=4,
                    label="SR: formula length (nodes)")
            best = front[front["best"]]
            ax.scatter(best["length"], np.maximum(best["test_r2"], floor), marker="*", s=140, color="C0",
                       edgecolors="black", zorder=3, label="SR best")
        log = ort_logs.get(action)
        if log is not None:
            chosen = log[log["chosen"]].sort_values("depth")
            lowest.append(chosen["test_r2"].min())
            ax.plot(chosen["n_leaves"], np.maximum(chosen["test_r2"], floor), marker="s", markersize=4,
                    label="ORT: leaves (depth 1, 2, ...)")
        if lmt_test is not None and action in set(lmt_test["action"]):
            row = lmt_test[lmt_test["action"] == action].iloc[0]
            lowest.append(row["r2"])
            ax.scatter([row["n_leaves"]], [max(row["r2"], floor)], marker="D", s=50, color="C2", label="LMT: leaves")
        ax.set_xscale("log")
        ax.xaxis.set_major_formatter(FuncFormatter(lambda value, _: f"{value:g}"))
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_xlabel("complexity (nodes or leaves)")
        ax.set_title(f"{action}")
        ax.grid(alpha=0.3, which="both")
    axes[0, 0].set_ylabel("test R$^2$")
    axes[0, 0].set_ylim(bottom=max(floor, float(np.nanmin(lowest))) - 0.03, top=1.02)
    axes[0, -1].legend(fontsize=7, loc="lower right")
    figure.tight_layout()
    return save_figure(figure, path)


def tree_drawing(tree, feature_names: list[str], path: Path, output: int = 0) -> Path:
    """`tree_figure` saved as PNG."""
    return save_figure(tree_figure(tree, feature_names, output), path)


def loss_curves(loss, chosen, path: Path) -> Path:
    """Training and validation loss per epoch of the chosen model of each depth (thesis Figure 4.22)."""
    figure, ax = plt.subplots(figsize=(7, 4))
    for row in chosen.itertuples(index=False):
        mine = loss[(loss["depth"] == row.depth) & np.isclose(loss["regression_lambda"], row.regression_lambda)]
        line, = ax.plot(mine["epoch"], mine["train_loss"], label=f"depth {row.depth} train")
        ax.plot(mine["epoch"], mine["validation_loss"], linestyle="--", color=line.get_color(),
                label=f"depth {row.depth} validation")
    ax.set_xlabel("epoch")
    ax.set_ylabel("loss (mean squared error)")
    ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    return save_figure(figure, path)


def scenario_trajectory(trace, name: str, path: Path) -> Path:
    from dockxai.simulation.harbour import BERTH

    return save_figure(trajectory_figure({name: trace[["x", "y", "psi"]].to_numpy()}, np.array(BERTH),
                                         title=f"Trajectory: {name}"), path)


def scenario_actions(trace, name: str, path: Path) -> Path:
    """Physical actions of the controller and of the agent in the same states."""
    from dockxai.simulation.vessel import physical_actions

    acted = trace.iloc[:-1]
    times = acted["t"].to_numpy()
    curves = {name: physical_actions(acted[list(ACTION_COLUMNS)].to_numpy())}
    if name != "agent":
        curves["agent in the same states"] = physical_actions(acted[[f"agent_{a}" for a in ACTION_COLUMNS]].to_numpy())
    return save_figure(actions_figure(times, curves, title=f"Actions: {name}"), path)


def scenario_states(trace, name: str, path: Path) -> Path:
    return save_figure(states_figure(trace["t"].to_numpy(), {name: trace[list(STATE_COLUMNS)].to_numpy()},
                                     title=f"States: {name}"), path)


def scenario_importance(trace, name: str, path: Path) -> Path | None:
    """Feature importance of each tree-driven action over time (None when no action is tree-driven)."""
    driven = [a for a in ACTION_COLUMNS if trace[[f"importance_{a}_{s}" for s in STATE_COLUMNS]].notna().any().any()]
    if not driven:
        return None
    times = trace["t"].to_numpy()
    series = {a: {s: trace[f"importance_{a}_{s}"].to_numpy() for s in STATE_COLUMNS if s != "l"} for a in driven}
    labels = {a: f"importance in {a}" for a in driven}
    return save_figure(series_figure(times, series, labels, title=f"Feature importance: {name}"), path)


def falsify_map(cells, berth, controller: str, title: str, path: Path) -> Path:
    """The agent's and the controller's outcome maps side by side, with both set differences ringed
    (`dockxai.falsification.figures.safety_map_figure`), from a safety-map table."""
    from dockxai.falsification.figures import safety_map_figure

    return save_figure(safety_map_figure(cells, np.asarray(berth), controller=controller, title=title), path)


def falsify_basins(rows, berth, title: str, path: Path) -> Path:
    """A search's starts over the harbour, failing ones coloured by basin, from its rollouts table."""
    from dockxai.falsification.figures import basins_figure

    return save_figure(basins_figure(rows, np.asarray(berth), title=title), path)
