"""The shooting solvers (Newton, Broyden, FD-Newton) and the residual formulations they drive."""

from ._base import AbstractShootingSolver
from ._broyden import Broyden
from ._fd_newton import FDNewton
from ._formulation import AbstractResidual
from ._newton import Newton
from ._residuals import BoundaryValueResidual, EventResidual, Tolerance

__all__ = [
    "AbstractResidual",
    "AbstractShootingSolver",
    "BoundaryValueResidual",
    "Broyden",
    "EventResidual",
    "FDNewton",
    "Newton",
    "Tolerance",
]
