"""Distillation of the agent into trees by dataset aggregation (DAgger) with VIPER-style weights.

`dagger` runs the loop over any expert, learner and environment; `DockingEnvironment` is the
docking simulator; `criticality` estimates how much the action at a state matters.
"""

from dockxai.distillation.criticality import CriticalityConfig, action_spread, normalise_weights, proximity
from dockxai.distillation.dagger import (
    DaggerConfig,
    DaggerProgress,
    DaggerResult,
    DaggerState,
    Learner,
    MixturePolicy,
    ModelController,
    dagger,
    select_iteration,
    sklearn_learner,
)
from dockxai.distillation.docking import DockingEnvironment

__all__ = [
    "CriticalityConfig", "DaggerConfig", "DaggerProgress", "DaggerResult", "DaggerState", "DockingEnvironment", "Learner",
    "MixturePolicy", "ModelController", "action_spread", "dagger", "normalise_weights", "proximity",
    "select_iteration", "sklearn_learner",
]
