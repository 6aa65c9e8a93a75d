"""How goals are planned: the options of `plan` and `plan_batch` that shape the compiled code,
as one named, immutable object."""

from __future__ import annotations

import equinox as eqx
import jax
import numpy as np

from .._dynamics._simulate import SolverSettings
from .._solver._base import AbstractShootingSolver
from .._solver._residuals import Tolerance


class PlanConfig(eqx.Module):
    """The root finder and its problem: `method` (a solver object), `formulation` ("event"
    or "tpbv"), `tol`, `max_iterations`, the ODE `settings` of its simulations, and the
    `check_settings` of the certifying one (None: `_certify.settings_for(tol)`).

    A pytree whose leaves are Python numbers, strings and solver objects: it passes whole
    into `filter_jit` as static configuration, and `key` names it in the keys of compiled
    executables (`_aot`).
    """

    method: AbstractShootingSolver
    formulation: str
    tol: Tolerance
    max_iterations: int
    settings: SolverSettings
    check_settings: SolverSettings | None = None

    def key(self) -> tuple:
        """What identifies the compiled code: the repr, and the values of any array leaves
        (a `Tolerance` of arrays), which the repr shows only by shape."""
        arrays = [np.asarray(x).tolist() for x in jax.tree.leaves(self) if eqx.is_array(x)]
        return (repr(self), arrays)
