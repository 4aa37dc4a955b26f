"""Plain DAgger trees against adversarial DAgger trees (`dagger --adversarial`), where they fail and on average.

Two tests on a data directory that holds both sets of trees and the tables of `dockxai falsify`:

Basins: `--basin-episodes` starts drawn from the failing starts that the falsifiers found (every
`falsify/<controller>.parquet` search table and its `_uniform` sampling, of whichever controllers
were falsified), each moved by a normal step of `FAILURE_JITTER` unit-cube units as DAgger's
adversarial starts are (kept when still a start of the phase). The draw has its own seed
(`--basin-seed`) and is made here, after both DAgger runs: neither has seen these starts. The agent,
the plain trees and the adversarial trees sail them; per controller its collisions, and the paired
difference of the adversarial trees to the plain ones.

Random: `--random-episodes` random starts of the phase (`--random-seed`), each set of trees paired
with the agent: the collision and docked differences with Newcombe's interval, and the starts where
the trees collide and the agent does not ("tree only") or the other way round.

Usage: python bench/bench_adversarial.py [--data-dir data] [--plain all=dagger-ort:3]
[--adversarial all=dagger-adv-ort:3] [--basin-episodes 1000] [--random-episodes 10000]
[--collision-margin 0.005] [--docked-margin 0.01] [--jobs 2]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import pandas as pd

from dockxai.agent.policy import load_policy, use_one_thread
from dockxai.distillation.docking import starts_near
from dockxai.errors import DockxaiError
from dockxai.evaluation.closed_loop import outcome_of, sail
from dockxai.evaluation.depth_choice import Margins, paired_verdict
from dockxai.evaluation.metrics import rate_summary
from dockxai.evaluation.models import Configuration, ModelLibrary
from dockxai.evaluation.paired import PairedTable, paired_difference
from dockxai.falsification.region import search_region
from dockxai.layout import DataDir
from dockxai.simulation.phases import start_region

UNIT_COLUMNS = ("z0", "z1", "z2", "z3")


def failing_points(folder: Path) -> tuple[np.ndarray, list[str]]:
    """Unit-cube points of every failing rollout in the falsify search and uniform tables of `folder`."""
    points, used = [], []
    for path in sorted(folder.glob("*.parquet")):
        if path.stem.rsplit("_", 1)[-1] in ("basins", "map", "summary", "traces", "estimate"):
            continue
        table = pd.read_parquet(path)
        if "failed" not in table or not set(UNIT_COLUMNS) <= set(table.columns):
            continue
        failing = table.loc[table["failed"].to_numpy(bool), list(UNIT_COLUMNS)].to_numpy(float)
        points.append(failing)
        used.append(f"{path.name}: {len(failing)} failing of {len(table)}")
    if not points:
        raise SystemExit(f"no falsify tables in {folder}: run `dockxai falsify agent --baseline uniform` first")
    return np.vstack(points), used


def basin_starts(folder: Path, phase: str, n: int, seed: int):
    pool, used = failing_points(folder)
    return starts_near(pool, search_region(phase), np.random.default_rng(seed), n), used, len(pool)


def percent(rate: dict) -> str:
    return f"{100 * rate['rate']:.2f} % [{100 * rate['low']:.2f}, {100 * rate['high']:.2f}]"


def points(low: float, diff: float, high: float) -> str:
    return f"{100 * diff:+.2f} pp [{100 * low:+.2f}, {100 * high:+.2f}]"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data-dir", type=Path, default=Path("data"))
    parser.add_argument("--plain", default="all=dagger-ort:3")
    parser.add_argument("--adversarial", default="all=dagger-adv-ort:3")
    parser.add_argument("--phase", default="LP4")
    parser.add_argument("--seconds", type=int, default=1000)
    parser.add_argument("--basin-episodes", type=int, default=1000)
    parser.add_argument("--basin-seed", type=int, default=1225)
    parser.add_argument("--random-episodes", type=int, default=10_000)
    parser.add_argument("--random-seed", type=int, default=20261226)
    parser.add_argument("--collision-margin", type=float, default=0.005)
    parser.add_argument("--docked-margin", type=float, default=0.01)
    parser.add_argument("--jobs", type=int, default=2)
    args = parser.parse_args()

    data = DataDir(args.data_dir)
    library = ModelLibrary(data)
    try:
        plain = library.controller(args.plain, name="plain")
        adversarial = library.controller(args.adversarial, name="adversarial")
    except DockxaiError as error:  # `make bench` runs every bench: without the runs there is nothing to compare
        print(f"skipped: {error} (needs `make all`, then `dockxai dagger --model ort --depth 3 --adversarial 0.5`)")
        return
    if not (data.root / "falsify").is_dir():
        print(f"skipped: no {data.root / 'falsify'} (needs `make all`, whose falsify runs write it)")
        return
    agent = load_policy(None)
    use_one_thread()
    groups = [Configuration("agent"), plain, adversarial]
    labels = {"agent": "agent", "plain": args.plain, "adversarial": args.adversarial}

    started = time.perf_counter()
    (eta, nu, target), used, pool = basin_starts(data.root / "falsify", args.phase, args.basin_episodes,
                                                 args.basin_seed)
    print(f"basin starts: {args.basin_episodes} drawn (seed {args.basin_seed}) from {pool} failing starts of")
    for line in used:
        print(f"  {line}")
    frame = sail(agent, groups, eta, nu, target, args.seconds, quiet=True, description="basins", jobs=args.jobs)
    print(f"\n{'controller':<28} {'collided on the basin starts':>36}")
    for g in groups:
        o = outcome_of(frame, g.name)
        print(f"{labels[g.name]:<28} {int(o.collided.sum()):>6} {percent(rate_summary(o.collided)):>29}")
    d = paired_difference(outcome_of(frame, "adversarial").collided, outcome_of(frame, "plain").collided)
    print(f"adversarial - plain, paired: {points(d['diff_low'], d['diff'], d['diff_high'])}")
    plain_collisions = int(outcome_of(frame, "plain").collided.sum())
    if plain_collisions:
        print(f"adversarial / plain collisions: {outcome_of(frame, 'adversarial').collided.sum() / plain_collisions:.3f}")
    print(f"(basins: {time.perf_counter() - started:.1f} s)")

    started = time.perf_counter()
    eta, nu, target = start_region(args.phase).sample(np.random.default_rng(args.random_seed), args.random_episodes)
    frame = sail(agent, groups, eta, nu, target, args.seconds, quiet=True, description="random", jobs=args.jobs)
    reference = outcome_of(frame, "agent")
    print(f"\n{args.random_episodes} random starts of {args.phase} (seed {args.random_seed}), paired with the agent "
          f"(collided {percent(rate_summary(reference.collided))}, docked {percent(rate_summary(reference.docked))})")
    print(f"{'controller':<28} {'collided':>24} {'collision diff':>28} {'docked diff':>28} "
          f"{'tree only':>10} {'agent only':>10} {'passes':>7}")
    margins = Margins(collision=args.collision_margin, docked=args.docked_margin)
    for g in groups[1:]:
        o = outcome_of(frame, g.name)
        verdict = paired_verdict(o, reference, margins)
        pairs = PairedTable.of(o.collided, reference.collided)
        tree_only, agent_only = pairs.b, pairs.c
        print(f"{labels[g.name]:<28} {percent(rate_summary(o.collided)):>24} "
              f"{points(verdict['collision_diff_low'], verdict['collision_diff'], verdict['collision_diff_high']):>28} "
              f"{points(verdict['docked_diff_low'], verdict['docked_diff'], verdict['docked_diff_high']):>28} "
              f"{tree_only:>10} {agent_only:>10} {str(bool(verdict['passes'])):>7}")
    print(f"margins: collisions +{100 * margins.collision:.1f} pp, docked -{100 * margins.docked:.1f} pp "
          f"(random: {time.perf_counter() - started:.1f} s)")


if __name__ == "__main__":
    main()
