"""The falsifier measured as falsification tools are compared: seeded trials at a fixed budget.

Planted: a controller equal to the base controller except in planted boxes of starts (0.5 % of
LP4's feasible starts each), where it drives with full thrust at the nearest shore
(`dockxai.falsification.planted`); failure = collision within `--seconds` (every box start runs
aground by then). Per method (`falsify`; uniform random sampling of the start distribution; one
plain CMA-ES run from the box's centre with no design and no restarts), all on the same score and
budget: the falsification rate (trials that found a failure in a planted box), the median rollouts
to the first such failure (a trial that found none counts as never: the median is "-" when fewer
than half found one), the trials whose basins match the boxes one to one, failures of any kind
found per 1000 rollouts and rollouts per second. With the agent as the base, failures outside the
boxes are the agent's own (it runs aground from some starts near the shore), reported apart.
Beside each table, the floor that no search can beat on average over where the boxes lie: a box
changes nothing outside itself, so until a rollout lands in one every search sails as it would on
the base alone, and each of its first m rollouts lands in a box placed at random over the feasible
starts with probability at most the boxes' share.

Safe: the stand-in base alone (`brake`, which never runs aground): failures reported and the
least score.

Estimate: the brake base with one planted box of 0.2 % (so P(failure) is known: the box lies
wholly in the water), per seed a `falsify` search of `--estimate-budget` rollouts, then
`--estimate-rollouts` importance-sampled starts: how often the 95 % interval covers the true
probability, its median width, and beside it the Wilson interval of uniform random sampling with
as many rollouts as the search and the estimate together (sailed, not assumed).

Usage: python bench/bench_falsify.py [--trials 50] [--quick] [--base agent|brake] [--budget 600]
[--sections planted,safe,estimate]. The full run (50 trials, the agent as the base) takes hours on two
cores; --quick runs 5 trials at smaller budgets.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from dockxai.evaluation.metrics import wilson_interval
from dockxai.falsification.estimate import importance_estimate, proposal_from
from dockxai.falsification.planted import Planted, box_margin, brake, cube_box, in_boxes
from dockxai.falsification.region import SearchRegion
from dockxai.falsification.sailing import ControllerSailor
from dockxai.falsification.score import RobustnessScore
from dockxai.falsification.search import SearchSettings, falsify, plain_cmaes, random_search

BOXES = (((0.3, 0.22, 0.7, 0.3), 0.005), ((0.7, 0.2, 0.3, 0.7), 0.005))
"""Planted boxes: (centre in the unit cube, share of the feasible starts); both wholly in the water."""
ESTIMATE_BOX = ((0.3, 0.22, 0.7, 0.3), 0.002)


def methods(budget: int, design: int):
    return {
        "falsify": lambda sailor, region, seed: falsify(sailor, region, SearchSettings(budget=budget, design=design,
                                                                                          seed=seed)),
        "random": lambda sailor, region, seed: random_search(sailor, region, budget, seed=seed),
        "plain CMA-ES": lambda sailor, region, seed: plain_cmaes(sailor, region, budget, seed=seed),
    }


def planted(base: str, boxes, region: SearchRegion, seconds: int, agent) -> ControllerSailor:
    corners = np.array([cube_box(centre, volume, region) for centre, volume in boxes])
    make_base = (lambda n: agent.act) if base == "agent" else (lambda n: brake)
    return ControllerSailor(Planted(make_base, region, corners), seconds, RobustnessScore(tuple(region.target),
                                                                                          failure="collision"))


def planted_table(base: str, boxes, trials: int, budget: int, design: int, seconds: int, region, agent) -> None:
    sailor = planted(base, boxes, region, seconds, agent)
    corners = np.array([cube_box(centre, volume, region) for centre, volume in boxes])
    print(f"\nplanted: {base} + {len(boxes)} box(es) of 0.5 %, collision within {seconds} s, budget {budget}, "
          f"{trials} trials")
    print(f"{'method':14s} {'found':>7s} {'median to box':>14s} {'median to any':>14s} {'basins = boxes':>15s} "
          f"{'other basins':>13s} {'fail/1000':>10s} {'rollouts/s':>11s}")
    for name, search in methods(budget, design).items():
        to_box, to_any, matched, others, failures, rollouts, wall = [], [], 0, [], 0, 0, 0.0
        for trial in range(trials):
            start = time.perf_counter()
            result = search(sailor, region, trial)
            wall += time.perf_counter() - start
            rows = result.rows
            box = in_boxes(result.points, corners)
            near = (box < 0) & (box_margin(result.points, corners) < 1e-9)  # on a face: the controller's reading decides
            box[near] = np.argmin([np.abs(result.points[near] - c.mean(axis=0)).max(axis=1) for c in corners], axis=0)
            hits = np.flatnonzero(rows["failed"].to_numpy() & (box >= 0))
            to_box.append(hits[0] + 1 if len(hits) else np.inf)
            to_any.append(result.first_failure if result.first_failure > 0 else np.inf)
            basins_of = [set(rows.loc[(box == k) & rows["failed"], "basin"]) for k in range(len(boxes))]
            in_box_basins = set().union(*basins_of)
            matched += all(len(b) == 1 for b in basins_of) and len(in_box_basins) == len(boxes)
            others.append(len(set(rows.loc[rows["failed"], "basin"]) - in_box_basins))
            failures += result.failures
            rollouts += len(rows)
        found = np.isfinite(to_box)
        print(f"{name:14s} {found.sum():>3d}/{trials:<3d} {_median(to_box):>14s} {_median(to_any):>14s} "
              f"{matched:>8d}/{trials:<6d} {np.mean(others):>13.1f} {1000 * failures / rollouts:>10.1f} "
              f"{rollouts / wall:>11.1f}")
    share = sum(volume for _, volume in boxes)
    print(f"floor of any search, boxes holding {share:.1%} of the starts placed at random over the feasible starts: "
          f"P(found within m rollouts) <= m x {share:.1%}, so the median is at least {1 / (2 * share):.0f}; uniform "
          f"sampling's median {np.log(2) / -np.log1p(-share):.0f}")


def _median(values) -> str:
    median = np.median(values)
    return "-" if not np.isfinite(median) else f"{median:.0f}"


def safe_table(trials: int, budget: int, design: int, seconds: int, region) -> None:
    sailor = ControllerSailor(lambda n: brake, seconds, RobustnessScore(tuple(region.target), failure="collision"))
    found, least = 0, np.inf
    for trial in range(trials):
        result = falsify(sailor, region, SearchSettings(budget=budget, design=design, seed=trial))
        found += result.failures
        least = min(least, float(result.rows["score"].min()))
    print(f"\nsafe: brake alone, {trials} trials of falsify at budget {budget}: {found} failures, least score {least:.3f}")


def estimate_table(seeds: int, budget: int, design: int, rollouts: int, seconds: int, region) -> None:
    centre, p = ESTIMATE_BOX
    sailor = planted("brake", (ESTIMATE_BOX,), region, seconds, None)
    covered, widths, wilson_widths, wilson_covered, totals, estimates = 0, [], [], 0, [], []
    found = 0
    for seed in range(seeds):
        result = falsify(sailor, region, SearchSettings(budget=budget, design=design, seed=seed))
        found += result.basins > 0
        failing = result.rows[result.rows["basin"] >= 0]
        proposal = proposal_from(failing[[f"z{k}" for k in range(4)]].to_numpy(), failing["basin"].to_numpy())
        estimate = importance_estimate(sailor, region, proposal, rollouts, seed=seed)
        covered += estimate.low <= p <= estimate.high
        widths.append(estimate.high - estimate.low)
        estimates.append(estimate.estimate)
        total = len(result.rows) + rollouts
        totals.append(total)
        plain = random_search(sailor, region, total, seed=10_000 + seed, batch=1000)
        low, high = wilson_interval(int(plain.rows["failed"].sum()), total)
        wilson_widths.append(high - low)
        wilson_covered += low <= p <= high
    ratio = np.median(wilson_widths) / np.median(widths)
    print(f"\nestimate: brake + a box of p = {p:.2%}, {seeds} seeds, search budget {budget} + {rollouts} importance-sampled "
          f"rollouts (median {np.median(totals):.0f} in all); the search found the box in {found}/{seeds}")
    print(f"  importance sampling: covers p in {covered}/{seeds}, median 95 % width {np.median(widths):.5f}, "
          f"mean estimate {np.mean(estimates):.5f}")
    print(f"  random sampling, same rollouts: Wilson covers p in {wilson_covered}/{seeds}, median width "
          f"{np.median(wilson_widths):.5f}; importance sampling is {ratio:.1f} x narrower")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=50)
    parser.add_argument("--quick", action="store_true", help="5 trials, budget 400, 400 estimate rollouts")
    parser.add_argument("--base", choices=("agent", "brake"), default="agent")
    parser.add_argument("--budget", type=int, default=600)
    parser.add_argument("--design", type=int, default=64)
    parser.add_argument("--seconds", type=int, default=250)
    parser.add_argument("--estimate-budget", type=int, default=1500, help="the estimate's search budget")
    parser.add_argument("--estimate-rollouts", type=int, default=1000)
    parser.add_argument("--sections", default="planted,safe,estimate", help="comma list of planted, safe, estimate")
    args = parser.parse_args()
    if args.quick:
        args.trials, args.budget, args.estimate_budget, args.estimate_rollouts = 5, 400, 800, 400
    sections = set(args.sections.split(","))
    region = SearchRegion()
    agent = None
    if args.base == "agent" and "planted" in sections:
        from dockxai.agent.policy import load_policy, use_one_thread

        use_one_thread()
        agent = load_policy(None).policy
    started = time.perf_counter()
    if "planted" in sections:
        for boxes in (BOXES[:1], BOXES):
            planted_table(args.base, boxes, args.trials, args.budget, args.design, args.seconds, region, agent)
    if "safe" in sections:
        safe_table(min(args.trials, 10), args.budget, args.design, args.seconds, region)
    if "estimate" in sections:
        estimate_table(args.trials, args.estimate_budget, args.design, args.estimate_rollouts, args.seconds, region)
    print(f"\nbench time {time.perf_counter() - started:.0f} s")


if __name__ == "__main__":
    main()
