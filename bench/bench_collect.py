"""`collect --episodes 500` wall time (target <= 60 s), beside the same work done one vessel at a
time through the gymnasium face (measured on 10 episodes and scaled to 500)."""

from __future__ import annotations

import tempfile
import time

import numpy as np

from dockxai.agent.policy import load_policy, use_one_thread
from dockxai.layout import DataDir
from dockxai.simulation import DockingEnv, start_region
from dockxai.stages import collect


def one_at_a_time(agent, episodes: int, seconds: int) -> float:
    eta, nu, _ = start_region("LP4").sample(np.random.default_rng(0), episodes)
    start = time.perf_counter()
    for i in range(episodes):
        env = DockingEnv(max_episode_steps=seconds)
        observation, _ = env.reset(options={"state": np.r_[eta[i], nu[i]]})
        for _ in range(seconds):
            action = agent.policy.act(observation[None].astype(float))[0]
            observation, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                break
    return time.perf_counter() - start


def main() -> None:
    use_one_thread()
    agent = load_policy()
    with tempfile.TemporaryDirectory() as folder:
        start = time.perf_counter()
        summary = collect.run(collect.Config(episodes=500), DataDir(folder), quiet=True).table
        batched = time.perf_counter() - start
    peer = one_at_a_time(agent, 10, 500) * 50
    samples = int(summary.loc[summary["split"] == "all", "samples"].iloc[0])
    print(f"collect --episodes 500 (batched): {batched:6.1f} s for {samples:,} samples (target <= 60 s)")
    print(f"one vessel at a time (gymnasium, 10 episodes scaled to 500): {peer:6.1f} s  "
          f"-> batched is {peer / batched:5.1f} x faster")


if __name__ == "__main__":
    main()
