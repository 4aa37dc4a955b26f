"""The docking simulator: vessel dynamics, harbour geometry, learning phases, gymnasium faces.

The gymnasium environment is registered as `dockxai.ENV_ID` by `import dockxai`.
"""

from dockxai import ENV_ID
from dockxai.simulation.core import DockingCore, DockingCriterion, RewardConfig, StepResult
from dockxai.simulation.env import DockingEnv, DockingVectorEnv
from dockxai.simulation.harbour import BERTH, Harbour, observe
from dockxai.simulation.phases import PHASES, TABLE_4_1_POSE, StartRegion, start_region

__all__ = [
    "BERTH", "ENV_ID", "PHASES", "TABLE_4_1_POSE", "DockingCore", "DockingCriterion", "DockingEnv",
    "DockingVectorEnv", "Harbour", "RewardConfig", "StartRegion", "StepResult", "observe", "start_region",
]
