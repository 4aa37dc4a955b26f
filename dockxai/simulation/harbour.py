"""Harbour geometry, hull, observation and collision, vectorized over vessels.

All positions are in the harbour frame (x north, y east, m); angles in rad, heading psi from
north towards east. Arrays carry the vessels along their first axis.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numba
import numpy as np

from dockxai import STATE_COLUMNS
from dockxai.simulation.vessel import wrap_angle

# Where each state sits in an observation row. The kernels take these as arguments: numba would
# freeze module globals into its on-disk cache, which a change of STATE_COLUMNS does not invalidate.
X_TILDE = STATE_COLUMNS.index("x_tilde")
Y_TILDE = STATE_COLUMNS.index("y_tilde")
ON_LAND = STATE_COLUMNS.index("l")
U = STATE_COLUMNS.index("u")
V = STATE_COLUMNS.index("v")
R = STATE_COLUMNS.index("r")
D_OBS = STATE_COLUMNS.index("d_obs")
PSI_TILDE_OBS = STATE_COLUMNS.index("psi_tilde_obs")
PSI_TILDE = STATE_COLUMNS.index("psi_tilde")
_COLUMNS = np.array([X_TILDE, Y_TILDE, ON_LAND, U, V, R, D_OBS, PSI_TILDE_OBS, PSI_TILDE])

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
        object.__setattr__(self, "_max_reach", float(np.linalg.norm(self.hull, axis=1).max()))  # farthest corner
        object.__setattr__(self, "_edge_start", self.water)
        object.__setattr__(self, "_edge_vector", np.roll(self.water, -1, axis=0) - self.water)

    def hull_corners(self, eta: np.ndarray) -> np.ndarray:
        """Hull corners in the harbour frame, (N, n_hull, 2) from poses eta (N, 3)."""
        return _hull_corners(np.ascontiguousarray(eta, dtype=float), self.hull)

    def on_land(self, eta: np.ndarray, corners: np.ndarray | None = None) -> np.ndarray:
        """True where any hull corner lies outside the water (or on its edge), (N,) bool.

        Water and hull are both convex, so no hull edge can cross the shore while every corner
        is inside: testing the corners is exact. `corners` may pass `hull_corners(eta)` along.
        """
        corners = self.hull_corners(eta) if corners is None else corners
        return _any_outside(corners, self._water_normal, self._water_offset)

    def nearest_obstacle(self, eta: np.ndarray, corners: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(d_obs, psi_tilde_obs) for poses eta (N, 3).

        For each shore edge, q is the point of the edge nearest to any hull corner; its bearing
        from the centre in the body frame is beta = ssa(atan2(q - p) - psi) and its clearance is
        |q - p| minus the hull's reach along beta (the distance from the centre to the hull's
        boundary in that direction). d_obs is the least clearance over the edges (m) and
        psi_tilde_obs its bearing (rad). `corners` may pass `hull_corners(eta)` along.
        """
        corners = self.hull_corners(eta) if corners is None else corners
        d_obs, bearing = np.empty(len(eta)), np.empty(len(eta))
        _nearest_obstacle(np.ascontiguousarray(eta, dtype=float), np.ascontiguousarray(corners), self._edge_start,
                          self._edge_vector, self._hull_normal, self._hull_offset, self._max_reach, d_obs, bearing)
        return d_obs, bearing

    def contains(self, points: np.ndarray) -> np.ndarray:
        """True where (N, 2) points lie strictly inside the water."""
        return (points @ self._water_normal.T < self._water_offset).all(axis=-1)


# Compiled kernels: a single vessel's step is otherwise dominated by the per-call cost of numpy's
# small-array operations.


@numba.njit(cache=True)
def _hull_corners(eta, hull):
    cos_psi, sin_psi = np.cos(eta[:, 2:3]), np.sin(eta[:, 2:3])
    corners = np.empty((eta.shape[0], hull.shape[0], 2))
    corners[:, :, 0] = eta[:, 0:1] + cos_psi * hull[:, 0] - sin_psi * hull[:, 1]
    corners[:, :, 1] = eta[:, 1:2] + sin_psi * hull[:, 0] + cos_psi * hull[:, 1]
    return corners


@numba.njit(cache=True)
def _any_outside(corners, normal, offset):
    outside = np.zeros(corners.shape[0], dtype=np.bool_)
    for i in range(corners.shape[0]):
        for h in range(corners.shape[1]):
            for e in range(normal.shape[0]):
                if corners[i, h, 0] * normal[e, 0] + corners[i, h, 1] * normal[e, 1] >= offset[e]:
                    outside[i] = True
    return outside


@numba.njit(cache=True)
def _nearest_obstacle(eta, corners, edge_start, edge_vector, hull_normal, hull_offset, max_reach, d_obs,
                      bearing_out):
    """Kernel of `Harbour.nearest_obstacle`: loops over vessels, shore edges and hull corners.

    Compiled because the same work in numpy takes some thirty array operations per step, which
    dominate a single vessel's step; the loop form reads as the definition does.
    """
    for i in range(eta.shape[0]):
        best = np.inf
        best_bearing = 0.0
        for e in range(edge_start.shape[0]):
            ex, ey = edge_vector[e, 0], edge_vector[e, 1]
            length2 = ex * ex + ey * ey
            qx, qy, nearest_gap = 0.0, 0.0, np.inf
            for h in range(corners.shape[1]):
                cx, cy = corners[i, h, 0], corners[i, h, 1]
                fraction = ((cx - edge_start[e, 0]) * ex + (cy - edge_start[e, 1]) * ey) / length2
                fraction = min(1.0, max(0.0, fraction))
                px, py = edge_start[e, 0] + fraction * ex, edge_start[e, 1] + fraction * ey
                gap = (cx - px) ** 2 + (cy - py) ** 2
                if gap < nearest_gap:
                    nearest_gap, qx, qy = gap, px, py
            dx, dy = qx - eta[i, 0], qy - eta[i, 1]
            distance = np.sqrt(dx * dx + dy * dy)
            if distance - max_reach > best + 1e-9:
                continue  # no reach of the hull brings this edge closer than the best one
            bearing = (np.arctan2(dy, dx) - eta[i, 2] + np.pi) % (2.0 * np.pi) - np.pi
            reach = np.inf
            cos_bearing, sin_bearing = np.cos(bearing), np.sin(bearing)
            for k in range(hull_normal.shape[0]):
                along = cos_bearing * hull_normal[k, 0] + sin_bearing * hull_normal[k, 1]
                if along > 1e-12:
                    reach = min(reach, hull_offset[k] / along)
            clearance = distance - reach
            if clearance < best:
                best, best_bearing = clearance, bearing
        d_obs[i] = best
        bearing_out[i] = best_bearing


def observe(
    harbour: Harbour, eta: np.ndarray, nu: np.ndarray, berth: np.ndarray, on_land: np.ndarray,
    corners: np.ndarray | None = None,
) -> np.ndarray:
    """The nine states of `dockxai.STATE_COLUMNS`, (N, 9), in that column order.

    `berth` is (N, 3) or (3,): the target pose. `[x_tilde, y_tilde] = R(psi)^T (p_berth - p)` (m,
    body frame); `l` is 1.0 where the hull touches land; u, v (m/s), r (rad/s) are the body
    velocities; d_obs (m) and psi_tilde_obs (rad) as `Harbour.nearest_obstacle`;
    `psi_tilde = ssa(psi - psi_berth)` (rad). `corners` may pass `hull_corners(eta)` along.
    """
    berth = np.ascontiguousarray(np.broadcast_to(berth, eta.shape), dtype=float)
    d_obs, psi_tilde_obs = harbour.nearest_obstacle(eta, corners)
    return _states(np.ascontiguousarray(eta, dtype=float), np.ascontiguousarray(nu, dtype=float), berth,
                   np.asarray(on_land, dtype=np.bool_), d_obs, psi_tilde_obs, _COLUMNS)


@numba.njit(cache=True)
def _states(eta, nu, berth, on_land, d_obs, psi_tilde_obs, columns):
    """Kernel of `observe`; `columns` holds the positions of x_tilde, y_tilde, l, u, v, r, d_obs,
    psi_tilde_obs, psi_tilde in a row."""
    cos_psi, sin_psi = np.cos(eta[:, 2]), np.sin(eta[:, 2])
    dx, dy = berth[:, 0] - eta[:, 0], berth[:, 1] - eta[:, 1]
    states = np.empty((eta.shape[0], columns.shape[0]))
    states[:, columns[0]] = cos_psi * dx + sin_psi * dy
    states[:, columns[1]] = cos_psi * dy - sin_psi * dx
    states[:, columns[2]] = on_land
    states[:, columns[3]] = nu[:, 0]
    states[:, columns[4]] = nu[:, 1]
    states[:, columns[5]] = nu[:, 2]
    states[:, columns[6]] = d_obs
    states[:, columns[7]] = psi_tilde_obs
    states[:, columns[8]] = wrap_angle(eta[:, 2] - berth[:, 2])
    return states
