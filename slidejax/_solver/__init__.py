"""The shooting solvers (Newton, Broyden, FD-Newton) and the residual formulations they drive."""

from ._residuals import BoundaryValueResidual, EventResidual, Tolerance
from ._solvers import Broyden, FDNewton, Newton

__all__ = ["BoundaryValueResidual", "Broyden", "EventResidual", "FDNewton", "Newton", "Tolerance"]
