"""Shooting root finders: exact-Jacobian Newton, Broyden (paper Alg. 2), FD Newton (Alg. 1).

All three are `optimistix.AbstractRootFinder`s, so they run through `optx.root_find`
beside `optx.Newton` and `optx.Chord`. They expect `fn(s, args) -> (residual, ok)` where
the residual is already divided by its tolerance (see `_residuals.py`) and `ok` says the
simulation behind it ended cleanly.

Every iteration evaluates the residual at exactly one trial point, so the cost per
iteration is fixed (good under `vmap`, where a batch runs in lock-step):
- `Newton`: residual and exact Jacobian there (1 + n initial-value problems, the Jacobian
  by n forward-mode JVP columns through the diffrax solve);
- `FDNewton`: residual and a forward-difference Jacobian there (1 + n, eqs. 22-28);
- `Broyden`: residual only (1), the Jacobian updated by eq. (34).
Globalisation is backtracking across iterations: a trial that does not decrease the
residual norm enough (or whose simulation failed) is rejected and the next trial takes half
the step along the direction from the current point. `line_search=False` accepts every
finite trial, as the paper's algorithms do. A singular Jacobian, a non-finite iterate or a
step length below `min_step` (no decrease found: a stall) stops the solver, and `terminate`
then returns an optimistix failure (`singular`, `nonfinite`, `nonlinear_divergence`), so
that `throw=True` raises and `sol.result` tells. `Newton` and `FDNewton` spend their first
step evaluating the starting point (their `init` evaluates nothing): the residual and
Jacobian evaluation is then compiled once, not twice.
"""

from __future__ import annotations

from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import optimistix as optx
from jaxtyping import Array, Bool, Float, Int

from ._status import PlanStatus


class ShootingState(eqx.Module):
    f: Float[Array, " n"]  # scaled residual at the current iterate
    ok: Bool[Array, ""]
    jac: Float[Array, "n n"]  # exact, finite-difference or Broyden Jacobian
    step_length: Float[Array, ""]
    ode_solves: Int[Array, ""]
    code: Int[Array, ""]  # PlanStatus, final once `done`
    done: Bool[Array, ""]
    count: Int[Array, ""]  # iterations taken
    history: Float[Array, " k"]  # max |scaled residual| after each iteration (NaN: unused)
    iterates: Float[Array, "k n"]  # the accepted iterate after each iteration


def _norm(f):
    return jnp.sqrt(jnp.sum(f**2))


def _finite(x):
    return jnp.all(jnp.isfinite(x))


def value_and_jacobian(fn, s, args):
    """Residual, ok flag and exact Jacobian by forward mode: n JVPs sharing one primal."""
    n = s.shape[0]

    def jvp(t):
        (f, ok), (df, _) = jax.jvp(lambda y: fn(y, args), (s,), (t,))
        return f, df, ok

    f, cols, ok = jax.vmap(jvp, out_axes=(None, 1, None))(jnp.eye(n, dtype=s.dtype))
    return f, ok, cols


def value_and_fd_jacobian(fn, s, args, rel_step):
    """Residual and forward differences, eqs. (22)-(23): one initial-value problem per column
    beside the base point, all n + 1 in one vmapped call (one compiled copy of the solve)."""
    h = rel_step * jnp.maximum(jnp.abs(s), 1.0)
    points = jnp.concatenate([s[None, :], s[None, :] + jnp.diag(h)])
    fs, oks = jax.vmap(lambda y: fn(y, args))(points)
    f = fs[0]
    return f, jnp.all(oks), ((fs[1:] - f[None, :]) / h[:, None]).T


class _Shooting(optx.AbstractRootFinder):
    """Common iteration; subclasses say how the Jacobian is (re)computed."""

    rtol: float = 0.0
    atol: float = 1.0  # converged when max |scaled residual| <= atol
    norm: Any = optx.max_norm
    line_search: bool = True
    min_step: float = 2.0**-10
    fd_step: float = 3e-5
    _secant = False  # keep the Jacobian a rejected trial brings (a secant update is valid anyway)
    _lazy_start = False  # evaluate the start inside the first `step` (see `init`)

    def _start(self, fn, s, args):
        """(residual, ok, Jacobian, solves) at the starting point, for eager starts."""
        raise NotImplementedError

    def _trial(self, fn, s_new, args, state, step):
        raise NotImplementedError

    def init(self, fn, y, args, options, f_struct, aux_struct, tags):
        k = int(options.get("history", 1))
        history = jnp.full((k,), jnp.nan, y.dtype)
        iterates = jnp.full((k, y.shape[0]), jnp.nan, y.dtype)
        if self._lazy_start:
            # The first `step` evaluates y itself (a zero step, accepted unless it fails), so
            # the residual-and-Jacobian evaluation is compiled once, not twice.
            n = f_struct.shape[0]
            return ShootingState(
                count=jnp.asarray(-1, jnp.int32),
                history=history,
                iterates=iterates,
                f=jnp.zeros((n,), f_struct.dtype),
                ok=jnp.asarray(False),
                jac=jnp.eye(n, y.shape[0], dtype=f_struct.dtype),
                step_length=jnp.asarray(0.0, f_struct.dtype),
                ode_solves=jnp.asarray(0, jnp.int32),
                code=jnp.asarray(PlanStatus.CONVERGED, jnp.int32),
                done=jnp.asarray(False),
            )
        f, ok, jac, solves = self._start(fn, y, args)
        bad = ~(ok & _finite(f) & _finite(jac))
        code = jnp.where(bad, PlanStatus.SIMULATION_FAILED, PlanStatus.CONVERGED)
        return ShootingState(
            count=jnp.asarray(0, jnp.int32),
            history=history.at[0].set(self.norm(f)),
            iterates=iterates.at[0].set(y),
            f=f,
            ok=ok,
            jac=jac,
            step_length=jnp.asarray(1.0, f.dtype),
            ode_solves=jnp.asarray(solves, jnp.int32),
            code=code.astype(jnp.int32),
            done=bad,
        )

    def step(self, fn, y, args, options, state, tags):
        direction = jnp.linalg.solve(state.jac, -state.f)
        singular = ~_finite(direction)
        direction = jnp.where(singular, 0.0, direction)
        step = state.step_length * direction
        s_new = y + step
        f_new, ok_new, jac_new, solves = self._trial(fn, s_new, args, state, step)
        usable = ok_new & _finite(f_new) & _finite(jac_new)
        first = state.count < 0  # the lazy start's evaluation of the starting point
        if self.line_search:
            decrease = _norm(f_new) <= (1.0 - 1e-4 * state.step_length) * _norm(state.f)
            accept = usable & (decrease | (self.norm(f_new) <= self.atol) | first)
        else:
            accept = usable
        y_out = jnp.where(accept, s_new, y)
        # A secant update holds for any evaluated step, so Broyden keeps it from a rejected trial.
        keep_jac = self._secant & _finite(jac_new)
        jac_out = jnp.where(accept | keep_jac, jac_new, state.jac)
        length = jnp.where(accept, 1.0, 0.5 * state.step_length)
        stalled = length < self.min_step
        code = jnp.where(
            singular,
            PlanStatus.SINGULAR,
            jnp.where(
                stalled,
                jnp.where(ok_new, PlanStatus.MAX_ITERATIONS, PlanStatus.SIMULATION_FAILED),
                PlanStatus.CONVERGED,
            ),
        )
        code = jnp.where(~_finite(s_new) & ~singular, PlanStatus.NONFINITE, code)
        code = jnp.where(first & ~usable, PlanStatus.SIMULATION_FAILED, code)
        f_out = jnp.where(accept, f_new, state.f)
        count = state.count + 1
        new_state = ShootingState(
            count=count,
            history=state.history.at[count].set(self.norm(f_out), mode="drop"),
            iterates=state.iterates.at[count].set(y_out, mode="drop"),
            f=f_out,
            ok=jnp.where(accept, ok_new, state.ok),
            jac=jac_out,
            step_length=length,
            ode_solves=state.ode_solves + solves,
            code=code.astype(jnp.int32),
            done=singular | stalled | (code == PlanStatus.NONFINITE) | (first & ~usable),
        )
        return y_out, new_state, new_state.ok

    def terminate(self, fn, y, args, options, state, tags):
        converged = state.ok & (self.norm(state.f) <= self.atol)
        # A solver that gave up reports why, so that `optx.root_find(..., throw=True)` raises
        # and `sol.result` is not `successful` for an answer that is none.
        failed = state.done & ~converged
        code = state.code
        result = optx.RESULTS.where(
            code == PlanStatus.SINGULAR,
            optx.RESULTS.singular,
            optx.RESULTS.where(
                code == PlanStatus.NONFINITE, optx.RESULTS.nonfinite, optx.RESULTS.nonlinear_divergence
            ),
        )
        return converged | state.done, optx.RESULTS.where(failed, result, optx.RESULTS.successful)

    def postprocess(self, fn, y, aux, args, options, state, tags, result):
        return y, aux, {}


class Newton(_Shooting):
    """Newton's method with the exact Jacobian of the residual by forward-mode autodiff
    through the diffrax solve, globalised by backtracking on the residual norm.

    Its first step evaluates the starting point, so `optx.root_find(..., max_steps=k)` takes
    k - 1 Newton steps (`plan` counts only those as iterations).
    """

    _lazy_start = True

    def _trial(self, fn, s_new, args, state, step):
        f, ok, jac = value_and_jacobian(fn, s_new, args)
        return f, ok, jac, 1 + s_new.shape[0]


class FDNewton(_Shooting):
    """Paper Alg. 1: a forward-difference Jacobian at every iteration (eqs. 22-28). Like
    `Newton`, its first step evaluates the starting point."""

    _lazy_start = True

    def _trial(self, fn, s_new, args, state, step):
        f, ok, jac = value_and_fd_jacobian(fn, s_new, args, self.fd_step)
        return f, ok, jac, 1 + s_new.shape[0]


class Broyden(_Shooting):
    """Paper Alg. 2: the Jacobian by forward differences once (eqs. 29-30), then Broyden's
    rank-one update (eq. 34), one initial-value problem per iteration.

    `initial_jacobian="exact"` seeds it with the exact autodiff Jacobian instead.
    """

    initial_jacobian: str = eqx.field(static=True, default="fd")
    _secant = True

    def __check_init__(self):
        if self.initial_jacobian not in ("fd", "exact"):
            raise ValueError(
                f"Broyden initial_jacobian must be 'fd' or 'exact', got {self.initial_jacobian!r}"
            )

    def _start(self, fn, s, args):
        if self.initial_jacobian == "exact":
            f, ok, jac = value_and_jacobian(fn, s, args)
        else:
            f, ok, jac = value_and_fd_jacobian(fn, s, args, self.fd_step)
        return f, ok, jac, 1 + s.shape[0]

    def _trial(self, fn, s_new, args, state, step):
        f, ok = fn(s_new, args)
        y = f - state.f  # eq. (33)
        jac = state.jac + jnp.outer(y - state.jac @ step, step) / jnp.dot(step, step)  # eq. (34)
        return f, ok, jac, 1
