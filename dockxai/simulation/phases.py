"""Learning phases: where episodes start and which pose they aim for (thesis Figure 3.1, 3.3).

A start region is a box in the target's frame: `along` is measured along the target heading and
`off` perpendicular to it, positive towards starboard, which at the berth is the water side.
Starts whose hull lies within `min_clearance` of the shore are drawn again.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from dockxai.simulation.harbour import BERTH, Harbour

TABLE_4_1_POSE = (700.0, 650.0, -0.384, 0.3, 0.0, 0.0)
"""The thesis' standard scenario: x, y (m), psi (rad), u, v (m/s), r (rad/s)."""


@dataclass(frozen=True)
class StartRegion:
    """Start distribution of one learning phase."""

    along: float
    """Half-length of the box along the target heading (m)."""
    off_low: float
    """Nearest offset of the box from the target towards the water side (m); may be negative."""
    off_high: float
    """Farthest offset of the box towards the water side (m)."""
    heading: tuple[float, float] = (-np.pi / 4, np.pi / 4)
    """Range of the absolute start heading psi (rad)."""
    surge: tuple[float, float] = (-0.5, 0.5)
    """Range of the start surge speed u (m/s); v = r = 0."""
    min_clearance: float = 0.0
    """Least d_obs of a start (m)."""
    target_off: float = 0.0
    """Offset of the phase's target from the berth towards the water side (m)."""
    relative_heading: bool = False
    """When true, `heading` is relative to the target heading instead of absolute."""

    def target(self, berth: tuple[float, float, float] = BERTH) -> np.ndarray:
        """The target pose (x, y, psi) this phase steers to."""
        x, y, psi = berth
        return np.array([x - np.sin(psi) * self.target_off, y + np.cos(psi) * self.target_off, psi])

    def sample(
        self, rng: np.random.Generator, n: int, *, berth: tuple[float, float, float] = BERTH,
        harbour: Harbour | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Draw n starts: (eta (n, 3), nu (n, 3), target (n, 3))."""
        harbour = harbour or Harbour()
        target = self.target(berth)
        cos_t, sin_t = np.cos(target[2]), np.sin(target[2])
        eta = np.empty((n, 3))
        missing = np.arange(n)
        for _ in range(1000):
            m = len(missing)
            along = rng.uniform(-self.along, self.along, m)
            off = rng.uniform(self.off_low, self.off_high, m)
            psi = rng.uniform(*self.heading, m) + (target[2] if self.relative_heading else 0.0)
            candidate = np.stack(
                [target[0] + cos_t * along - sin_t * off, target[1] + sin_t * along + cos_t * off, psi], axis=1
            )
            d_obs, _ = harbour.nearest_obstacle(candidate)
            good = ~harbour.on_land(candidate) & (d_obs > self.min_clearance)
            eta[missing[good]] = candidate[good]
            missing = missing[~good]
            if not len(missing):
                break
        else:
            raise RuntimeError("start region lies (almost) entirely outside the water")
        nu = np.zeros((n, 3))
        nu[:, 0] = rng.uniform(*self.surge, n)
        return eta, nu, np.tile(target, (n, 1))

    def scaled(self, fraction: float) -> StartRegion:
        """The same region shrunk towards its target by `fraction` in (0, 1] (for curricula)."""
        return replace(self, along=self.along * fraction, off_low=self.off_low * fraction,
                       off_high=self.off_high * fraction)


PHASES: dict[str, StartRegion] = {
    # Dynamic positioning: hold a pose in mid-harbour, 110 m off the berth, from within 60 m.
    "LP1": StartRegion(along=60.0, off_low=-60.0, off_high=60.0, target_off=110.0,
                       heading=(-np.pi / 4, np.pi / 4), relative_heading=True, min_clearance=10.0),
    # Berthing from near the berth: the original's LP2 box.
    "LP2": StartRegion(along=120.0, off_low=0.0, off_high=80.0),
    # Approach from afar to a point about 100 m off the berth.
    "LP3": StartRegion(along=400.0, off_low=-100.0, off_high=300.0, target_off=100.0, min_clearance=10.0),
    # Berthing from afar: the original's LP4 box, clipped to the water.
    "LP4": StartRegion(along=400.0, off_low=0.0, off_high=400.0, min_clearance=10.0),
}


def start_region(phase: str) -> StartRegion:
    """The start region of a learning phase by name (LP1..LP4)."""
    try:
        return PHASES[phase.upper()]
    except KeyError:
        raise ValueError(f"unknown phase '{phase}'; valid phases: {', '.join(PHASES)}") from None
