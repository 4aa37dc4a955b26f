"""The docking simulator: vessel dynamics, harbour geometry, learning phases, gymnasium faces."""

import gymnasium as gym

from dockxai.simulation.core import DockingCore, DockingCriterion, RewardConfig, StepResult
from dockxai.simulation.env import DockingEnv, DockingVectorEnv
from dockxai.simulation.harbour import BERTH, Harbour, observe
from dockxai.simulation.phases import PHASES, TABLE_4_1_POSE, StartRegion, start_region

ENV_ID = "dockxai/Docking-v0"

if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point="dockxai.simulation.env:DockingEnv")

__all__ = [
    "BERTH", "ENV_ID", "PHASES", "TABLE_4_1_POSE", "DockingCore", "DockingCriterion", "DockingEnv",
    "DockingVectorEnv", "Harbour", "RewardConfig", "StartRegion", "StepResult", "observe", "start_region",
]
