"""Strikes: where and how hard to hit the body for a planned velocity, or the nearest feasible one."""

from ._strike import Strike, StrikeStatus, strike_boundary, strike_for_velocity, strike_velocity
from ._strike_plan import StrikePlan, plan_strike

__all__ = [
    "Strike",
    "StrikePlan",
    "StrikeStatus",
    "plan_strike",
    "strike_boundary",
    "strike_for_velocity",
    "strike_velocity",
]
