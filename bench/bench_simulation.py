"""Throughput of the batched docking core (vessel-steps per second) at N = 1, 64, 1024 vessels.

Peer: the gymnasium face stepping one vessel at a time, measured in the same run. The gymnasium
vector face (`gymnasium.make_vec`, batched infos and same-step autoreset) is measured beside the
bare core at N = 64, the training width.
Targets: >= 200,000 vessel-steps/s at N = 1024; <= 100 us per single-vessel step.
"""

from __future__ import annotations

import time

import gymnasium as gym
import numpy as np

from dockxai import ENV_ID
from dockxai.simulation import DockingCore, DockingEnv, start_region


def core_rate(n_vessels: int, seconds: float = 2.0) -> float:
    rng = np.random.default_rng(0)
    core = DockingCore(n_vessels)
    eta, nu, berth = start_region("LP4").sample(rng, n_vessels)
    core.reset(slice(None), eta, nu, berth)
    actions = rng.uniform(-0.2, 0.2, size=(64, n_vessels, 5))
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        core.step(actions[steps % 64])
        steps += 1
    return steps * n_vessels / (time.perf_counter() - start)


def vector_rate(n_vessels: int, seconds: float = 2.0) -> float:
    envs = gym.make_vec(ENV_ID, num_envs=n_vessels, vectorization_mode="vector_entry_point")
    envs.reset(seed=0)
    actions = np.random.default_rng(0).uniform(-0.2, 0.2, size=(64, n_vessels, 5))
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        envs.step(actions[steps % 64])
        steps += 1
    return steps * n_vessels / (time.perf_counter() - start)


def gymnasium_rate(seconds: float = 2.0) -> float:
    env = DockingEnv()
    env.reset(seed=0)
    action = np.zeros(5, dtype=np.float32)
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        env.step(action)
        steps += 1
    return steps / (time.perf_counter() - start)


def main() -> None:
    peer = gymnasium_rate()
    print(f"gymnasium DockingEnv, one vessel:  {peer:12,.0f} vessel-steps/s  ({1e6 / peer:6.1f} us/step)")
    for n in (1, 64, 1024):
        rate = core_rate(n)
        line = f"batched core, N = {n:5d}:          {rate:12,.0f} vessel-steps/s  ({rate / peer:7.1f} x gymnasium)"
        if n == 1:
            line += f"  {1e6 / rate:6.1f} us/step (target <= 100)"
        if n == 1024:
            line += "  (target >= 200,000)"
        print(line)
        if n == 64:
            vector = vector_rate(n)
            print(f"gymnasium make_vec, N = {n:5d}:     {vector:12,.0f} vessel-steps/s  ({vector / rate:7.2f} x the core)")


if __name__ == "__main__":
    main()
