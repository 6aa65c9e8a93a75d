"""slidejax: plan the initial velocities that slide a flat object to a goal pose.

Follows Li & Payandeh, "Planning Velocities of Free Sliding Objects for Dynamic
Manipulation". Planning needs float64, so importing slidejax turns on `jax_enable_x64`.
"""

import jax as _jax

_jax.config.update("jax_enable_x64", True)

from ._batch import plan_batch as plan_batch  # noqa: E402
from ._batch import stack_bodies as stack_bodies  # noqa: E402
from ._body import Body as Body  # noqa: E402
from ._dynamics import SolverSettings as SolverSettings  # noqa: E402
from ._dynamics import Trajectory as Trajectory  # noqa: E402
from ._dynamics import simulate as simulate  # noqa: E402
from ._friction import AbstractFriction as AbstractFriction  # noqa: E402
from ._friction import CentredRule as CentredRule  # noqa: E402
from ._friction import EdgeIntegrals as EdgeIntegrals  # noqa: E402
from ._friction import GaussQuadrature as GaussQuadrature  # noqa: E402
from ._friction import PointSupports as PointSupports  # noqa: E402
from ._friction import friction as friction  # noqa: E402
from ._identify import IdentifyResult as IdentifyResult  # noqa: E402
from ._identify import identify as identify  # noqa: E402
from ._io import ResultWriter as ResultWriter  # noqa: E402
from ._io import load_body as load_body  # noqa: E402
from ._io import read_goals as read_goals  # noqa: E402
from ._planner import Plan as Plan  # noqa: E402
from ._planner import initial_guess as initial_guess  # noqa: E402
from ._planner import plan as plan  # noqa: E402
from ._residuals import BoundaryValueResidual as BoundaryValueResidual  # noqa: E402
from ._residuals import EventResidual as EventResidual  # noqa: E402
from ._residuals import Tolerance as Tolerance  # noqa: E402
from ._robust import RobustPlan as RobustPlan  # noqa: E402
from ._robust import plan_robust as plan_robust  # noqa: E402
from ._sensitivity import Sensitivity as Sensitivity  # noqa: E402
from ._sensitivity import sensitivity as sensitivity  # noqa: E402
from ._solvers import Broyden as Broyden  # noqa: E402
from ._solvers import FDNewton as FDNewton  # noqa: E402
from ._solvers import Newton as Newton  # noqa: E402
from ._status import PlanStatus as PlanStatus  # noqa: E402
from ._status import SimulationStatus as SimulationStatus  # noqa: E402
from ._strike import Strike as Strike  # noqa: E402
from ._strike import StrikeStatus as StrikeStatus  # noqa: E402
from ._strike import strike_boundary as strike_boundary  # noqa: E402
from ._strike import strike_for_velocity as strike_for_velocity  # noqa: E402
from ._strike import strike_velocity as strike_velocity  # noqa: E402
from ._strike_plan import StrikePlan as StrikePlan  # noqa: E402
from ._strike_plan import plan_strike as plan_strike  # noqa: E402

__version__ = "0.1.0"
