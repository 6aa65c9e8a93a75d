"""Result codes: integers inside traced code, readable messages at the edge.

Codes travel as int arrays (they batch under `vmap` and go into CSV files); each enum
member carries a message that says what happened and what to try.
"""

from __future__ import annotations

import enum

import numpy as np


class _Coded(enum.IntEnum):
    @property
    def message(self) -> str:
        return self._messages()[self]

    @classmethod
    def _messages(cls) -> dict:  # pragma: no cover - overridden
        raise NotImplementedError

    @classmethod
    def describe(cls, code) -> str | list[str]:
        """Message for a code, or a list of messages for an array of codes."""
        arr = np.asarray(code)
        if arr.ndim == 0:
            return cls(int(arr)).message
        return [cls(int(c)).message for c in arr.reshape(-1)]


class SimulationStatus(_Coded):
    STOPPED = 0
    MAX_STEPS = 1
    NONFINITE = 2
    NOT_STOPPED = 3
    LIFTS = 4

    @classmethod
    def _messages(cls):
        return {
            cls.STOPPED: "stopped: the speed fell below the stop threshold",
            cls.MAX_STEPS: "the ODE solver reached max_steps before the body stopped; raise max_steps",
            cls.NONFINITE: "the state became NaN or inf; check the body parameters and velocity",
            cls.NOT_STOPPED: "the body had not stopped by the end time t_max; raise t_max",
            cls.LIFTS: "the tilted contact pressure reached zero at an edge (com_height): the body would "
            "tip or hop there, which the model leaves out; the slide ends where the edge lifts",
        }


class PlanStatus(_Coded):
    CONVERGED = 0
    MAX_ITERATIONS = 1
    SIMULATION_FAILED = 2
    NONFINITE = 3
    SINGULAR = 4
    NOT_LANDED = 5
    UNCERTIFIED = 6

    @classmethod
    def _messages(cls):
        return {
            cls.CONVERGED: "converged: the plan lands on the goal within tolerance",
            cls.MAX_ITERATIONS: "not converged: hit max_iterations; raise it or give a better guess",
            cls.SIMULATION_FAILED: "not converged: a simulation did not stop cleanly; raise max_steps "
            "(or, with com_height, an edge lifted: the body would tip; slow the slide or lower com_height)",
            cls.NONFINITE: "not converged: the iterate became NaN or inf; give a better guess",
            cls.SINGULAR: "not converged: the Jacobian is singular here; try another guess or method",
            cls.NOT_LANDED: "not converged: re-simulating the answer missed the goal; tighten tolerances",
            cls.UNCERTIFIED: "not converged: an accurate re-simulation could not certify the landing within "
            "the tolerance, its error estimate included; loosen tol or give a better guess",
        }
