"""slidejax: plan the initial velocities that slide a flat object to a goal pose.

Follows Li & Payandeh, "Planning Velocities of Free Sliding Objects for Dynamic
Manipulation". Planning needs float64, so importing slidejax turns on `jax_enable_x64`.

Public names are loaded on first use (PEP 562): `import slidejax` costs only jax, and the
command line loads only the modules a command needs.
"""

import importlib as _importlib

import jax as _jax

_jax.config.update("jax_enable_x64", True)

# public name -> private module that defines it
_EXPORTS = {
    "plan_batch": "_batch",
    "stack_bodies": "_batch",
    "Body": "_body",
    "SolverSettings": "_dynamics",
    "Trajectory": "_dynamics",
    "simulate": "_dynamics",
    "AbstractFriction": "_friction",
    "CentredRule": "_friction",
    "EdgeIntegrals": "_friction",
    "GaussQuadrature": "_friction",
    "LimitSurface": "_friction",
    "PointSupports": "_friction",
    "friction": "_friction",
    "Identifiability": "_identifiability",
    "IdentifyResult": "_identify",
    "identify": "_identify",
    "ResultWriter": "_writer",
    "load_body": "_io",
    "read_goals": "_io",
    "Plan": "_planner",
    "initial_guess": "_planner",
    "plan": "_planner",
    "BoundaryValueResidual": "_residuals",
    "EventResidual": "_residuals",
    "Tolerance": "_residuals",
    "RobustPlan": "_robust",
    "plan_robust": "_robust",
    "Sensitivity": "_sensitivity",
    "sensitivity": "_sensitivity",
    "Broyden": "_solvers",
    "FDNewton": "_solvers",
    "Newton": "_solvers",
    "PlanStatus": "_status",
    "SimulationStatus": "_status",
    "Strike": "_strike",
    "StrikeStatus": "_strike",
    "strike_boundary": "_strike",
    "strike_for_velocity": "_strike",
    "strike_velocity": "_strike",
    "StrikePlan": "_strike_plan",
    "plan_strike": "_strike_plan",
}
__all__ = sorted(_EXPORTS)
__version__ = "0.1.0"


def __getattr__(name):
    if name in _EXPORTS:
        value = getattr(_importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
        globals()[name] = value  # later look-ups skip this function
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_EXPORTS))
