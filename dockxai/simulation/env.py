"""Gymnasium faces of the docking core: one vessel (`DockingEnv`) and many (`DockingVectorEnv`).

Both are registered as `dockxai.ENV_ID` on `import dockxai`: `gymnasium.make(ENV_ID)` and
`gymnasium.make_vec(ENV_ID, num_envs=N, vectorization_mode="vector_entry_point")`.
Observations are the nine states of `dockxai.STATE_COLUMNS` (raw units, float32); actions are
five normalized values in [-1, 1] (`dockxai.ACTION_COLUMNS`), clipped when outside. An episode
ends (terminated) when the hull touches land and is truncated after `max_episode_steps` steps of
1 s. Infos carry the `pose` (x m, y m, psi rad), the body `velocity` (u m/s, v m/s, r rad/s) and
whether the vessel lies `docked` (`DockingCriterion`).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from dockxai import ACTION_COLUMNS, EPISODE_STEPS, STATE_COLUMNS
from dockxai.simulation.core import DockingCore, DockingCriterion, RewardConfig
from dockxai.simulation.harbour import BERTH
from dockxai.simulation.phases import StartRegion, start_region

# Bounds wide enough for any pose in a harbour a few km across and any speed the thrusters reach.
_BOUNDS = {
    "x_tilde": (-5e3, 5e3), "y_tilde": (-5e3, 5e3), "l": (0.0, 1.0), "u": (-20.0, 20.0), "v": (-20.0, 20.0),
    "r": (-2.0, 2.0), "d_obs": (-200.0, 5e3), "psi_tilde_obs": (-np.pi, np.pi), "psi_tilde": (-np.pi, np.pi),
}
OBSERVATION_LOW = np.array([_BOUNDS[name][0] for name in STATE_COLUMNS], dtype=np.float32)
OBSERVATION_HIGH = np.array([_BOUNDS[name][1] for name in STATE_COLUMNS], dtype=np.float32)


def observation_space() -> spaces.Box:
    """The nine states of one vessel (m, m, 0/1, m/s, m/s, rad/s, m, rad, rad in STATE_COLUMNS order)."""
    return spaces.Box(OBSERVATION_LOW, OBSERVATION_HIGH, dtype=np.float32)


def action_space() -> spaces.Box:
    """Five normalized actions of one vessel in [-1, 1]."""
    return spaces.Box(-1.0, 1.0, shape=(len(ACTION_COLUMNS),), dtype=np.float32)


def _region(phase: str | StartRegion) -> StartRegion:
    return phase if isinstance(phase, StartRegion) else start_region(phase)


def _state_option(options: dict[str, Any] | None, n: int) -> np.ndarray | None:
    """options["state"] as (n, 6) rows [x, y, psi, u, v, r], or None when absent."""
    if not options or "state" not in options:
        return None
    state = np.asarray(options["state"], dtype=float)
    if state.shape not in ((6,), (n, 6)) or not np.all(np.isfinite(state)):
        rows = "six finite numbers [x, y, psi, u, v, r]" + (f" or ({n}, 6) rows of them" if n > 1 else "")
        raise ValueError(f"options['state'] must be {rows}")
    return np.broadcast_to(state, (n, 6))


class DockingEnv(gym.Env):
    """One vessel docking at `berth` = (x m, y m, psi rad); starts drawn from `phase`.

    `reset(options={"state": [x, y, psi, u, v, r]})` starts from a given state instead (the
    target is then the berth itself). `max_episode_steps` None leaves truncation to gymnasium's
    TimeLimit wrapper, which `gymnasium.make` adds.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(
        self,
        *,
        berth: tuple[float, float, float] = BERTH,
        phase: str | StartRegion = "LP4",
        max_episode_steps: int | None = None,
        reward: RewardConfig | None = None,
        render_mode: str | None = None,
    ) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"unknown render_mode '{render_mode}'; valid: rgb_array")
        self.berth = tuple(float(v) for v in berth)
        self.region = _region(phase)
        self.max_episode_steps = max_episode_steps
        self.render_mode = render_mode
        self.core = DockingCore(1, reward=reward or RewardConfig())
        self.observation_space = observation_space()
        self.action_space = action_space()
        self.criterion = DockingCriterion()
        self.elapsed = 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        state = _state_option(options, 1)
        if state is None:
            eta, nu, target = self.region.sample(self.np_random, 1, berth=self.berth, harbour=self.core.harbour)
        else:
            eta, nu, target = state[:, :3], state[:, 3:], np.array([self.berth])
        self.core.reset(slice(None), eta, nu, target)
        self.elapsed = 0
        return self.core.observe()[0].astype(np.float32), self._info()

    def step(self, action):
        action = np.asarray(action, dtype=float)
        if action.shape != (5,):
            raise ValueError(f"action must have shape (5,), got {action.shape}")
        result = self.core.step(action[None, :])
        self.elapsed += 1
        terminated = bool(result.collided[0])
        truncated = self.max_episode_steps is not None and self.elapsed >= self.max_episode_steps and not terminated
        return result.observation[0].astype(np.float32), float(result.reward[0]), terminated, truncated, self._info()

    def _info(self) -> dict[str, Any]:
        core = self.core
        return {
            "pose": core.eta[0].copy(),
            "velocity": core.nu[0].copy(),
            "docked": bool(self.criterion.holds(core.eta, core.nu, core.berth)[0] and not core.on_land[0]),
        }

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        from dockxai.simulation.render import render_rgb

        return render_rgb(self.core.harbour, self.core.eta[0], self.core.berth[0])


class DockingVectorEnv(VectorEnv):
    """`num_envs` vessels on one batched core, each resetting itself the step its episode ends.

    Same-step autoreset (`metadata["autoreset_mode"]`): where an episode ended, the returned
    observation is already the first of the next episode; `infos["final_obs"][i]` holds the last
    observation of the one that ended and `infos["final_info"]` its infos (masks `_final_obs`,
    `_final_info`), as gymnasium's own vector environments report them. Starts are drawn from
    `np_random`, seeded by `reset(seed=...)`; `reset(options={"state": (num_envs, 6)})` starts
    every vessel from given rows [x, y, psi, u, v, r] instead.
    """

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(
        self,
        num_envs: int = 1,
        *,
        berth: tuple[float, float, float] = BERTH,
        phase: str | StartRegion = "LP4",
        max_episode_steps: int = EPISODE_STEPS,
        reward: RewardConfig | None = None,
    ) -> None:
        if num_envs < 1:
            raise ValueError(f"num_envs must be at least 1, got {num_envs}")
        self.num_envs = num_envs
        self.berth = tuple(float(v) for v in berth)
        self.region = _region(phase)
        self.max_episode_steps = max_episode_steps
        self.core = DockingCore(num_envs, reward=reward or RewardConfig())
        self.criterion = DockingCriterion()
        self.elapsed = np.zeros(num_envs, dtype=int)
        """Steps (s) into each vessel's current episode."""
        self.single_observation_space = observation_space()
        self.single_action_space = action_space()
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start every vessel afresh; returns the observations (num_envs, 9) and the infos."""
        super().reset(seed=seed)
        state = _state_option(options, self.num_envs)
        if state is None:
            self._restart(np.arange(self.num_envs))
        else:
            self.core.reset(slice(None), state[:, :3], state[:, 3:], np.array(self.berth))
            self.elapsed[:] = 0
        return self.core.observe().astype(np.float32), self._infos()

    def step(self, actions: np.ndarray):
        """Advance every vessel 1 s; (observations, rewards, terminated, truncated, infos)."""
        result = self.core.step(actions)
        self.elapsed += 1
        terminated = result.collided
        truncated = (self.elapsed >= self.max_episode_steps) & ~terminated
        observation = result.observation.astype(np.float32)
        done = np.flatnonzero(terminated | truncated)
        if not len(done):
            return observation, result.reward, terminated, truncated, self._infos()
        ended = np.zeros(self.num_envs, dtype=bool)
        ended[done] = True
        final_obs = np.full(self.num_envs, None, dtype=object)
        for i in done:
            final_obs[i] = observation[i].copy()
        final_info = self._infos(mask=ended)
        self._restart(done)
        observation[done] = self.core.observe(done)
        infos = self._infos()
        infos.update(final_obs=final_obs, _final_obs=ended, final_info=final_info, _final_info=ended.copy())
        return observation, result.reward, terminated, truncated, infos

    def _restart(self, which: np.ndarray) -> None:
        eta, nu, target = self.region.sample(self.np_random, len(which), berth=self.berth, harbour=self.core.harbour)
        self.core.reset(which, eta, nu, target)
        self.elapsed[which] = 0

    def _infos(self, mask: np.ndarray | None = None) -> dict[str, Any]:
        """Batched infos with gymnasium's `_key` masks: of every vessel, or of those in `mask`
        (zeros elsewhere, as gymnasium's vector environments leave them)."""
        core = self.core
        infos = {"pose": core.eta.copy(), "velocity": core.nu.copy(),
                 "docked": self.criterion.holds(core.eta, core.nu, core.berth) & ~core.on_land}
        if mask is None:
            mask = np.ones(self.num_envs, dtype=bool)
        else:
            for value in infos.values():
                value[~mask] = 0
        return {key: item for name, value in infos.items() for key, item in ((name, value), (f"_{name}", mask.copy()))}
