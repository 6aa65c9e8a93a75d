"""Research tools: identification, trajectory fits, identifiability, robust plans, sensitivity,
gradients over batches of plans."""

from ._batch_gradients import VelocitySensitivities, converged_only, velocity_sensitivities
from ._identifiability import Identifiability
from ._identify import IdentifyResult, identify
from ._robust import RobustPlan, plan_robust
from ._sensitivity import Sensitivity, sensitivity

__all__ = [
    "Identifiability",
    "IdentifyResult",
    "RobustPlan",
    "Sensitivity",
    "VelocitySensitivities",
    "converged_only",
    "identify",
    "plan_robust",
    "sensitivity",
    "velocity_sensitivities",
]
