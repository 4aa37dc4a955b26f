"""A thin Stable-Baselines3 `VecEnv` over the gymnasium `DockingVectorEnv`.

Vessels whose episode ends are reset in the same step: the returned observation is the first
of the next episode, `infos[i]["terminal_observation"]` the last of the one that ended, and
`infos[i]["TimeLimit.truncated"]` tells a time limit from a collision. Ended episodes also
report `infos[i]["episode"] = {"r", "l", "collided", "docked"}` for SB3's episode buffer.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnv

from dockxai.simulation.core import RewardConfig
from dockxai.simulation.env import DockingVectorEnv
from dockxai.simulation.phases import StartRegion


class DockingSB3VecEnv(VecEnv):
    """N docking vessels as one SB3 vectorized environment.

    Starts come from one random stream seeded at the first reset, by SB3's `seed()` (PPO calls it
    with its own seed) or else by `seed` here.
    """

    def __init__(self, n_vessels: int, region: StartRegion, *, max_episode_steps: int, reward: RewardConfig,
                 seed: int | None = None) -> None:
        self.render_mode = None
        self.vector = DockingVectorEnv(n_vessels, phase=region, max_episode_steps=max_episode_steps, reward=reward)
        super().__init__(n_vessels, self.vector.single_observation_space, self.vector.single_action_space)
        if seed is not None:
            self.seed(seed)
        self.episode_return = np.zeros(n_vessels)
        self._actions: np.ndarray | None = None

    def set_region(self, region: StartRegion, max_episode_steps: int) -> None:
        """Draw later starts from another region (episodes under way finish as they are)."""
        self.vector.region = region
        self.vector.max_episode_steps = max_episode_steps

    def reset(self) -> np.ndarray:
        self.episode_return[:] = 0.0
        observation, _ = self.vector.reset(seed=self._seeds[0])
        self._reset_seeds()
        return observation

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, dtype=float)

    def step_wait(self):
        lengths = self.vector.elapsed + 1
        observation, reward, terminated, truncated, vector_infos = self.vector.step(self._actions)
        self.episode_return += reward
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        done = terminated | truncated
        for i in np.flatnonzero(done):
            infos[i] = {
                "terminal_observation": vector_infos["final_obs"][i],
                "TimeLimit.truncated": bool(truncated[i]),
                "episode": {"r": float(self.episode_return[i]), "l": int(lengths[i]), "collided": bool(terminated[i]),
                            "docked": bool(vector_infos["final_info"]["docked"][i])},
            }
            self.episode_return[i] = 0.0
        return observation, reward.astype(np.float32), done, infos

    def close(self) -> None:
        self.vector.close()

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return [getattr(self, attr_name)] * len(self._indices(indices))

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        return [getattr(self, method_name)(*method_args, **method_kwargs)] * len(self._indices(indices))

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False] * len(self._indices(indices))

    def _indices(self, indices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        return [indices] if isinstance(indices, int) else list(indices)
