"""The dynamics: the right-hand side of eqs. (8)-(9), the stop event and forward simulation."""

from ._simulate import SolverSettings, Trajectory, simulate

__all__ = ["SolverSettings", "Trajectory", "simulate"]
