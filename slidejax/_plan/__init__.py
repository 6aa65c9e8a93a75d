"""Planning one goal: the initial guess, `plan`, certified landings and implicit gradients."""

from ._planner import Plan, initial_guess, plan

__all__ = ["Plan", "initial_guess", "plan"]
