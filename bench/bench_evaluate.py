"""Closed-loop speed: vessel-steps per second of the batched rollout when the agent drives, when
five depth-10 trees drive (no agent call at all), and the simulator alone (the peer both are
measured against); then the closed loop as `evaluate` sails it (`sail`: chunks of one
configuration over two processes of one inference thread each) beside one rollout of every vessel
with two inference threads (the engine it replaced), and the cost of a whole
`evaluate --episodes 1000` from that rate, beside its floor: the agent's decisions at one thread's
float32 product rate for its widest layer, plus the simulator, with no other cost. The agent's
batched inference (`DockingPolicy.act`,
numpy's BLAS) is also timed beside the same network through torch (`forward`), its peer.

Uses the fitted ORTs of `data/` when `make all` has made them, else random depth-10 trees with
thresholds at quantiles of docking-like states. `--full` also times one real closed loop of every
configuration of `data/` at 1000 episodes (minutes).
"""

from __future__ import annotations

import argparse
import sys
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--vessels", type=int, default=4000)
    parser.add_argument("--seconds", type=int, default=100)
    parser.add_argument("--threads", type=int, default=2, help="threads of the agent's inference")
    parser.add_argument("--jobs", type=int, default=2, help="processes of `sail` (one inference thread each)")
    parser.add_argument("--episodes", type=int, default=1000, help="starts per configuration of the closed loops")
    parser.add_argument("--inference-states", type=int, default=100_000,
                        help="states per inference call (evaluate asks the agent for about this many)")
    parser.add_argument("--full", action="store_true", help="also time a real 1000-episode closed loop of data/")
    options = parser.parse_args()
    inference_threads(options.threads)
    agent = load_policy()
    library = ModelLibrary(DataDir(DATA))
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
        print(f"evaluate --episodes 1000 over the {len(configurations)} configurations of {DATA} "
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
