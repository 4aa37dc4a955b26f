"""Closed-loop evaluation speed: about 60 configurations x 100 episodes x 1000 s (target <= 5 min),
and how it scales from 100 to 1000 episodes.

Uses the fitted models of `data/` when `make all` has made them; otherwise stand-ins of the same
prediction cost: the LMT fitted on the dataset (or synthetic data), random ORT-shaped trees of
depth 1..10 for each action, and NNRTs of depth 1..4 fitted briefly. Peer: the same work one
configuration at a time (measured on a few configurations and scaled), in the same run.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))

from synthetic import docking_like  # noqa: E402

from dockxai import ACTION_COLUMNS, STATE_COLUMNS  # noqa: E402
from dockxai.agent.policy import load_policy, use_one_thread  # noqa: E402
from dockxai.evaluation.closed_loop import closed_loop, single_configurations  # noqa: E402
from dockxai.evaluation.models import ActionModel, Configuration, ModelLibrary  # noqa: E402
from dockxai.layout import DataDir, ModelRef  # noqa: E402
from dockxai.simulation.phases import start_region  # noqa: E402
from dockxai.trees.lmt import LinearModelTreeRegressor  # noqa: E402
from dockxai.trees.nnrt import NNRTRegressor  # noqa: E402
from dockxai.trees.structure import LEAF, TreeArrays  # noqa: E402

DATA = Path(__file__).resolve().parents[1] / "data"


class _Tree:
    """An in-memory stand-in with the interface ActionModel reads (`raw_tree_`)."""

    def __init__(self, tree: TreeArrays) -> None:
        self.tree = tree

    def raw_tree_(self) -> TreeArrays:
        return self.tree


def random_tree(depth: int, X: np.ndarray, rng: np.random.Generator) -> TreeArrays:
    """A full tree of `depth` with thresholds at data quantiles and small linear leaves."""
    n_nodes = 2 ** (depth + 1) - 1
    internal = np.arange(n_nodes) < 2**depth - 1
    left = np.where(internal, 2 * np.arange(n_nodes) + 1, LEAF)
    right = np.where(internal, 2 * np.arange(n_nodes) + 2, LEAF)
    feature = np.where(internal, rng.integers(0, X.shape[1], n_nodes), LEAF)
    threshold = np.array([np.quantile(X[:, f], rng.uniform(0.2, 0.8)) if f >= 0 else np.nan for f in feature])
    coef = rng.normal(0, 1e-3, (n_nodes, 1, X.shape[1])) * (~internal)[:, None, None]  # linear leaves only
    return TreeArrays(left, right, feature, threshold, np.zeros((n_nodes, 1)), coef, np.ones(n_nodes, dtype=np.int64))


def stand_in_configurations() -> list[Configuration]:
    episodes = DataDir(DATA).episodes
    if episodes.exists():
        frame = episodes.read()
        X, Y = frame[list(STATE_COLUMNS)].to_numpy(), frame[list(ACTION_COLUMNS)].to_numpy()
    else:
        X, Y = docking_like(50_000, seed=0)
    rng = np.random.default_rng(0)
    lmt = LinearModelTreeRegressor(max_leaves=681, random_state=0).fit(X[:50_000], Y[:50_000])
    configurations = [Configuration("agent")]
    lmt_models = {a: ActionModel(ModelRef("lmt", None, None, None), a, lmt, j) for j, a in enumerate(ACTION_COLUMNS)}
    configurations += [Configuration(f"lmt:{a}", {a: lmt_models[a]}) for a in ACTION_COLUMNS]
    configurations.append(Configuration("lmt:all", lmt_models))
    for action in ACTION_COLUMNS:
        for depth in range(1, 11):
            model = ActionModel(ModelRef("ort", action, depth, None), action, _Tree(random_tree(depth, X, rng)))
            configurations.append(Configuration(f"ort:{action}:{depth}", {action: model}))
    subset = rng.choice(len(X), 5000, replace=False)
    for depth in range(1, 5):
        nnrt = NNRTRegressor(max_depth=depth, n_inits=1, routing_steps=5, max_epochs=1, random_state=0)
        nnrt.fit(X[subset], Y[subset, 2])
        for action in ACTION_COLUMNS:
            model = ActionModel(ModelRef("nnrt", action, depth, None), action, nnrt)
            configurations.append(Configuration(f"nnrt:{action}:{depth}", {action: model}))
    chosen = {a: configurations[8 + 10 * j + 7].models[a] for j, a in enumerate(ACTION_COLUMNS)}
    configurations.append(Configuration("ort:all:chosen", chosen))
    return configurations


def main() -> None:
    use_one_thread()
    agent = load_policy()
    library = ModelLibrary(DataDir(DATA))
    if len(library.refs) >= 50:
        configurations = single_configurations(library)
        source = f"fitted models of {DATA}"
    else:
        configurations = stand_in_configurations()
        source = "stand-in models (run `make all` to time the fitted ones)"
    episodes, seconds = 100, 1000
    eta, nu, target = start_region("LP4").sample(np.random.default_rng(0), episodes)
    start = time.perf_counter()
    results = closed_loop(agent, configurations, eta, nu, target, seconds, quiet=True, description="bench")
    batched = time.perf_counter() - start
    sample = configurations[:: max(1, len(configurations) // 4)][:4]
    start = time.perf_counter()
    for configuration in sample:
        closed_loop(agent, [configuration], eta, nu, target, seconds, quiet=True, description="peer")
    one_at_a_time = (time.perf_counter() - start) / len(sample) * len(configurations)
    subset = configurations[:: max(1, len(configurations) // 8)][:8]
    timings = {}
    for count in (100, 1000):
        more_eta, more_nu, more_target = start_region("LP4").sample(np.random.default_rng(1), count)
        start = time.perf_counter()
        closed_loop(agent, subset, more_eta, more_nu, more_target, seconds, quiet=True, description="scaling")
        timings[count] = time.perf_counter() - start
    print(f"models: {source}")
    print(f"closed loop, {len(configurations)} configurations x {episodes} episodes x {seconds} s, batched: "
          f"{batched:6.1f} s (target <= 300 s); agent collisions {results.loc[0, 'collisions']}/{episodes}")
    print(f"one configuration at a time (4 timed, scaled): {one_at_a_time:6.1f} s -> batched is "
          f"{one_at_a_time / batched:4.1f} x faster")
    print(f"scaling, {len(subset)} configurations: 100 episodes {timings[100]:5.1f} s, 1000 episodes {timings[1000]:5.1f} s "
          f"(ratio {timings[1000] / timings[100]:4.1f}; linear is 10)")


if __name__ == "__main__":
    main()
