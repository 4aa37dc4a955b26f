"""Gymnasium faces of the docking core: one vessel (`DockingEnv`) and many (`DockingVectorEnv`).

Observations are the nine states of `dockxai.simulation.harbour.observe` (raw units); actions are
five normalized values in [-1, 1] (f1, f2, f3, a1, a2), clipped when outside. An episode ends
(terminated) when the hull touches land and is truncated after `max_steps` seconds.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from dockxai.simulation.core import DockingCore, DockingCriterion, RewardConfig
from dockxai.simulation.harbour import BERTH
from dockxai.simulation.phases import StartRegion, start_region

# Bounds wide enough for any pose in a harbour a few km across and any speed the thrusters reach.
OBSERVATION_LOW = np.array([-5e3, -5e3, 0.0, -20.0, -20.0, -2.0, -200.0, -np.pi, -np.pi], dtype=np.float32)
OBSERVATION_HIGH = np.array([5e3, 5e3, 1.0, 20.0, 20.0, 2.0, 5e3, np.pi, np.pi], dtype=np.float32)


def observation_space() -> spaces.Box:
    """The nine states (m, m, 0/1, m/s, m/s, rad/s, m, rad, rad)."""
    return spaces.Box(OBSERVATION_LOW, OBSERVATION_HIGH, dtype=np.float32)


def action_space() -> spaces.Box:
    """Five normalized actions in [-1, 1]."""
    return spaces.Box(-1.0, 1.0, shape=(5,), dtype=np.float32)


def _region(phase: str | StartRegion) -> StartRegion:
    return phase if isinstance(phase, StartRegion) else start_region(phase)


def _state_option(options: dict[str, Any] | None) -> np.ndarray | None:
    if not options or "state" not in options:
        return None
    state = np.asarray(options["state"], dtype=float)
    if state.shape != (6,) or not np.all(np.isfinite(state)):
        raise ValueError("options['state'] must be six finite numbers [x, y, psi, u, v, r]")
    return state


class DockingEnv(gym.Env):
    """One vessel docking at `berth` = (x m, y m, psi rad); starts drawn from `phase`.

    `reset(options={"state": [x, y, psi, u, v, r]})` starts from a given state instead
    (the target is then the berth itself).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(
        self,
        *,
        berth: tuple[float, float, float] = BERTH,
        phase: str | StartRegion = "LP4",
        max_steps: int = 1000,
        reward: RewardConfig | None = None,
        render_mode: str | None = None,
    ) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"unknown render_mode '{render_mode}'; valid: rgb_array")
        self.berth = tuple(float(v) for v in berth)
        self.region = _region(phase)
        self.max_steps = max_steps
        self.render_mode = render_mode
        self.core = DockingCore(1, reward=reward or RewardConfig())
        self.observation_space = observation_space()
        self.action_space = action_space()
        self.criterion = DockingCriterion()
        self.elapsed = 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        state = _state_option(options)
        if state is None:
            eta, nu, target = self.region.sample(self.np_random, 1, berth=self.berth, harbour=self.core.harbour)
        else:
            eta, nu, target = state[None, :3], state[None, 3:], np.array([self.berth])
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
        truncated = self.elapsed >= self.max_steps and not terminated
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


class DockingVectorEnv:
    """Many vessels on one core, each resetting itself the step its episode ends.

    `step` returns (observation, reward, terminated, truncated, final_observation): where an
    episode ended, `observation` is already the first state of the next episode and
    `final_observation` holds the last state of the one that ended (NaN elsewhere).
    """

    def __init__(
        self,
        n_vessels: int,
        *,
        berth: tuple[float, float, float] = BERTH,
        phase: str | StartRegion = "LP4",
        max_steps: int = 1000,
        reward: RewardConfig | None = None,
        seed: int | None = None,
    ) -> None:
        self.n_vessels = n_vessels
        self.berth = tuple(float(v) for v in berth)
        self.region = _region(phase)
        self.max_steps = max_steps
        self.core = DockingCore(n_vessels, reward=reward or RewardConfig())
        self.rng = np.random.default_rng(seed)
        self.elapsed = np.zeros(n_vessels, dtype=int)
        self.observation_space = observation_space()
        self.action_space = action_space()

    def reset(self, seed: int | None = None) -> np.ndarray:
        """Start every vessel afresh; returns the observations (N, 9)."""
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self._restart(np.arange(self.n_vessels))
        return self.core.observe()

    def _restart(self, which: np.ndarray) -> None:
        eta, nu, target = self.region.sample(self.rng, len(which), berth=self.berth, harbour=self.core.harbour)
        self.core.reset(which, eta, nu, target)
        self.elapsed[which] = 0

    def step(self, actions: np.ndarray):
        result = self.core.step(actions)
        self.elapsed += 1
        terminated = result.collided
        truncated = (self.elapsed >= self.max_steps) & ~terminated
        observation = result.observation
        final = np.full_like(observation, np.nan)
        done = np.flatnonzero(terminated | truncated)
        if len(done):
            final[done] = observation[done]
            self._restart(done)
            observation = observation.copy()
            observation[done] = self.core.observe(done)
        return observation, result.reward, terminated, truncated, final
