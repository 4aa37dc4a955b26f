"""Closed-loop speed: vessel-steps per second of the batched rollout when the agent drives, when
five depth-10 trees drive (no agent call at all), and the simulator alone (the peer both are
measured against); then the closed loop as `evaluate` sails it (`sail`: chunks of one
configuration over two processes of one inference thread each) beside one rollout of every vessel
with two inference threads (the engine it replaced), and the cost of a whole
`evaluate --episodes 1000` from that rate, beside its floor: the agent's decisions at one thread's
float32 product rate for its widest layer, plus the simulator, with no other cost. The agent's
batched inference (`DockingPolicy.act`,
numpy's BLAS) is also timed beside the same network through torch (`forward`), its peer.

Uses the fitted ORTs of `--data-dir` (default `data/`) when `make all` has made them, else random
depth-10 trees with thresholds at quantiles of docking-like states. `--full` also times one real
closed loop of every configuration of the data directory at 1000 episodes (minutes).

`--compare-evaluate` instead runs the whole `dockxai evaluate` twice on a copy of the data
directory (its own tables are never touched): sequential (each configuration stops at the first
look that decides its paired verdict) and `--full` (every configuration sails every start), with
the same `--episodes`, `--evaluate-seconds` and `--jobs`, and prints their wall times and ratio, the
episodes each sailed (all, and those where the agent drives some action: the costly ones), the
verdicts that differ with both runs' intervals, and whether the sequential verdicts are the
sequential test run on the full run's outcomes (they must be: both runs sail the same chunks).

`--look-schedules` replays the sequential test offline under other looks, on the outcomes of a data
directory whose evaluate sailed every configuration the full count (`dockxai evaluate --full`):
per schedule, the episodes it would sail (all, and those where the agent drives), the verdicts that
differ from the fixed test, and its floor (every configuration that may stop does so at its first
look). The configurations a claim rests on sail the full count in every schedule, as in evaluate.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).parent))

from synthetic import docking_like  # noqa: E402

from dockxai import ACTION_COLUMNS  # noqa: E402
from dockxai.agent.policy import inference_threads, load_policy  # noqa: E402
from dockxai.evaluation.closed_loop import closed_loop, sail, single_configurations, uniform_sets  # noqa: E402
from dockxai.evaluation.models import ActionModel, Configuration, GroupedController, ModelLibrary  # noqa: E402
from dockxai.layout import DataDir, ModelRef  # noqa: E402
from dockxai.simulation.phases import start_region  # noqa: E402
from dockxai.simulation.rollout import rollout  # noqa: E402
from dockxai.trees.structure import LEAF, TreeArrays  # noqa: E402

DATA = Path(__file__).resolve().parents[1] / "data"


class _Tree:
    """An in-memory stand-in with the interface ActionModel reads (`raw_tree`)."""

    def __init__(self, tree: TreeArrays) -> None:
        self.tree = tree

    def raw_tree(self) -> TreeArrays:
        return self.tree


def random_tree(depth: int, X: np.ndarray, rng: np.random.Generator) -> TreeArrays:
    """A full tree of `depth` with thresholds at data quantiles and small linear leaves."""
    n_nodes = 2 ** (depth + 1) - 1
    internal = np.arange(n_nodes) < 2**depth - 1
    left = np.where(internal, 2 * np.arange(n_nodes) + 1, LEAF)
    right = np.where(internal, 2 * np.arange(n_nodes) + 2, LEAF)
    feature = np.where(internal, rng.integers(0, X.shape[1], n_nodes), LEAF)
    threshold = np.array([np.quantile(X[:, f], rng.uniform(0.2, 0.8)) if f >= 0 else np.nan for f in feature])
    coef = rng.normal(0, 1e-3, (n_nodes, 1, X.shape[1])) * (~internal)[:, None, None]
    return TreeArrays(left, right, feature, threshold, np.zeros((n_nodes, 1)), coef, np.ones(n_nodes, dtype=np.int64))


def five_deep_trees(library: ModelLibrary) -> tuple[Configuration, str]:
    if all(10 in library.available("ort", a) for a in ACTION_COLUMNS):
        return Configuration("ort:all:10", {a: library.get("ort", a, 10) for a in ACTION_COLUMNS}), "fitted depth-10 ORTs"
    X, _ = docking_like(20_000, seed=0)
    rng = np.random.default_rng(0)
    models = {a: ActionModel(ModelRef("ort", a, 10, None), a, _Tree(random_tree(10, X, rng))) for a in ACTION_COLUMNS}
    return Configuration("trees", models), "random depth-10 trees"


def steps_per_second(controller, n: int, seconds: int) -> float:
    eta, nu, target = start_region("LP4").sample(np.random.default_rng(0), n)
    rollout(controller, eta[:8], nu[:8], target[:8], 2, record=False)  # compiles the simulator first
    started = time.perf_counter()
    rollout(controller, eta, nu, target, seconds, record=False)
    return n * seconds / (time.perf_counter() - started)


def _observer(n: int):
    """A simulator core at n LP4 starts, to observe realistic states from."""
    from dockxai.simulation.core import DockingCore

    eta, nu, target = start_region("LP4").sample(np.random.default_rng(1), n)
    core = DockingCore(n)
    core.reset(slice(None), eta, nu, target)
    return core


def _torch_act(policy):
    @torch.no_grad()
    def act(states: np.ndarray) -> np.ndarray:
        return policy(torch.as_tensor(states)).double().numpy()
    return act


def inference_rate(act, states: np.ndarray, repeats: int = 20) -> float:
    """States per second through `act` (best of `repeats` calls)."""
    act(states)
    best = np.inf
    for _ in range(repeats):
        started = time.perf_counter()
        act(states)
        best = min(best, time.perf_counter() - started)
    return len(states) / best


def decision_flops(policy) -> int:
    """Floating-point operations of one decision of the agent's network (its matrix products)."""
    return sum(2 * m.in_features * m.out_features for m in policy.mean_network if isinstance(m, torch.nn.Linear))


def product_rate(policy, rows: int = 1000, repeats: int = 50) -> float:
    """FLOP/s of one thread's float32 product of `rows` states through the agent's widest layer
    (best of `repeats`): the ceiling of `act` in a chunk of `rows` vessels."""
    layer = max((m for m in policy.mean_network if isinstance(m, torch.nn.Linear)),
                key=lambda m: m.in_features * m.out_features)
    weight = layer.weight.detach().numpy().T.copy()
    hidden = np.random.default_rng(0).random((rows, layer.in_features), dtype=np.float32)
    out = np.empty((rows, layer.out_features), dtype=np.float32)
    inference_threads(1)
    best = np.inf
    for _ in range(repeats):
        started = time.perf_counter()
        np.matmul(hidden, weight, out=out)
        best = min(best, time.perf_counter() - started)
    return 2 * rows * layer.in_features * layer.out_features / best


def _difference(row, what: str) -> str:
    return f"{100 * row[f'{what}_diff']:+.2f} pp [{100 * row[f'{what}_diff_low']:+.2f}, {100 * row[f'{what}_diff_high']:+.2f}]"


def compare_evaluate(data_dir: Path, options: argparse.Namespace) -> None:
    """Sequential and full `evaluate` on a copy of `data_dir`: wall time, episodes, differing verdicts."""
    from dockxai.evaluation import closed_loop as closed_loop_module
    from dockxai.evaluation.closed_loop import outcome_of
    from dockxai.evaluation.sequential import sequential_verdict
    from dockxai.stages import evaluate

    agent = load_policy()
    eta, nu, target = start_region("LP4").sample(np.random.default_rng(0), 4)
    # starts the worker processes (and loads their compiled simulator) before either run is timed
    sail(agent, [Configuration("agent")] * 2, eta, nu, target, 2, quiet=True, description="warm-up", jobs=options.jobs)
    timed = closed_loop_module.sail_sequential
    spent: list[float] = []

    def sail_sequential(*arguments, **keywords):  # the closed loop's own share of each run
        started = time.perf_counter()
        try:
            return timed(*arguments, **keywords)
        finally:
            spent.append(time.perf_counter() - started)

    closed_loop_module.sail_sequential = sail_sequential
    runs: dict[bool, tuple] = {}
    try:
        with tempfile.TemporaryDirectory(prefix="bench-evaluate-") as scratch:
            copy = Path(scratch) / "data"
            shutil.copytree(data_dir, copy, ignore=shutil.ignore_patterns("evaluation", "report", ".locks"))
            for _ in range(options.repeats):  # alternating, the best of each: the machine's speed drifts
                for full in (False, True):
                    config = evaluate.Config(episodes=options.episodes, seconds=options.evaluate_seconds,
                                             jobs=options.jobs, full=full, validation_episodes=options.validation_episodes,
                                             confirmation_episodes=options.confirmation_episodes,
                                             collision_margin=options.collision_margin,
                                             docked_margin=options.docked_margin)
                    started = time.perf_counter()
                    summary = evaluate.run(config, DataDir(copy), quiet=True)
                    wall = (time.perf_counter() - started, spent[-1])
                    best = runs.get(full, ((np.inf, np.inf),))[0]
                    runs[full] = (tuple(min(a, b) for a, b in zip(best, wall)), summary, DataDir(copy).outcomes.read())
    finally:
        closed_loop_module.sail_sequential = timed
    ((fast, fast_loop), sequential, _), ((slow, slow_loop), whole, outcomes) = runs[False], runs[True]
    config = sequential.config
    print(f"evaluate on {data_dir} ({len(whole.closed_loop)} configurations, up to {config.episodes} episodes of "
          f"{config.seconds} s, looks at {', '.join(map(str, config.design.looks))}, margins "
          f"{config.collision_margin:g} / {config.docked_margin:g}, {options.jobs} jobs):")
    print(f"  sequential:    {fast:8.1f} s, of which the closed loop {fast_loop:8.1f} s")
    print(f"  --full (peer): {slow:8.1f} s, of which the closed loop {slow_loop:8.1f} s   ratio {slow / fast:5.2f} "
          f"(closed loop {slow_loop / fast_loop:5.2f})" + (f", best of {options.repeats}" if options.repeats > 1 else ""))
    for label, summary in (("sequential", sequential), ("--full", whole)):
        table = summary.closed_loop
        driven = table["replaced"] != "all"  # the agent drives at least one action
        print(f"  {label:10s} episodes sailed: {int(table['episodes'].sum()):8d} ({int(table.loc[driven, 'episodes'].sum())} "
              f"with the agent driving), {int(table['stopped_early'].sum())} configurations stopped early")
    mine, theirs = sequential.closed_loop.set_index("configuration"), whole.closed_loop.set_index("configuration")
    differ = [name for name in mine.index if bool(mine.loc[name, "passes"]) != bool(theirs.loc[name, "passes"])]
    print(f"  verdicts that differ: {len(differ)} of {len(mine)}")
    for name in differ:
        a, b = mine.loc[name], theirs.loc[name]
        print(f"    {name}: sequential {'passes' if a['passes'] else 'fails'} at look {a['look']} ({a['episodes']} episodes: "
              f"collisions {_difference(a, 'collision')}, docked {_difference(a, 'docked')}); full "
              f"{'passes' if b['passes'] else 'fails'} (collisions {_difference(b, 'collision')}, "
              f"docked {_difference(b, 'docked')})")
    reference = outcome_of(outcomes, "agent")
    mismatched = [name for name in mine.index if name != "agent" and mine.loc[name, "episodes"] < config.episodes
                  and sequential_verdict(outcome_of(outcomes, name), reference, config.design, config.margins).passes
                  != bool(mine.loc[name, "passes"])]
    print(f"  stopped verdicts that differ from the sequential test run on the full run's outcomes: {len(mismatched)}"
          + (f" ({', '.join(mismatched)})" if mismatched else ""))
    same = sequential.chosen.equals(whole.chosen) and sequential.search.equals(whole.search)
    print(f"  chosen depths and depth search: {'identical' if same else 'DIFFERENT'}")


SCHEDULES = ((0.25, 1.0), (0.1, 1.0), (0.1, 0.25, 1.0), (0.25, 0.5, 1.0), (0.1, 0.25, 0.5, 1.0), (0.1, 0.2, 0.4, 1.0))
"""Look schedules (fractions of the starts) that `--look-schedules` replays; the first is evaluate's default."""


def look_schedules(data_dir: Path) -> None:
    """The sequential test replayed under `SCHEDULES` on a full evaluate's outcomes (see the module)."""
    from types import SimpleNamespace

    from dockxai.evaluation.closed_loop import outcome_of
    from dockxai.evaluation.depth_choice import Margins, paired_verdict
    from dockxai.evaluation.sequential import SequentialDesign, sequential_verdict
    from dockxai.stages import evaluate

    data = DataDir(data_dir)
    outcomes, table = data.outcomes.read(), data.closed_loop.read()
    full_count = int(table["episodes"].max())
    if (table["episodes"] < full_count).any():
        raise SystemExit(f"{data_dir}: some configurations sailed fewer than {full_count} starts; "
                         "replay needs the outcomes of `dockxai evaluate --full`")
    chosen = data.chosen_depths.read()
    selected = [SimpleNamespace(name=row.configuration, replaced=row.replaced) for row in table.itertuples()]
    bound = evaluate.always_full(ModelLibrary(data), selected, chosen)  # the agent among them
    driven = dict(zip(table["configuration"], table["replaced"] != "all"))
    agent = outcome_of(outcomes, "agent")
    mine = {name: outcome_of(outcomes, name) for name in table["configuration"]}
    fixed = {name: bool(paired_verdict(o, agent, Margins())["passes"]) for name, o in mine.items()}
    print(f"look schedules on {data_dir}: {len(table)} configurations x {full_count} starts "
          f"({sum(driven.values())} with the agent driving), {len(bound)} bound to the full count "
          f"({sum(driven[n] for n in bound if n in driven)} with the agent driving); margins +1 pp / -2 pp")
    print(f"{'looks':24s} {'episodes':>9s} {'agent drives':>13s} {'ratio':>6s} {'differ':>7s} {'floor (agent)':>14s}")
    whole = full_count * sum(driven.values())
    for fractions in SCHEDULES:
        design = SequentialDesign.for_episodes(full_count, fractions)
        episodes = driving = floor = 0
        differ = []
        for name, outcome in mine.items():
            if name in bound:
                n, passes = full_count, fixed[name]
            else:
                verdict = sequential_verdict(outcome, agent, design, Margins())
                n, passes = verdict.episodes, verdict.passes
            episodes += n
            driving += n * driven[name]
            floor += (full_count if name in bound else design.looks[0]) * driven[name]
            differ += [name] if passes != fixed[name] else []
        print(f"{', '.join(map(str, design.looks)):24s} {episodes:9d} {driving:13d} {whole / driving:6.2f} "
              f"{len(differ):7d} {floor:14d}" + (f"  ({', '.join(differ)})" if differ else ""))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--data-dir", type=Path, default=DATA, help="data directory (default: the repository's data/)")
    parser.add_argument("--compare-evaluate", action="store_true",
                        help="run evaluate sequential and --full on a copy of --data-dir and compare them")
    parser.add_argument("--validation-episodes", type=int, default=300, help="for --compare-evaluate")
    parser.add_argument("--confirmation-episodes", type=int, default=1000, help="for --compare-evaluate")
    parser.add_argument("--repeats", type=int, default=1, help="runs of each for --compare-evaluate (the best is shown)")
    parser.add_argument("--collision-margin", type=float, default=0.01, help="for --compare-evaluate")
    parser.add_argument("--docked-margin", type=float, default=0.02, help="for --compare-evaluate")
    parser.add_argument("--vessels", type=int, default=4000)
    parser.add_argument("--threads", type=int, default=2, help="threads of the agent's inference")
    parser.add_argument("--jobs", type=int, default=2, help="processes of `sail` (one inference thread each)")
    parser.add_argument("--episodes", type=int, default=1000, help="starts per configuration of the closed loops")
    parser.add_argument("--inference-states", type=int, default=100_000,
                        help="states per inference call (evaluate asks the agent for about this many)")
    parser.add_argument("--seconds", type=int, default=100)
    parser.add_argument("--evaluate-seconds", type=int, default=1000, help="episode length of --compare-evaluate (s)")
    parser.add_argument("--full", action="store_true", help="also time a real 1000-episode closed loop of --data-dir")
    parser.add_argument("--look-schedules", action="store_true",
                        help="replay the sequential test under other looks on --data-dir's full evaluate outcomes")
    options = parser.parse_args()
    if options.look_schedules:
        look_schedules(options.data_dir)
        return
    if options.compare_evaluate:
        compare_evaluate(options.data_dir, options)
        return
    inference_threads(options.threads)
    agent = load_policy()
    data_dir = options.data_dir
    library = ModelLibrary(DataDir(data_dir))
    trees, source = five_deep_trees(library)
    n, seconds = options.vessels, options.seconds

    states = _observer(options.inference_states).observe()
    numpy_rate, torch_rate = inference_rate(agent.policy.act, states), inference_rate(_torch_act(agent.policy), states)
    print(f"agent inference on {len(states)} states, {options.threads} threads: act (numpy) {numpy_rate:12,.0f} states/s, "
          f"torch forward (peer) {torch_rate:12,.0f} states/s, ratio {numpy_rate / torch_rate:4.2f}")
    physics = steps_per_second(lambda states: np.zeros((len(states), 5)), n, seconds)
    by_agent = steps_per_second(GroupedController(agent.policy.act, [Configuration("agent")], n), n, seconds)
    by_trees = steps_per_second(GroupedController(agent.policy.act, [trees], n), n, seconds)
    print(f"{n} vessels x {seconds} s, {options.threads} inference threads")
    print(f"simulator alone (peer):  {physics:12,.0f} vessel-steps/s")
    print(f"agent drives:            {by_agent:12,.0f} vessel-steps/s ({physics / by_agent:5.1f} x slower than the simulator)")
    print(f"five trees drive ({source}): {by_trees:12,.0f} vessel-steps/s "
          f"({by_trees / by_agent:5.1f} x the agent's rate, {physics / by_trees:4.1f} x slower than the simulator)")

    singles = [Configuration(f"{a}:10", {a: trees.models[a]}) for a in ACTION_COLUMNS]
    groups, episodes = singles + singles[:3], options.episodes
    eta, nu, target = start_region("LP4").sample(np.random.default_rng(0), episodes)
    steps = len(groups) * episodes * seconds
    # starts the worker processes (and loads their compiled simulator), as evaluate's validation does before its main run
    sail(agent, groups, eta[:4], nu[:4], target[:4], 2, quiet=True, description="warm-up", jobs=options.jobs)
    started = time.perf_counter()
    sail(agent, groups, eta, nu, target, seconds, quiet=True, description="bench", jobs=options.jobs)
    chunked = steps / (time.perf_counter() - started)
    inference_threads(options.threads)
    repeat = len(groups)
    started = time.perf_counter()
    rollout(GroupedController(agent.policy.act, groups, episodes), np.tile(eta, (repeat, 1)), np.tile(nu, (repeat, 1)),
            np.tile(target, (repeat, 1)), seconds, record=False)
    whole = steps / (time.perf_counter() - started)
    print(f"closed loop of {len(groups)} single depth-10 replacements x {episodes} episodes x {seconds} s:")
    print(f"  sail, chunks over {options.jobs} processes (evaluate): {chunked:12,.0f} vessel-steps/s")
    print(f"  one rollout of all, {options.threads} threads (peer):   {whole:12,.0f} vessel-steps/s "
          f"(ratio {chunked / whole:4.2f})")

    configurations = single_configurations(library) + uniform_sets(library)
    with_agent = sum(len(c.models) < len(ACTION_COLUMNS) for c in configurations)
    trees_only = len(configurations) - with_agent
    if len(configurations) > 1:
        estimate = 1000 * 1000 * (with_agent / chunked + trees_only / (2 * by_trees))
        print(f"evaluate --episodes 1000 over the {len(configurations)} configurations of {data_dir} "
              f"({with_agent} with the agent, {trees_only} trees only): about {estimate / 60:.1f} min of closed loop "
              "at these rates (target <= 6 min), before validation and the depth search")
        peak = product_rate(agent.policy)
        flops = decision_flops(agent.policy)
        floor = 1000 * 1000 * (with_agent * flops / peak + len(configurations) / physics) / options.jobs
        print(f"  its floor over {options.jobs} processes: {floor / 60:.1f} min (the agent's {flops / 1e6:.2f} MFLOP decisions "
              f"at one thread's float32 product rate, {peak / 1e9:.1f} GFLOP/s, plus the simulator alone; "
              f"the estimate is {estimate / floor:4.2f} x the floor)")
    if options.full and len(configurations) > 1:
        eta, nu, target = start_region("LP4").sample(np.random.default_rng(0), 1000)
        started = time.perf_counter()
        closed_loop(agent, configurations, eta, nu, target, 1000, quiet=False, description="bench", jobs=options.jobs)
        print(f"measured: {len(configurations)} configurations x 1000 episodes x 1000 s in "
              f"{(time.perf_counter() - started) / 60:.1f} min")


if __name__ == "__main__":
    main()
