"""How much the outcome depends on the action at a state: VIPER's weights without a Q-function.

VIPER weights a state s by V(s) - min_a Q(s, a), the most that one wrong action there can cost.
The docking agent exports only its actor (`dockxai.agent.policy`), so Q is estimated by rollouts
in the batched simulator instead:

    Q_hat(s, a) = summed reward over `horizon` seconds when action a is held for `hold` seconds
                  from s, after which the expert drives
    criticality(s) = max over candidates - min over candidates of Q_hat(s, a)

with the candidates the expert's own action and `perturbations` actions drawn uniformly from the
action box [-1, 1]^5 (seeded). The best candidate (normally the expert's) stands for V(s). The
reward is the agent's own (`RewardConfig`) without its action-change term: that term charges a
perturbation for being a change, everywhere alike, and says nothing about the outcome. The
collision penalty and the obstacle and berth terms remain, so the spread is large where a wrong
action can put the hull on the quay or spoil the berthing, and near zero in open water, where
the expert recovers from any short mistake at no cost. A perturbed action is held for a few
seconds because a tree errs alike over neighbouring states: one wrong second of thrust hardly
moves a 1 Hz vessel, a tree's wrong leaf acts for as long as the vessel stays in it.

Within an episode the states a second apart nearly coincide, so only every `stride`-th second
is estimated and the other rows take the estimate of the first row of their stretch.

`proximity` is the cheap baseline: exp(-d_obs / length), large within tens of metres of the
shore. It sees the quay but not the berth, and it also rewards states beside the shore where
the expert is in no danger.

Of the two, criticality is the measure to use when states are weighted: it asks the question
VIPER asks (what does a wrong action here cost?) of the simulator that defines the outcome,
while proximity guesses the answer from one feature. The `dagger` stage weights by criticality
by default (see docs/guide.md for what it gained in closed loop); the library's
`DaggerConfig.weighting` stays "none", as other environments need not define it.

Raw values become weights by `normalise_weights`: clipped between a floor (no state drops out of
the fit) and a ceiling (no state stands for hundreds), then mean 1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from dockxai import POSE_COLUMNS, STATE_COLUMNS
from dockxai.simulation.core import RewardConfig
from dockxai.simulation.rollout import Controller, rollout

DEFAULT_FLOOR = 0.1
"""Least weight, as a multiple of the mean raw value."""
DEFAULT_CEILING = 20.0
"""Greatest weight, as a multiple of the mean raw value: a state where a perturbation collides
costs the 600 of the collision penalty, and uncapped it would stand for hundreds of rows."""
PROXIMITY_LENGTH = 20.0
"""Decay length of the proximity weight (m)."""
_VELOCITIES = [STATE_COLUMNS.index(name) for name in ("u", "v", "r")]


@dataclass(frozen=True)
class CriticalityConfig:
    """How the rollout estimate of criticality is made."""

    perturbations: int = 4
    """Random actions tried per state, beside the expert's."""
    hold: int = 5
    """Seconds a perturbed action is held before the expert takes over."""
    horizon: int = 30
    """Seconds over which the reward is summed, counted from the state (>= hold)."""
    stride: int = 10
    """Seconds between the states of an episode that are estimated."""
    batch: int = 2000
    """States per batched rollout (each takes perturbations + 1 vessels)."""

    def __post_init__(self) -> None:
        for name in ("perturbations", "hold", "horizon", "stride", "batch"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        if self.horizon < self.hold:
            raise ValueError(f"horizon ({self.horizon} s) must be at least hold ({self.hold} s)")


class _HoldThenExpert:
    """For vessels [n_expert:], hold `held` actions for `hold` steps; the expert drives the rest."""

    def __init__(self, expert: Controller, held: np.ndarray, n_expert: int, hold: int) -> None:
        self.expert, self.held, self.n_expert, self.hold = expert, held, n_expert, hold
        self.step = 0

    def __call__(self, states: np.ndarray) -> np.ndarray:
        actions = self.expert(states)
        if self.step < self.hold:
            actions[self.n_expert :] = self.held
        self.step += 1
        return actions


def action_spread(expert: Controller, eta: np.ndarray, nu: np.ndarray, berth: np.ndarray,
                  rng: np.random.Generator, config: CriticalityConfig = CriticalityConfig()) -> np.ndarray:
    """Criticality (reward units) of the states given by poses eta (n, 3), velocities nu (n, 3)
    and targets berth (n, 3) or (3,): max - min of the summed reward over the candidates."""
    eta, nu = np.atleast_2d(np.asarray(eta, dtype=float)), np.atleast_2d(np.asarray(nu, dtype=float))
    berth = np.broadcast_to(np.asarray(berth, dtype=float), eta.shape)
    n, k = len(eta), config.perturbations
    held = rng.uniform(-1.0, 1.0, size=(k, n, 5))
    reward = RewardConfig(action_change_weight=0.0)
    spread = np.empty(n)
    for start in range(0, n, config.batch):
        rows = slice(start, min(start + config.batch, n))
        m = rows.stop - rows.start
        # Vessel c * m + j is candidate c of state j; candidate 0 is the expert.
        controller = _HoldThenExpert(expert, held[:, rows].reshape(k * m, 5), m, config.hold)
        result = rollout(controller, np.tile(eta[rows], (k + 1, 1)), np.tile(nu[rows], (k + 1, 1)),
                         np.tile(berth[rows], (k + 1, 1)), config.horizon, record=False, reward=reward)
        returns = result.returns.reshape(k + 1, m)
        spread[rows] = returns.max(axis=0) - returns.min(axis=0)
    return spread


def episode_criticality(expert: Controller, rows: pd.DataFrame, berth: np.ndarray, rng: np.random.Generator,
                        config: CriticalityConfig = CriticalityConfig()) -> np.ndarray:
    """Criticality of every row of an episodes table (columns episode, t, x, y, psi, u, v, r):
    estimated at the first row of each `stride`-second stretch of an episode, shared by the rest."""
    stretch = rows["episode"].to_numpy(np.int64) * (1 << 32) + rows["t"].to_numpy(np.int64) // config.stride
    _, first, inverse = np.unique(stretch, return_index=True, return_inverse=True)
    chosen = rows.iloc[first]
    eta = chosen[list(POSE_COLUMNS)].to_numpy(dtype=float)
    nu = chosen[list(STATE_COLUMNS)].to_numpy(dtype=float)[:, _VELOCITIES]
    return action_spread(expert, eta, nu, berth, rng, config)[inverse]


def proximity(d_obs: np.ndarray, length: float = PROXIMITY_LENGTH) -> np.ndarray:
    """exp(-d_obs / length): 1 at the shore, small in open water (d_obs and length in m)."""
    return np.exp(-np.maximum(np.asarray(d_obs, dtype=float), 0.0) / length)


def normalise_weights(raw: np.ndarray, floor: float = DEFAULT_FLOOR, ceiling: float = DEFAULT_CEILING) -> np.ndarray:
    """Weights of mean 1 from non-negative raw values, each first clipped to [floor, ceiling]
    times the raw mean (so that every state keeps a share and none dominates); all ones if every
    raw value is 0."""
    if not 0 < floor <= 1 <= ceiling:
        raise ValueError(f"need 0 < floor <= 1 <= ceiling, got floor {floor}, ceiling {ceiling}")
    raw = np.asarray(raw, dtype=float)
    if raw.size == 0:
        return raw.copy()
    if not np.all(np.isfinite(raw)) or np.any(raw < 0):
        raise ValueError("raw weights must be finite and non-negative")
    mean = raw.mean()
    if mean <= 0:
        return np.ones_like(raw)
    clipped = np.clip(raw, floor * mean, ceiling * mean)
    return clipped / clipped.mean()
