"""DAgger on the docking problem: five depth-3 ORTs distilled from the shipped agent, timed.

Starts from the episodes table of a data directory (make one with
`python -m dockxai --data-dir /tmp/dagger-data collect --episodes 100`), runs
`--iterations` DAgger iterations of `--episodes` new LP4 episodes of `--seconds` s (mixture
beta**i), refits the five ORTs (depth 3, 64 bins, min 20 rows per leaf, cp tuned on the
validation split) each iteration, and judges them in closed loop on `--validation` fixed LP4
starts. Prints the agent's rates on those starts, then per iteration the aggregate size, the
collision and docked rates with Wilson 95 % intervals, the mean time to dock, the offline test
R^2 per action and the seconds spent, then the kept iteration and the wall and CPU time.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import pandas as pd

from dockxai import ACTION_COLUMNS
from dockxai.agent.policy import load_policy, use_one_thread
from dockxai.distillation import DaggerConfig, DaggerProgress, DockingEnvironment, Learner, dagger
from dockxai.trees.ort import OptimalTreeRegressor


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data-dir", type=Path, default=Path("/tmp/dagger-data"))
    parser.add_argument("--iterations", type=int, default=3)
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seconds", type=int, default=1000)
    parser.add_argument("--beta", type=float, default=0.5)
    parser.add_argument("--validation", type=int, default=200)
    parser.add_argument("--weighting", default="none", choices=("none", "criticality", "proximity"))
    parser.add_argument("--depth", type=int, default=3)
    parser.add_argument("--restarts", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    episodes_file = args.data_dir / "episodes.parquet"
    if not episodes_file.exists():
        sys.exit(f"{episodes_file} not found; run `python -m dockxai --data-dir {args.data_dir} collect --episodes 100`")
    use_one_thread()
    agent = load_policy()
    initial = pd.read_parquet(episodes_file)
    config = DaggerConfig(iterations=args.iterations, episodes=args.episodes, seconds=args.seconds, beta=args.beta,
                          validation_episodes=args.validation, weighting=args.weighting, seed=args.seed)
    learner = Learner(lambda action: OptimalTreeRegressor(
        max_depth=args.depth, min_samples_leaf=20, cp="auto", n_restarts=args.restarts, max_bins=64,
        random_state=args.seed))
    print(f"initial: {len(initial)} rows, {initial['episode'].nunique()} episodes; {config}")

    last: list[tuple[int, str]] = []

    def progress(event: DaggerProgress) -> None:
        if (event.iteration, event.phase) not in last:
            last.append((event.iteration, event.phase))
            print(f"  [{time.perf_counter() - started:6.1f} s] iteration {event.iteration}: {event.phase}",
                  file=sys.stderr, flush=True)

    started, cpu_started = time.perf_counter(), time.process_time()
    result = dagger(initial, agent.policy.act, learner, DockingEnvironment(), config, progress=progress)
    wall, cpu = time.perf_counter() - started, time.process_time() - cpu_started

    def rates(row) -> str:
        return (f"collisions {row['collision_rate']:6.1%} [{row['collision_low']:5.1%}, {row['collision_high']:5.1%}]  "
                f"docked {row['docked_rate']:6.1%} [{row['docked_low']:5.1%}, {row['docked_high']:5.1%}]  "
                f"time to dock {row['mean_time_to_dock']:5.0f} s")

    print(f"agent on the {config.validation_episodes} validation starts: {rates(result.expert)}")
    for _, row in result.table.iterrows():
        r2 = " ".join(f"{a} {row[f'test_r2_{a}']:.3f}" for a in ACTION_COLUMNS)
        rollout = row["rollout_seconds"] if row["iteration"] > 0 else 0.0
        weights = row["weight_seconds"] if row["iteration"] > 0 and "weight_seconds" in row else 0.0
        seconds = (f"rollout {rollout:5.1f} s weights {weights:5.1f} s fit {row['fit_seconds']:5.1f} s "
                   f"validate {row['validation_seconds']:5.1f} s")
        mark = "  <- kept" if row["kept"] else ""
        print(f"iteration {row['iteration']:2d}: {row['rows']:7d} rows  {rates(row)}{mark}")
        print(f"              test R^2 {r2};  {seconds}")
    print(f"kept iteration {result.kept_iteration}; wall {wall:.0f} s, CPU {cpu:.0f} s")


if __name__ == "__main__":
    main()
