"""Vessel dynamics: Fossen's 76.2 m, 6000 t supply vessel in 3 degrees of freedom.

Frames: the harbour (NED) frame has x north and y east (m), heading psi from north towards
east (rad). The body frame has x forward and y to starboard; body velocities nu = (u, v, r)
are surge (m/s), sway (m/s) and yaw rate (rad/s). Forces are in N, moments in N m.

The functions are numpy code compiled by numba: a single vessel's step is dominated by the
per-call cost of numpy's small-array operations, which compilation removes.
"""

from __future__ import annotations

import numba
import numpy as np

MASS = 1000.0 * np.array(
    [
        [6767.7822, 0.0, 0.0],
        [0.0, 11346.8706, -34032.68784],
        [0.0, -34032.68784, 4454604.381096],
    ]
)
"""Rigid-body plus added mass matrix M (kg, kg m, kg m^2)."""

DAMPING = 1000.0 * np.array(
    [
        [77.0702774, 0.0, 0.0],
        [0.0, 254.676364, -2034.13865],
        [0.0, -672.578102, 385003.391],
    ]
)
"""Linear damping matrix D (N s/m, N s, N m s)."""

MASS_INVERSE = np.linalg.inv(MASS)

THRUSTER_X = np.array([-35.0, -35.0, 35.0])
"""Longitudinal arm of thrusters 1, 2 (aft azimuths) and 3 (bow tunnel) in the body frame (m)."""
THRUSTER_Y = np.array([7.0, -7.0, 0.0])
"""Lateral arm of the thrusters in the body frame (m)."""
TUNNEL_ANGLE = np.pi / 2
"""The bow tunnel thruster is an azimuth fixed across the hull (rad)."""

THRUST_SCALE = np.array([85.0, 85.0, 50.0, np.pi / 2, np.pi / 2])
THRUST_OFFSET = np.array([15.0, 15.0, 0.0, 0.0, 0.0])
ACTION_LOW = np.array([-70.0, -70.0, -50.0, -np.pi / 2, -np.pi / 2])
"""Least physical action: f1, f2, f3 in kN, a1, a2 in rad."""
ACTION_HIGH = np.array([100.0, 100.0, 50.0, np.pi / 2, np.pi / 2])
"""Greatest physical action: f1, f2, f3 in kN, a1, a2 in rad."""

TIME_STEP = 1.0
"""Integration step h (s); the action is held over the step."""


@numba.njit(cache=True)
def physical_actions(normalized: np.ndarray) -> np.ndarray:
    """Map normalized actions in [-1, 1] to (f1, f2, f3) in kN and (a1, a2) in rad, clipped."""
    return np.clip(normalized * THRUST_SCALE + THRUST_OFFSET, ACTION_LOW, ACTION_HIGH)


@numba.njit(cache=True)
def normalized_actions(physical: np.ndarray) -> np.ndarray:
    """Inverse of `physical_actions`: kN and rad back to [-1, 1]."""
    return np.clip((physical - THRUST_OFFSET) / THRUST_SCALE, -1.0, 1.0)


@numba.njit(cache=True)
def generalized_forces(physical: np.ndarray) -> np.ndarray:
    """Thruster forces tau = (X, Y, N) in the body frame (N, N, N m) from (N, 5) physical actions."""
    thrust = physical[:, :3] * 1000.0  # kN to N
    cos_angle, sin_angle = np.cos(physical[:, 3:5]), np.sin(physical[:, 3:5])
    fx = thrust[:, :2] * cos_angle
    fy = thrust[:, :2] * sin_angle
    tunnel = thrust[:, 2] * np.sin(TUNNEL_ANGLE)  # an azimuth fixed at pi/2 pushes only sideways
    tau = np.empty((len(physical), 3))
    tau[:, 0] = fx[:, 0] + fx[:, 1]
    tau[:, 1] = fy[:, 0] + fy[:, 1] + tunnel
    tau[:, 2] = fy @ THRUSTER_X[:2] - fx @ THRUSTER_Y[:2] + THRUSTER_X[2] * tunnel
    return tau


@numba.njit(cache=True)
def wrap_angle(angle: np.ndarray) -> np.ndarray:
    """Smallest signed angle: wrap to [-pi, pi) (rad)."""
    return (angle + np.pi) % (2.0 * np.pi) - np.pi


@numba.njit(cache=True)
def euler_step(eta: np.ndarray, nu: np.ndarray, tau: np.ndarray, dt: float = TIME_STEP):
    """One forward-Euler step of the linear model for (N, 3) arrays.

    `nu' = nu + dt inv(M) (tau - D nu)` and `eta' = eta + dt R(psi) nu`, both from the old nu,
    as the original simulator does. Returns the new (eta, nu); psi is wrapped to [-pi, pi).
    """
    acceleration = (tau - nu @ DAMPING.T) @ MASS_INVERSE.T
    cos_psi, sin_psi = np.cos(eta[:, 2]), np.sin(eta[:, 2])
    u, v, r = nu[:, 0], nu[:, 1], nu[:, 2]
    eta_new = np.empty_like(eta)
    eta_new[:, 0] = eta[:, 0] + dt * (cos_psi * u - sin_psi * v)
    eta_new[:, 1] = eta[:, 1] + dt * (sin_psi * u + cos_psi * v)
    eta_new[:, 2] = wrap_angle(eta[:, 2] + dt * r)
    return eta_new, nu + dt * acceleration
