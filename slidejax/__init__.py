"""slidejax: plan the initial velocities that slide a flat object to a goal pose.

Follows Li & Payandeh, "Planning Velocities of Free Sliding Objects for Dynamic
Manipulation". Planning needs float64, so importing slidejax turns on `jax_enable_x64`.

Public names are loaded on first use (PEP 562), so `import slidejax` costs only jax and the
command line loads only the modules a command needs. Type checkers and IDEs read the same
names from the explicit imports under `TYPE_CHECKING`.
"""

import importlib as _importlib
import os as _os
import sys as _sys
from typing import TYPE_CHECKING

# equinox's runtime checks compile to host callbacks unless they give NaN, and an executable
# with callbacks cannot be kept on disk. equinox reads its public switch `EQX_ON_ERROR` once,
# when imported: unless the user chose a mode (or imported equinox first), slidejax picks
# "nan", so that a failed check reads as a non-finite result, reported per goal.
if "equinox" not in _sys.modules:
    _os.environ.setdefault("EQX_ON_ERROR", "nan")

import jax as _jax  # noqa: E402

_jax.config.update("jax_enable_x64", True)

if TYPE_CHECKING:  # the same names, for type checkers and IDEs (`X as X` marks a re-export)
    from ._batch import plan_batch as plan_batch
    from ._batch import stack_bodies as stack_bodies
    from ._body import Body as Body
    from ._cli import ResultWriter as ResultWriter
    from ._cli._io import load_body as load_body
    from ._cli._io import read_goals as read_goals
    from ._dynamics import SolverSettings as SolverSettings
    from ._dynamics import Trajectory as Trajectory
    from ._dynamics import simulate as simulate
    from ._friction import AbstractFriction as AbstractFriction
    from ._friction import CentredRule as CentredRule
    from ._friction import EdgeIntegrals as EdgeIntegrals
    from ._friction import GaussQuadrature as GaussQuadrature
    from ._friction import LimitSurface as LimitSurface
    from ._friction import PointSupports as PointSupports
    from ._friction import friction as friction
    from ._plan import Plan as Plan
    from ._plan import initial_guess as initial_guess
    from ._plan import plan as plan
    from ._research import Identifiability as Identifiability
    from ._research import IdentifyResult as IdentifyResult
    from ._research import RobustPlan as RobustPlan
    from ._research import Sensitivity as Sensitivity
    from ._research import VelocitySensitivities as VelocitySensitivities
    from ._research import converged_only as converged_only
    from ._research import identify as identify
    from ._research import plan_robust as plan_robust
    from ._research import sensitivity as sensitivity
    from ._research import velocity_sensitivities as velocity_sensitivities
    from ._solver import AbstractResidual as AbstractResidual
    from ._solver import AbstractShootingSolver as AbstractShootingSolver
    from ._solver import BoundaryValueResidual as BoundaryValueResidual
    from ._solver import Broyden as Broyden
    from ._solver import EventResidual as EventResidual
    from ._solver import FDNewton as FDNewton
    from ._solver import Newton as Newton
    from ._solver import Tolerance as Tolerance
    from ._status import PlanStatus as PlanStatus
    from ._status import SimulationStatus as SimulationStatus
    from ._strike import Strike as Strike
    from ._strike import StrikePlan as StrikePlan
    from ._strike import StrikeStatus as StrikeStatus
    from ._strike import plan_strike as plan_strike
    from ._strike import strike_boundary as strike_boundary
    from ._strike import strike_for_velocity as strike_for_velocity
    from ._strike import strike_velocity as strike_velocity

# public name -> the module that defines it (loaded on first use)
_EXPORTS = {
    **dict.fromkeys(["plan_batch", "stack_bodies"], "_batch"),
    "Body": "_body",
    **dict.fromkeys(["ResultWriter"], "_cli._writer"),
    **dict.fromkeys(["load_body", "read_goals"], "_cli._io"),
    **dict.fromkeys(["SolverSettings", "Trajectory", "simulate"], "_dynamics"),
    **dict.fromkeys(
        ["AbstractFriction", "CentredRule", "EdgeIntegrals", "GaussQuadrature", "LimitSurface"]
        + ["PointSupports", "friction"],
        "_friction",
    ),
    **dict.fromkeys(["Plan", "initial_guess", "plan"], "_plan"),
    **dict.fromkeys(
        ["Identifiability", "IdentifyResult", "RobustPlan", "Sensitivity", "identify"]
        + ["plan_robust", "sensitivity", "VelocitySensitivities", "converged_only", "velocity_sensitivities"],
        "_research",
    ),
    **dict.fromkeys(
        ["AbstractResidual", "AbstractShootingSolver", "BoundaryValueResidual", "Broyden", "EventResidual"]
        + ["FDNewton", "Newton", "Tolerance"],
        "_solver",
    ),
    **dict.fromkeys(["PlanStatus", "SimulationStatus"], "_status"),
    **dict.fromkeys(
        ["Strike", "StrikePlan", "StrikeStatus", "plan_strike", "strike_boundary"]
        + ["strike_for_velocity", "strike_velocity"],
        "_strike",
    ),
}
__all__ = sorted(_EXPORTS)  # pyright: ignore[reportUnsupportedDunderAll]  (the imports above tell it)
__version__ = "0.1.0"


def __getattr__(name):
    if name in _EXPORTS:
        value = getattr(_importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
        globals()[name] = value  # later look-ups skip this function
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_EXPORTS))
