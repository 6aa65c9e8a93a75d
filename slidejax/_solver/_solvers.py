"""Shooting root finders: exact-Jacobian Newton, Broyden (paper Alg. 2), FD Newton (Alg. 1).

All three are `optimistix.AbstractRootFinder`s, so they run through `optx.root_find`
beside `optx.Newton` and `optx.Chord`. They expect `fn(s, args) -> (residual, ok)` where
the residual is already divided by its tolerance (see `_residuals.py`) and `ok` says the
simulation behind it ended cleanly.

Every iteration evaluates the residual at exactly one trial point, so the cost per
iteration is fixed (good under `vmap`, where a batch runs in lock-step):
- `Newton`: residual and exact Jacobian there (1 + n initial-value problems, the Jacobian
  by n forward-mode JVP columns through the diffrax solve), or the residual only (1) for
  a trial predicted to land (a value trial);
- `FDNewton`: residual and a forward-difference Jacobian there (1 + n, eqs. 22-28);
- `Broyden`: residual only (1), the Jacobian updated by eq. (34).
The residual's auxiliary output is either a bool `ok` or a `Shot` (`_residuals.py`); the
state keeps the accepted iterate's, so that a caller can read what its simulation did.
Globalisation is backtracking across iterations: a trial that does not decrease the
residual norm enough (or whose simulation failed) is rejected and the next trial takes half
the step along the direction from the current point. `line_search=False` accepts every
finite trial, as the paper's algorithms do. A singular Jacobian, a non-finite iterate or a
step length below `min_step` (no decrease found: a stall) stops the solver, and `terminate`
then returns an optimistix failure (`singular`, `nonfinite`, `nonlinear_divergence`), so
that `throw=True` raises and `sol.result` tells. `Newton` and `FDNewton` spend their first
step evaluating the starting point (their `init` evaluates nothing), so the evaluation is
compiled once, not twice.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import optimistix as optx
from jaxtyping import Array, Bool, Float, Int

from .._status import PlanStatus
from ._residuals import Shot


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
    steps: Int[Array, " k"]  # ODE steps of each iteration's evaluation (-1: unused)
    aux: Any  # the accepted iterate's auxiliary output (a `Shot` or `ok`)
    fresh: Bool[Array, ""]  # `jac` was evaluated at the current iterate (not carried over)
    curvature: Float[Array, ""]  # max |f| after the last full Newton step over its |step|^2 (inf: none)


def _ok(aux):
    return aux.ok if isinstance(aux, Shot) else aux


def _aux_steps(aux):
    """ODE steps behind one evaluation (summed over the points of a vmapped one)."""
    return jnp.sum(aux.steps).astype(jnp.int32) if isinstance(aux, Shot) else jnp.asarray(0, jnp.int32)


def secant_update(jac, s, y):
    """Least change of `jac` with jac s = y, eq. (34). A zero step leaves `jac` as it is."""
    ss = jnp.dot(s, s)
    fresh = ss > 0
    return jnp.where(fresh, jac + jnp.outer(y - jac @ s, s) / jnp.where(fresh, ss, 1.0), jac)


def _norm(f):
    return jnp.sqrt(jnp.sum(f**2))


def _finite(x):
    return jnp.all(jnp.isfinite(x))


def value_and_jacobian(fn, s, args):
    """Residual, auxiliary output and exact Jacobian by forward mode: n JVPs sharing one primal."""
    n = s.shape[0]

    def jvp(t):
        (f, aux), (df, _) = jax.jvp(lambda y: fn(y, args), (s,), (t,))
        return f, df, aux

    f, cols, aux = jax.vmap(jvp, out_axes=(None, 1, None))(jnp.eye(n, dtype=s.dtype))
    return f, aux, cols


def value_and_fd_jacobian(fn, s, args, rel_step):
    """Residual and forward differences, eqs. (22)-(23): one initial-value problem per column
    beside the base point, all n + 1 in one vmapped call (one compiled copy of the solve)."""
    h = rel_step * jnp.maximum(jnp.abs(s), 1.0)
    points = jnp.concatenate([s[None, :], s[None, :] + jnp.diag(h)])
    fs, auxs = jax.vmap(lambda y: fn(y, args))(points)
    f = fs[0]
    aux = jax.tree_util.tree_map(lambda x: x[0], auxs)
    if isinstance(aux, Shot):
        aux = eqx.tree_at(lambda a: (a.ok, a.steps), aux, (jnp.all(auxs.ok), jnp.sum(auxs.steps)))
    else:
        aux = jnp.all(auxs)
    return f, aux, ((fs[1:] - f[None, :]) / h[:, None]).T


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
    _fresh_jacobian = False  # `evaluate` returns the Jacobian at its point (not an update)

    def _start(self, fn, s, args, options):
        """(residual, aux, Jacobian, solves) at the starting point, for eager starts."""
        raise NotImplementedError

    def evaluate(self, fn, s, args):
        """(residual, aux, Jacobian or None, problems solved) at s: one trial's evaluation."""
        raise NotImplementedError

    def update(self, state, step, f_new, jac_new):
        """The Jacobian after a trial: the evaluated one (Newton) or a secant update."""
        return jac_new

    def value_trial(self, state, step):
        """Whether the trial at the end of `step` evaluates the residual only (`Newton`)."""
        return jnp.asarray(False)

    def evaluate_value(self, fn, s, args, state):
        """The residual only: (residual, aux, the state's Jacobian kept, 1 problem)."""
        f, aux = fn(s, args)
        return f, aux, state.jac, 1

    def _trial(self, fn, s_new, args, state, step):
        """(residual, aux, Jacobian, problems solved, whether the Jacobian is s_new's own)."""
        f, aux, jac, solves = self.evaluate(fn, s_new, args)
        return f, aux, self.update(state, step, f, jac), solves, jnp.asarray(self._fresh_jacobian)

    def init(self, fn, y, args, options, f_struct, aux_struct, tags):
        k = int(options.get("history", 1))
        if self._lazy_start:
            # The first `step` evaluates y itself (a zero step, accepted unless it fails), so
            # the residual-and-Jacobian evaluation is compiled once, not twice.
            return self.lazy_state(y, f_struct, aux_struct, k)
        f, aux, jac, solves = self._start(fn, y, args, options)
        return self.started(y, f, aux, jac, solves, k)

    def lazy_state(self, y, f_struct, aux_struct, k):
        """The state before anything is evaluated (count -1, step length 0)."""
        n = f_struct.shape[0]
        return ShootingState(
            count=jnp.asarray(-1, jnp.int32),
            history=jnp.full((k,), jnp.nan, y.dtype),
            iterates=jnp.full((k, y.shape[0]), jnp.nan, y.dtype),
            steps=jnp.full((k,), -1, jnp.int32),
            aux=jax.tree_util.tree_map(lambda a: jnp.zeros(a.shape, a.dtype), aux_struct),
            f=jnp.zeros((n,), f_struct.dtype),
            ok=jnp.asarray(False),
            jac=jnp.eye(n, y.shape[0], dtype=f_struct.dtype),
            step_length=jnp.asarray(0.0, f_struct.dtype),
            ode_solves=jnp.asarray(0, jnp.int32),
            code=jnp.asarray(PlanStatus.CONVERGED, jnp.int32),
            done=jnp.asarray(False),
            fresh=jnp.asarray(False),
            curvature=jnp.asarray(jnp.inf, f_struct.dtype),
        )

    def started(self, y, f, aux, jac, solves, k):
        """The state after evaluating the starting point y (eager starts); `k` history slots."""
        ok = _ok(aux)
        bad = ~(ok & _finite(f) & _finite(jac))
        code = jnp.where(bad, PlanStatus.SIMULATION_FAILED, PlanStatus.CONVERGED)
        return ShootingState(
            count=jnp.asarray(0, jnp.int32),
            history=jnp.full((k,), jnp.nan, y.dtype).at[0].set(self.norm(f)),
            iterates=jnp.full((k, y.shape[0]), jnp.nan, y.dtype).at[0].set(y),
            steps=jnp.full((k,), -1, jnp.int32).at[0].set(_aux_steps(aux)),
            aux=aux,
            f=f,
            ok=ok,
            jac=jac,
            step_length=jnp.asarray(1.0, f.dtype),
            ode_solves=jnp.asarray(solves, jnp.int32),
            code=code.astype(jnp.int32),
            done=bad,
            fresh=jnp.asarray(False),  # eager starts are Broyden's, which takes no value trials
            curvature=jnp.asarray(jnp.inf, f.dtype),
        )

    def propose(self, y, state):
        """The next trial point: (s_new, step, singular)."""
        direction = jnp.linalg.solve(state.jac, -state.f)
        singular = ~_finite(direction)
        direction = jnp.where(singular, 0.0, direction)
        step = state.step_length * direction
        return y + step, step, singular

    def step(self, fn, y, args, options, state, tags):
        s_new, step, singular = self.propose(y, state)
        evaluated = self._trial(fn, s_new, args, state, step)
        y_out, new_state = self.absorb(y, state, s_new, singular, *evaluated)
        return y_out, new_state, new_state.aux

    def absorb(self, y, state, s_new, singular, f_new, aux_new, jac_new, solves, fresh):
        """Accept or reject the evaluated trial s_new: (iterate, state). `fresh`: `jac_new`
        was evaluated at s_new (Newton, FD Newton), not carried over or secant-updated."""
        ok_new = _ok(aux_new)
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
        # A full step from the Jacobian at y leaves the quadratic remainder f(y + s) ~ M |s|^2:
        # its estimate M predicts whether the next full step will land (`Newton.value_trial`).
        full_step = state.fresh & (state.step_length == 1.0) & ~first
        s2 = jnp.sum((s_new - y) ** 2)
        measured = jnp.where(full_step & (s2 > 0), optx.max_norm(f_new) / jnp.where(s2 > 0, s2, 1.0), jnp.inf)
        count = state.count + 1
        new_state = ShootingState(
            count=count,
            history=state.history.at[count].set(self.norm(f_out), mode="drop"),
            iterates=state.iterates.at[count].set(y_out, mode="drop"),
            steps=state.steps.at[count].set(_aux_steps(aux_new), mode="drop"),
            aux=jax.tree_util.tree_map(lambda a, b: jnp.where(accept, a, b), aux_new, state.aux),
            f=f_out,
            ok=jnp.where(accept, ok_new, state.ok),
            jac=jac_out,
            step_length=length,
            ode_solves=state.ode_solves + solves,
            code=code.astype(jnp.int32),
            done=singular | stalled | (code == PlanStatus.NONFINITE) | (first & ~usable),
            fresh=jnp.where(accept, fresh, state.fresh),
            curvature=jnp.where(accept, measured, state.curvature),
        )
        return y_out, new_state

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

    **Value trials.** The Jacobian where Newton converges is never used, yet it costs n of
    the 1 + n problems. A full step from an exact Jacobian leaves f(y + s) ~ M |s|^2, which
    estimates M; a next trial predicted (M |s|^2 <= `value_margin` x `atol`) to land
    evaluates the residual only (1 problem), keeping the last exact Jacobian. If it misses,
    a chord step from that Jacobian follows, then full evaluations again. Under `jax.vmap`
    the per-row `lax.cond` runs both branches, so vmapped code runs `for_vmap(method)`;
    `plan_batch`'s lanes give value trials a pool of their own (`_lane_host.py`).
    """

    value_trials: bool = eqx.field(static=True, default=True)
    value_margin: float = 1.0
    _lazy_start = True
    _fresh_jacobian = True

    def evaluate(self, fn, s, args):
        f, aux, jac = value_and_jacobian(fn, s, args)
        return f, aux, jac, 1 + s.shape[0]

    def value_trial(self, state, step):
        if not self.value_trials:
            return jnp.asarray(False)
        predicted = state.curvature * jnp.sum(step**2)
        return state.fresh & (state.step_length == 1.0) & (predicted <= self.value_margin * self.atol)

    def _trial(self, fn, s_new, args, state, step):
        if not self.value_trials:
            return super()._trial(fn, s_new, args, state, step)

        def trial(by_value: bool):
            out = self.evaluate_value(fn, s_new, args, state) if by_value else self.evaluate(fn, s_new, args)
            return *out[:3], jnp.asarray(out[3], jnp.int32), jnp.asarray(not by_value)  # f, aux, J, solves

        return jax.lax.cond(self.value_trial(state, step), lambda: trial(True), lambda: trial(False))


def for_vmap(method):
    """`method` as vmapped code should run it: Newton without value trials (see `Newton`)."""
    vmapped_newton = isinstance(method, Newton) and method.value_trials
    return dataclasses.replace(method, value_trials=False) if vmapped_newton else method


class FDNewton(_Shooting):
    """Paper Alg. 1: a forward-difference Jacobian at every iteration (eqs. 22-28). Like
    `Newton`, its first step evaluates the starting point."""

    _lazy_start = True
    _fresh_jacobian = True

    def evaluate(self, fn, s, args):
        f, aux, jac = value_and_fd_jacobian(fn, s, args, self.fd_step)
        return f, aux, jac, 1 + s.shape[0]


def given_jacobian(options, s, f):
    """`options["jacobian"]`, updated by the secant pairs of `options["secant"]` (earlier
    evaluations (k, n), oldest first) and the step from the last of them to s."""
    jac = jnp.asarray(options["jacobian"], f.dtype)
    if "secant" in options:
        points, values = options["secant"]
        points = jnp.concatenate([points, s[None]])
        values = jnp.concatenate([values, f[None]])
        for i in range(points.shape[0] - 1):
            jac = secant_update(jac, points[i + 1] - points[i], values[i + 1] - values[i])
    return jac


class Broyden(_Shooting):
    """Paper Alg. 2: the Jacobian by forward differences once (eqs. 29-30), then Broyden's
    rank-one update (eq. 34), one initial-value problem per iteration.

    `initial_jacobian`: "fd" (eqs. 29-30, n more problems), "exact" (autodiff), or "given":
    `options["jacobian"]`, supplied by the caller (the planner's closed-form model or a
    solved neighbour's Jacobian), which costs no problem at all. With `options["secant"]` =
    (points (k, n), residuals (k, n)), earlier evaluations oldest first (the planner's guess
    rounds), the start also takes the secant pairs of consecutive points, ending at s0.
    """

    initial_jacobian: str = eqx.field(static=True, default="fd")
    _secant = True

    def __check_init__(self):
        if self.initial_jacobian not in ("fd", "exact", "given"):
            raise ValueError(
                f"Broyden initial_jacobian must be 'fd', 'exact' or 'given', got {self.initial_jacobian!r}"
            )

    def _start(self, fn, s, args, options):
        if self.initial_jacobian == "given":
            if "jacobian" not in options:
                raise ValueError('Broyden(initial_jacobian="given") needs options={"jacobian": J0}')
            f, aux = fn(s, args)
            return f, aux, given_jacobian(options, s, f), 1
        if self.initial_jacobian == "exact":
            f, aux, jac = value_and_jacobian(fn, s, args)
        else:
            f, aux, jac = value_and_fd_jacobian(fn, s, args, self.fd_step)
        return f, aux, jac, 1 + s.shape[0]

    def evaluate(self, fn, s, args):
        f, aux = fn(s, args)
        return f, aux, None, 1

    def update(self, state, step, f_new, jac_new):
        return secant_update(state.jac, step, f_new - state.f)  # eqs. (33)-(34)
