"""Harbour geometry, hull, observation and collision, vectorized over vessels.

All positions are in the harbour frame (x north, y east, m); angles in rad, heading psi from
north towards east. Arrays carry the vessels along their first axis.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dockxai.simulation.vessel import wrap_angle

WATER = np.array(
    [(120.0, 588.0), (1242.0, 457.2), (1242.0, 504.0), (1194.0, 596.4), (120.0, 984.0)]
)
"""Corners of the water polygon (m), counter-clockwise in (x, y); edge 0 (the first two corners)
is the quay. Every edge is an obstacle."""

BERTH = (700.0, 529.5, -0.11635528346628864)
"""Default berth pose (x m, y m, psi rad): parallel to the quay, 9.05 m off it."""

HULL = np.array(
    [(-41.91, -7.7), (20.955, -7.7), (41.91, 0.0), (20.955, 7.7), (-41.91, 7.7)]
)
"""Hull pentagon corners in the body frame (x forward, y starboard; m), bow at (41.91, 0)."""


def _convex_edges(corners: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Outward unit normals and offsets (n . p = c on the edge) of a counter-clockwise polygon."""
    direction = np.roll(corners, -1, axis=0) - corners
    normal = np.stack([direction[:, 1], -direction[:, 0]], axis=1)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    return normal, (normal * corners).sum(axis=1)


@dataclass(frozen=True)
class Harbour:
    """A convex harbour basin (`water` corners, counter-clockwise) and the vessel's hull."""

    water: np.ndarray = field(default_factory=lambda: WATER.copy())
    hull: np.ndarray = field(default_factory=lambda: HULL.copy())

    def __post_init__(self) -> None:
        for name, corners in (("water", self.water), ("hull", self.hull)):
            step = np.roll(corners, -1, axis=0) - corners
            turns = step[:, 0] * np.roll(step, -1, axis=0)[:, 1] - step[:, 1] * np.roll(step, -1, axis=0)[:, 0]
            if np.any(turns <= 0):
                raise ValueError(f"the {name} polygon must be convex and counter-clockwise in (x, y)")
        water_normal, water_offset = _convex_edges(self.water)
        hull_normal, hull_offset = _convex_edges(self.hull)
        object.__setattr__(self, "_water_normal", water_normal)
        object.__setattr__(self, "_water_offset", water_offset)
        object.__setattr__(self, "_hull_normal", hull_normal)
        object.__setattr__(self, "_hull_offset", hull_offset)
        object.__setattr__(self, "_edge_start", self.water)
        object.__setattr__(self, "_edge_vector", np.roll(self.water, -1, axis=0) - self.water)

    def hull_corners(self, eta: np.ndarray) -> np.ndarray:
        """Hull corners in the harbour frame, (N, n_hull, 2) from poses eta (N, 3)."""
        cos_psi, sin_psi = np.cos(eta[:, 2])[:, None], np.sin(eta[:, 2])[:, None]
        bx, by = self.hull[:, 0], self.hull[:, 1]
        x = eta[:, 0:1] + cos_psi * bx - sin_psi * by
        y = eta[:, 1:2] + sin_psi * bx + cos_psi * by
        return np.stack([x, y], axis=-1)

    def on_land(self, eta: np.ndarray, corners: np.ndarray | None = None) -> np.ndarray:
        """True where any hull corner lies outside the water (or on its edge), (N,) bool.

        Water and hull are both convex, so no hull edge can cross the shore while every corner
        is inside: testing the corners is exact. `corners` may pass `hull_corners(eta)` along.
        """
        corners = self.hull_corners(eta) if corners is None else corners
        outside = corners @ self._water_normal.T >= self._water_offset  # (N, n_hull, n_edges)
        return outside.reshape(len(corners), -1).any(axis=1)

    def hull_reach(self, bearing: np.ndarray) -> np.ndarray:
        """Distance from the hull centre to its boundary along a body-frame bearing (m)."""
        direction = np.stack([np.cos(bearing), np.sin(bearing)], axis=-1)
        along = direction @ self._hull_normal.T  # (..., n_hull_edges)
        with np.errstate(divide="ignore"):
            reach = np.where(along > 1e-12, self._hull_offset / np.where(along > 1e-12, along, 1.0), np.inf)
        return reach.min(axis=-1)

    def nearest_obstacle(self, eta: np.ndarray, corners: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(d_obs, psi_tilde_obs) for poses eta (N, 3).

        For each shore edge, q is the point of the edge nearest to any hull corner; its bearing
        from the centre in the body frame is beta = ssa(atan2(q - p) - psi) and its clearance is
        |q - p| minus the hull's reach along beta. d_obs is the least clearance over the edges
        (m) and psi_tilde_obs its bearing (rad). `corners` may pass `hull_corners(eta)` along.
        """
        corners = self.hull_corners(eta) if corners is None else corners  # (N, H, 2)
        relative = corners[:, :, None, :] - self._edge_start  # (N, H, E, 2)
        edge = self._edge_vector
        fraction = np.clip((relative * edge).sum(-1) / (edge * edge).sum(-1), 0.0, 1.0)
        nearest = self._edge_start + fraction[..., None] * edge  # (N, H, E, 2)
        gap = ((corners[:, :, None, :] - nearest) ** 2).sum(-1)  # (N, H, E)
        best_corner = gap.argmin(axis=1)  # (N, E)
        vessels = np.arange(len(eta))[:, None]
        edges = np.arange(len(edge))[None, :]
        q = nearest[vessels, best_corner, edges]  # (N, E, 2)
        offset = q - eta[:, None, :2]
        bearing = wrap_angle(np.arctan2(offset[..., 1], offset[..., 0]) - eta[:, 2:3])
        clearance = np.hypot(offset[..., 0], offset[..., 1]) - self.hull_reach(bearing)
        nearest_edge = clearance.argmin(axis=1)
        rows = np.arange(len(eta))
        return clearance[rows, nearest_edge], bearing[rows, nearest_edge]

    def contains(self, points: np.ndarray) -> np.ndarray:
        """True where (N, 2) points lie strictly inside the water."""
        return (points @ self._water_normal.T < self._water_offset).all(axis=-1)


def observe(
    harbour: Harbour, eta: np.ndarray, nu: np.ndarray, berth: np.ndarray, on_land: np.ndarray,
    corners: np.ndarray | None = None,
) -> np.ndarray:
    """The nine states `x_tilde, y_tilde, l, u, v, r, d_obs, psi_tilde_obs, psi_tilde`, (N, 9).

    `berth` is (N, 3) or (3,): the target pose. `[x_tilde, y_tilde] = R(psi)^T (p_berth - p)` (m,
    body frame); `l` is 1.0 where the hull touches land; u, v (m/s), r (rad/s) are the body
    velocities; d_obs (m) and psi_tilde_obs (rad) as `Harbour.nearest_obstacle`;
    `psi_tilde = ssa(psi - psi_berth)` (rad). `corners` may pass `hull_corners(eta)` along.
    """
    berth = np.broadcast_to(berth, eta.shape)
    cos_psi, sin_psi = np.cos(eta[:, 2]), np.sin(eta[:, 2])
    dx, dy = berth[:, 0] - eta[:, 0], berth[:, 1] - eta[:, 1]
    states = np.empty((len(eta), 9))
    states[:, 0] = cos_psi * dx + sin_psi * dy
    states[:, 1] = cos_psi * dy - sin_psi * dx
    states[:, 2] = on_land
    states[:, 3:6] = nu
    states[:, 6], states[:, 7] = harbour.nearest_obstacle(eta, corners)
    states[:, 8] = wrap_angle(eta[:, 2] - berth[:, 2])
    return states
