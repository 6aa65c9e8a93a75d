"""Research tools: identification, trajectory fits, identifiability, robust plans, sensitivity."""

from ._identifiability import Identifiability
from ._identify import IdentifyResult, identify
from ._robust import RobustPlan, plan_robust
from ._sensitivity import Sensitivity, sensitivity

__all__ = [
    "Identifiability",
    "IdentifyResult",
    "RobustPlan",
    "Sensitivity",
    "identify",
    "plan_robust",
    "sensitivity",
]
