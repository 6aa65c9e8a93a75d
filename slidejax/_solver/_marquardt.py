"""Levenberg-Marquardt on a residual vector, one trial evaluation per iteration.

The one implementation behind `identify` and `plan_robust` (a numpy host loop around their
compiled evaluation, so the refinement compiles nothing of its own) and `plan_strike` (a
`lax.while_loop`, vmapped over the search's starts in lock-step). Not `optx.LevenbergMarquardt`:
it would compile the fits' simulation a second time, it damps with the identity, caps no
single parameter's step, and cannot be told that a trial's simulation failed.

The caller evaluates `state.trial` (residual r, Jacobian J, whether the evaluation is
usable) and hands it to `update`, which keeps it when it lowers |r|^2 and proposes the next
trial: (J^T J + lam D) d = -J^T r, D = diag(J^T J) (Marquardt's scaling, so that the damping
is invariant to the units of each parameter); lam shrinks on success and grows on failure.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from .._frames import array_namespace


def _solve(xp, a, b):
    if xp is jnp:
        return jnp.linalg.solve(a, b)
    try:
        return np.linalg.solve(a, b)
    except np.linalg.LinAlgError:
        return np.full_like(b, np.nan)


class MarquardtState(eqx.Module):
    """The best point so far (`y`, its `r`, `jac` and `cost` = |r|^2, inf before any), the
    `damping`, the `step` to the next trial, whether the last trial was `accepted`, and
    whether the search has `converged`."""

    y: Float[Array, " n"]
    r: Float[Array, " m"]
    jac: Float[Array, "m n"]
    cost: Float[Array, ""]
    damping: Float[Array, ""]
    step: Float[Array, " n"]
    accepted: Bool[Array, ""]
    converged: Bool[Array, ""]

    @property
    def trial(self):
        """The next point to evaluate."""
        return self.y + self.step


class Marquardt(eqx.Module):
    """Levenberg-Marquardt steps (module docstring).

    **Fields:** `max_step`, a cap on each |step component| (scalar or one per parameter), a
    trust region in parameter space: it keeps a far start from jumping where a linear model
    means nothing; `xtol`: converged after an accepted step of at most `xtol` (1 + max |y|),
    or when a rejection leaves the next step that small; `ftol`: converged when an accepted
    step lowers the cost by at most `ftol` of it; `min_cost`: stop at or below this cost;
    `max_damping`: stop when the damping exceeds it.
    """

    max_step: float | Array | np.ndarray = np.inf
    xtol: float = 1e-10
    ftol: float = 1e-14
    min_cost: float = 0.0
    max_damping: float = 1e12

    def init(self, y, m: int) -> MarquardtState:
        """Before any evaluation: the first trial is `y` itself (`m` residuals)."""
        xp = array_namespace(y)
        y = xp.asarray(y, dtype=float)
        n, no = y.shape[0], xp.asarray(False)
        inf, lam = xp.asarray(np.inf), xp.asarray(1e-3)
        return MarquardtState(y, xp.zeros(m), xp.zeros((m, n)), inf, lam, xp.zeros(n), no, no)

    def update(self, state: MarquardtState, r, ok, jac) -> MarquardtState:
        """Take the evaluation (r, ok, J) of `state.trial`: keep it if it lowers the cost, and
        propose the next step."""
        xp = array_namespace(state.y, r, jac)
        with np.errstate(all="ignore"):  # as quiet as jax about a failed evaluation
            return self._update(xp, state, r, xp.asarray(ok), jac)

    def _update(self, xp, state, r, ok, jac):
        cost = r @ r
        fresh = xp.isinf(state.cost)  # the trial was the start point, not a step
        accept = ok & xp.isfinite(cost) & xp.all(xp.isfinite(jac)) & (cost < state.cost)
        small = xp.max(xp.abs(state.step)) <= self.xtol * (1.0 + xp.max(xp.abs(state.y)))
        flat = state.cost - cost <= self.ftol * state.cost + 1e-300
        done = ~fresh & (small | flat)
        y, r, jac, cost = (
            xp.where(accept, new, old)
            for new, old in ((state.trial, state.y), (r, state.r), (jac, state.jac), (cost, state.cost))
        )
        lam = state.damping
        lam = xp.where(fresh, lam, xp.where(accept, xp.maximum(lam / 3.0, 1e-12), lam * 4.0))
        a = jac.T @ jac
        diag = xp.diag(a)
        scale = xp.maximum(diag, 1e-12 * xp.maximum(xp.max(diag), 1e-300))
        step = _solve(xp, a + lam * xp.diag(scale), -(jac.T @ r))
        step = xp.where(xp.all(xp.isfinite(step)), step, 0.0)
        step = step * xp.minimum(1.0, xp.min(self.max_step / xp.maximum(xp.abs(step), 1e-300)))
        # a rejection that leaves nothing to try (a failed start, a step damped to nothing)
        stuck = xp.max(xp.abs(step)) <= self.xtol * (1.0 + xp.max(xp.abs(y)))
        converged = xp.where(accept, done, stuck)
        return MarquardtState(y, r, jac, cost, lam, step, accept, converged)

    def stop(self, state: MarquardtState) -> Bool[Array, ""]:
        return state.converged | (state.cost <= self.min_cost) | (state.damping > self.max_damping)
