"""The shooting solvers' common iteration: `AbstractShootingSolver` and its state.

The solvers are `optimistix.AbstractRootFinder`s, so they run through `optx.root_find`
beside `optx.Newton` and `optx.Chord`. They expect `fn(s, args) -> (residual, aux)` where
the residual is already divided by its tolerance (see `_residuals.py`) and `aux` is either a
bool `ok` (the simulation behind it ended cleanly) or a `Shot`; the state keeps the
accepted iterate's, so that a caller can read what its simulation did.

Every iteration evaluates the residual at exactly one trial point, so the cost per
iteration is fixed (good under `vmap`, where a batch runs in lock-step). Globalisation is
backtracking across iterations: a trial that does not decrease the residual norm enough (or
whose simulation failed) is rejected and the next trial takes half the step along the
direction from the current point. `line_search=False` accepts every finite trial, as the
paper's algorithms do. A singular Jacobian, a non-finite iterate or a step length below
`min_step` (no decrease found: a stall) stops the solver, and `terminate` then returns an
optimistix failure (`singular`, `nonfinite`, `nonlinear_divergence`), so that `throw=True`
raises and `sol.result` tells.

One iteration is `propose` (the step), `trial` (the evaluation there) and `absorb` (accept
or reject it); `step` chains them and `running` is `optx.root_find`'s loop condition, so
that a caller driving the pieces itself (`plan_batch`'s lanes) iterates exactly as `step`.
"""

import abc
from typing import TYPE_CHECKING, Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import optimistix as optx
from jaxtyping import Array, Bool, Float, Int

from .._linalg import solve as small_solve
from .._status import PlanStatus
from ._formulation import Shot
from ._jacobians import given_jacobian

# equinox's documented spelling for pyright (microsoft/pyright#4965): ClassVar to the checker
if TYPE_CHECKING:
    from typing import ClassVar as AbstractClassVar
else:
    from equinox import AbstractClassVar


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


class Trial(NamedTuple):
    """One trial's evaluation, as `absorb` takes it."""

    f: Float[Array, " n"]  # scaled residual at the trial point
    aux: Any
    jac: Float[Array, "n n"]  # the Jacobian after the trial: evaluated there, updated or kept
    solves: Int[Array, ""]  # initial-value problems the evaluation took
    fresh: Bool[Array, ""]  # `jac` was evaluated at the trial point


def _ok(aux):
    return aux.ok if isinstance(aux, Shot) else aux


def _aux_steps(aux):
    """ODE steps behind one evaluation (summed over the points of a vmapped one)."""
    return jnp.sum(aux.steps).astype(jnp.int32) if isinstance(aux, Shot) else jnp.asarray(0, jnp.int32)


def _norm(f):
    return jnp.sqrt(jnp.sum(f**2))


def _finite(x):
    return jnp.all(jnp.isfinite(x))


class AbstractShootingSolver(optx.AbstractRootFinder):
    """The common iteration of the shooting solvers. A subclass says how the Jacobian is
    (re)computed (`evaluate`, `update`, an eager `start`) and sets the three class variables
    below; `plan` and `plan_batch`'s lanes drive every solver through what is declared here.

    **Arguments:** `rtol` (unused, for optimistix), `atol` (converged when max |scaled
    residual| <= atol), `norm`, `line_search` (backtracking across iterations), `min_step`
    (the shortest step length tried before it stalls), `fd_step` (relative step of the
    forward differences).
    """

    rtol: float = 0.0
    atol: float = 1.0
    norm: Any = optx.max_norm
    line_search: bool = True
    min_step: float = 2.0**-10
    fd_step: float = 3e-5

    keeps_rejected_jacobian: AbstractClassVar[bool]
    """A rejected trial's Jacobian is kept all the same: true of a secant update, which
    holds for any evaluated step (Broyden)."""

    evaluates_start_in_first_step: AbstractClassVar[bool]
    """`init` evaluates nothing and the first `step` evaluates the start (a zero step,
    accepted unless it fails), so the evaluation is compiled once, not twice. The solver
    then needs one more `max_steps` than iterations (`max_steps_for`)."""

    evaluation_gives_jacobian: AbstractClassVar[bool]
    """`evaluate` returns the Jacobian at its point (1 + n problems), not an update of the
    last one; a value-only evaluation (`evaluate_value`) is then the cheaper kind."""

    @abc.abstractmethod
    def evaluate(self, fn, s, args) -> tuple[Array, Any, Array | None, int]:
        """(residual, aux, Jacobian or None, problems solved) at s: one trial's evaluation."""

    def start(self, fn, y, args, options, k: int) -> ShootingState:
        """The state after evaluating the starting point y, for solvers that do so in
        `init` (not `evaluates_start_in_first_step`); `k` history slots."""
        raise NotImplementedError(f"{type(self).__name__} evaluates its start in its first step")

    @property
    def starts_from_given_jacobian(self) -> bool:
        """Whether the start evaluates the residual only and takes its Jacobian from
        `options["jacobian"]` (`given_start`)."""
        return False

    def given_start(self, y, f, aux, options, k: int) -> ShootingState:
        """The state after the start's one evaluation (f, aux) at y, its Jacobian
        `options["jacobian"]` brought up to date by `options["secant"]` (`given_jacobian`)."""
        if "jacobian" not in options:
            name = type(self).__name__
            raise ValueError(f'{name}(initial_jacobian="given") needs options={{"jacobian": J0}}')
        return self.started(y, f, aux, given_jacobian(options, y, f), 1, k)

    @property
    def takes_value_trials(self) -> bool:
        """Whether some trials evaluate the residual only (`value_trial`)."""
        return False

    def value_trial(self, state, step) -> Bool[Array, ""]:
        """Whether the trial at the end of `step` evaluates the residual only (`Newton`)."""
        return jnp.asarray(False)

    def for_vmap(self) -> "AbstractShootingSolver":
        """The solver as vmapped code should run it: without value trials, since under
        `vmap` the per-row `lax.cond` between the two kinds of trial runs both branches."""
        return self

    def evaluate_value(self, fn, s, args, state):
        """The residual only: (residual, aux, the state's Jacobian kept, 1 problem)."""
        f, aux = fn(s, args)
        return f, aux, state.jac, 1

    def update(self, state, step, f_new, jac_new) -> Array:
        """The Jacobian after a trial: the evaluated one (Newton) or a secant update."""
        return jac_new

    def trial(self, fn, s, args, state, step, by_value: bool) -> Trial:
        """The evaluation of a trial at s = y + step: the residual only (`by_value`) or the
        solver's own `evaluate`, then the Jacobian's `update`."""
        if by_value:
            f, aux, jac, solves = self.evaluate_value(fn, s, args, state)
        else:
            f, aux, jac, solves = self.evaluate(fn, s, args)
        fresh = self.evaluation_gives_jacobian and not by_value
        jac = self.update(state, step, f, jac)
        return Trial(f, aux, jac, jnp.asarray(solves, jnp.int32), jnp.asarray(fresh))

    def init(self, fn, y, args, options, f_struct, aux_struct, tags):
        k = int(options.get("history", 1))
        if self.evaluates_start_in_first_step:
            return self.unevaluated_state(y, f_struct, aux_struct, k)
        return self.start(fn, y, args, options, k)

    def unevaluated_state(self, y, f_struct, aux_struct, k: int) -> ShootingState:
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

    def started(self, y, f, aux, jac, solves, k: int) -> ShootingState:
        """The state after evaluating the starting point y in `init`; `k` history slots."""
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
        direction = small_solve(state.jac, -state.f)
        singular = ~_finite(direction)
        direction = jnp.where(singular, 0.0, direction)
        step = state.step_length * direction
        return y + step, step, singular

    def step(self, fn, y, args, options, state, tags):
        s_new, step, singular = self.propose(y, state)
        if self.takes_value_trials:
            trial = jax.lax.cond(
                self.value_trial(state, step),
                lambda: self.trial(fn, s_new, args, state, step, by_value=True),
                lambda: self.trial(fn, s_new, args, state, step, by_value=False),
            )
        else:
            trial = self.trial(fn, s_new, args, state, step, by_value=False)
        y_out, new_state = self.absorb(y, state, s_new, singular, trial)
        return y_out, new_state, new_state.aux

    def absorb(self, y, state, s_new, singular, trial: Trial):
        """Accept or reject the evaluated trial s_new: (iterate, state)."""
        f_new, aux_new, jac_new = trial.f, trial.aux, trial.jac
        ok_new = _ok(aux_new)
        usable = ok_new & _finite(f_new) & _finite(jac_new)
        first = state.count < 0  # the first step evaluating the start (`evaluates_start_in_first_step`)
        if self.line_search:
            decrease = _norm(f_new) <= (1.0 - 1e-4 * state.step_length) * _norm(state.f)
            accept = usable & (decrease | (self.norm(f_new) <= self.atol) | first)
        else:
            accept = usable
        y_out = jnp.where(accept, s_new, y)
        keep_jac = self.keeps_rejected_jacobian & _finite(jac_new)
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
            ode_solves=state.ode_solves + trial.solves,
            code=code.astype(jnp.int32),
            done=singular | stalled | (code == PlanStatus.NONFINITE) | (first & ~usable),
            fresh=jnp.where(accept, trial.fresh, state.fresh),
            curvature=jnp.where(accept, measured, state.curvature),
        )
        return y_out, new_state

    def converged(self, state) -> Bool[Array, ""]:
        """Whether the current iterate's residual is within tolerance (and its simulation ok)."""
        return state.ok & (self.norm(state.f) <= self.atol)

    def terminate(self, fn, y, args, options, state, tags):
        converged = self.converged(state)
        # A solver that gave up reports why, so that `optx.root_find(..., throw=True)` raises
        # and `sol.result` is not `successful` for an answer that is none.
        failed = state.done & ~converged
        code = state.code
        result = optx.RESULTS.where(
            code == PlanStatus.SINGULAR,
            # inherited from lineax.RESULTS: an optx.RESULTS item, which pyright's enum view misses
            optx.RESULTS.singular,  # pyright: ignore[reportArgumentType]
            optx.RESULTS.where(
                code == PlanStatus.NONFINITE, optx.RESULTS.nonfinite, optx.RESULTS.nonlinear_divergence
            ),
        )
        return converged | state.done, optx.RESULTS.where(failed, result, optx.RESULTS.successful)

    def postprocess(self, fn, y, aux, args, options, state, tags, result):
        return y, aux, {}

    def max_steps_for(self, max_iterations: int) -> int:
        """`optx.root_find`'s `max_steps` for `max_iterations` iterations: one more for a
        solver whose first step evaluates the start."""
        return int(max_iterations) + int(self.evaluates_start_in_first_step)

    def running(self, fn, y, args, state, num_steps, max_steps: int) -> Bool[Array, ""]:
        """Whether `optx.root_find` would take another step, its loop condition: `terminate`
        says go on, the iterate y before the step is finite (optimistix checks that one, and
        the start after `init`), and fewer than `max_steps` steps were taken."""
        terminated, result = self.terminate(fn, y, args, {}, state, frozenset())
        successful = (result == optx.RESULTS.successful) & _finite(y)
        return ~terminated & successful & (num_steps < max_steps)
