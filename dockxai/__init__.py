"""dockxai: explain a deep-RL ship-docking agent with interpretable regression trees."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("dockxai")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"

STATE_COLUMNS = ("x_tilde", "y_tilde", "l", "u", "v", "r", "d_obs", "psi_tilde_obs", "psi_tilde")
"""The nine observed states, in the order the agent and the trees read them (raw units)."""

ACTION_COLUMNS = ("f1", "f2", "f3", "a1", "a2")
"""The five actions, normalized to [-1, 1]."""

POSE_COLUMNS = ("x", "y", "psi")
"""Pose in the harbour frame: x north (m), y east (m), psi heading from north towards east (rad)."""
