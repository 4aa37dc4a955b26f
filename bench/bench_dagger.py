"""DAgger on the docking problem through the `dagger` stage, timed: five trees of one depth
distilled from the shipped agent, as `dockxai dagger` runs it.

Needs the episodes table of a data directory (make one with
`python -m dockxai --data-dir /tmp/dagger-data collect --episodes 500`). Runs the stage with its
defaults unless told otherwise (`--iterations`, `--episodes`, `--validation-episodes`, ...), prints
its per-iteration table (aggregate size, offline test R^2 per action, closed-loop collision and
docked rates with Wilson 95 % intervals on the fixed validation starts, mean time to dock, fit and
iteration seconds, the kept iteration), then the stage's wall and CPU time (of this process; the
tree fits run in worker processes) and the machine's load average before and after. The run's
files go to the data directory as the command would write them; a finished run of the same
options is not resumed (its checkpoint is gone), so every call measures a whole run.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from dockxai.cli import show
from dockxai.layout import DataDir
from dockxai.stages import dagger


def main() -> None:
    defaults = dagger.Config()
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data-dir", type=Path, default=Path("/tmp/dagger-data"))
    parser.add_argument("--model", default=defaults.model, choices=dagger.MODELS)
    parser.add_argument("--depth", type=int, default=defaults.depth)
    parser.add_argument("--iterations", type=int, default=defaults.iterations)
    parser.add_argument("--episodes", type=int, default=defaults.episodes)
    parser.add_argument("--seconds", type=int, default=defaults.seconds)
    parser.add_argument("--validation-seconds", type=int, default=defaults.validation_seconds)
    parser.add_argument("--beta", type=float, default=defaults.beta)
    parser.add_argument("--validation-episodes", type=int, default=defaults.validation_episodes)
    parser.add_argument("--weighting", default=defaults.weighting, choices=dagger.WEIGHTINGS)
    parser.add_argument("--restarts", type=int, default=defaults.restarts)
    parser.add_argument("--jobs", type=int, default=defaults.jobs)
    parser.add_argument("--seed", type=int, default=defaults.seed)
    parser.add_argument("--quiet", action="store_true", help="No progress bars.")
    args = parser.parse_args()

    data = DataDir(args.data_dir)
    if not data.episodes.exists():
        sys.exit(f"{data.episodes.path} not found; run `python -m dockxai --data-dir {args.data_dir} collect --episodes 500`")
    config = dagger.Config(model=args.model, depth=args.depth, iterations=args.iterations, episodes=args.episodes,
                           seconds=args.seconds, validation_seconds=args.validation_seconds, beta=args.beta,
                           validation_episodes=args.validation_episodes, weighting=args.weighting,
                           restarts=args.restarts, jobs=args.jobs, seed=args.seed)
    load_before = os.getloadavg()
    started, cpu_started = time.perf_counter(), time.process_time()
    summary = dagger.run(config, data, quiet=args.quiet)
    wall, cpu = time.perf_counter() - started, time.process_time() - cpu_started
    show(summary.output())
    print(f"dagger --model {config.model} --depth {config.depth}: wall {wall:.0f} s ({wall / 60:.1f} min), "
          f"CPU of the main process {cpu:.0f} s; load average before {load_before[0]:.1f}, "
          f"after {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")


if __name__ == "__main__":
    main()
