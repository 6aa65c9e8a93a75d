"""Root finders: their mechanics on algebraic problems with known answers, then every solver x
formulation on the paper's triangle through `optx.root_find`, beside `optx.Newton`.

The shooting problems compile once per solver x formulation (module-scoped fixture) with
XLA's cheaper optimisation passes: those calls run for a fraction of a second, while full
optimisation would double the compile time.
"""

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
import pytest

import slidejax as sj
from slidejax._solver._jacobians import value_and_fd_jacobian, value_and_jacobian
from slidejax._solver._residuals import Tolerance
from slidejax._status import PlanStatus

FAST = {"xla_backend_optimization_level": 0, "xla_llvm_disable_expensive_passes": True}
GOAL = (1.5, 2.0, 1.0)  # the paper's triangle example
SOLVERS = {
    "newton": sj.Newton(),
    "broyden": sj.Broyden(),
    "broyden_exact": sj.Broyden(initial_jacobian="exact"),
    "fd_newton": sj.FDNewton(),
}
RESIDUALS = {"event": sj.EventResidual(), "tpbv": sj.BoundaryValueResidual()}
V0 = np.array([2.5, 3.5, 1.5])  # about 15 % off the answer
T0 = 1.0


def _root_find(fn, solver, y0, args=None, max_steps=40, throw=False):
    sol = optx.root_find(
        fn,
        solver,
        y0,
        args=args,
        has_aux=True,
        max_steps=max_steps,
        throw=throw,
        options={"history": max_steps + 1},
    )
    return sol.value, sol.result, sol.state


# ----------------------------------------------------------------- algebraic problems
def _with_ok(f):
    return lambda s, args: (f(s), jnp.array(True))


def quadratic(s):
    """x + y = 3, x y = 2 (roots (1, 2) and (2, 1)), scaled so that 1 means 1e-10."""
    return jnp.array([s[0] + s[1] - 3.0, s[0] * s[1] - 2.0]) / 1e-10


TOYS = {
    "quadratic": quadratic,
    "arctan": lambda s: jnp.arctan(s) / 1e-12,  # plain Newton overshoots from |x| > 1.39
    "singular": lambda s: (s**2 - 1.0) / 1e-10,  # f'(0) = 0
    "no_root": lambda s: (s**2 + 0.1 * s + 1.0) / 1e-10,  # |f| >= 0.9975e10
}


@functools.cache
def _solve_toy(toy, method, y0, line_search=True, max_steps=40, throw=False):
    """Each distinct problem compiles once (small: no ODE inside)."""
    solver = eqx.tree_at(lambda s: s.line_search, SOLVERS[method], line_search)
    fn = lambda y: _root_find(_with_ok(TOYS[toy]), solver, y, max_steps=max_steps, throw=throw)  # noqa: E731
    return jax.jit(fn)(jnp.asarray(y0, dtype=float))


@pytest.mark.parametrize("name", SOLVERS)
def test_solvers_converge_on_a_quadratic_system(name):
    y, result, state = _solve_toy("quadratic", name, (1.2, 2.1))
    assert result == optx.RESULTS.successful
    np.testing.assert_allclose(y, [1.0, 2.0], atol=1e-9)
    assert int(state.code) == PlanStatus.CONVERGED


@pytest.mark.parametrize("name", SOLVERS)
def test_initial_value_problems_are_counted_per_iteration(name):
    _, _, state = _solve_toy("quadratic", name, (1.2, 2.1))
    k, n = int(state.count), 2
    per_iteration = 1 if name.startswith("broyden") else 1 + n
    # Newton's last trial, predicted to land, evaluates the residual only (a value trial)
    last = 1 - per_iteration if name == "newton" else 0
    assert int(state.ode_solves) == (1 + n) + per_iteration * k + last


def _newton_toy(y0, **fields):
    solver = sj.Newton(**fields)
    return jax.jit(lambda y: _root_find(_with_ok(quadratic), solver, y))(jnp.asarray(y0, dtype=float))


def test_newton_value_trial_lands_where_full_newton_does_and_keeps_the_last_exact_jacobian():
    y, result, state = _newton_toy((1.2, 2.1))
    y_full, result_full, state_full = _newton_toy((1.2, 2.1), value_trials=False)
    assert result == result_full == optx.RESULTS.successful
    np.testing.assert_allclose(y, y_full, rtol=0, atol=1e-12)
    k = int(state.count)
    assert int(state_full.count) == k
    assert int(state_full.ode_solves) - int(state.ode_solves) == 2  # one trial: 1 problem, not 3
    assert not bool(state.fresh)
    # the kept Jacobian is the exact one at the iterate before the answer
    before = np.asarray(state.iterates)[k - 1]
    np.testing.assert_allclose(state.jac, jax.jacfwd(quadratic)(jnp.asarray(before)), rtol=1e-12)


def test_newton_recovers_when_a_value_trial_does_not_land():
    """With every predicted trial taken by value (huge margin), a trial that misses is
    followed by a chord step from the kept Jacobian, then full Newton again."""
    y, result, state = _newton_toy((1.2, 2.9), value_margin=1e12)
    assert result == optx.RESULTS.successful
    np.testing.assert_allclose(y, [1.0, 2.0], atol=1e-9)
    k, n = int(state.count), 2
    full = (int(state.ode_solves) - k - 1) // n  # each evaluation: 1 + n in full, 1 by value
    assert 0 < k + 1 - full  # some trials were by value
    assert k + 1 - full >= 2  # ... and one of them missed (the last one always lands)


def test_history_records_the_accepted_residual_norms():
    y, _, state = _solve_toy("quadratic", "newton", (1.2, 2.1))
    k = int(state.count)
    h = np.asarray(state.history)
    assert np.isclose(h[0], np.max(np.abs(quadratic(jnp.array([1.2, 2.1])))))
    assert np.all(np.diff(h[: k + 1]) <= 0) and h[k] <= 1.0
    assert np.all(np.isnan(h[k + 1 :]))
    np.testing.assert_allclose(np.asarray(state.iterates)[k], y)


def test_line_search_rescues_newton_where_the_full_step_diverges():
    """arctan: the plain Newton step overshoots from |x| > 1.39 and diverges."""
    y, result, _ = _solve_toy("arctan", "newton", (3.0,))
    assert result == optx.RESULTS.successful and abs(float(y[0])) < 1e-12
    y, result, state = _solve_toy("arctan", "newton", (3.0,), line_search=False, max_steps=8)
    assert result != optx.RESULTS.successful
    assert not np.abs(np.asarray(y)) < 1.0


def test_singular_jacobian_is_reported():
    _, result, state = _solve_toy("singular", "newton", (0.0,))
    assert int(state.code) == PlanStatus.SINGULAR
    assert result == optx.RESULTS.singular


def test_no_root_stalls_with_a_failure_result():
    """|f| has a positive minimum: every step is rejected until the step length underflows,
    and the result is a failure (so `throw=True` would raise)."""
    _, result, state = _solve_toy("no_root", "newton", (1.0,))
    assert bool(state.done) and int(state.code) == PlanStatus.MAX_ITERATIONS
    assert float(state.step_length) < sj.Newton().min_step
    assert result == optx.RESULTS.nonlinear_divergence


def test_iteration_cap_gives_optimistix_max_steps():
    """Newton's first step evaluates the start, so max_steps=2 leaves one Newton step."""
    _, result, state = _solve_toy("arctan", "newton", (3.0,), max_steps=2)
    assert int(state.count) == 1 and result == optx.RESULTS.nonlinear_max_steps_reached
    _, result, state = _solve_toy("arctan", "broyden", (3.0,), max_steps=1)
    assert int(state.count) == 1 and result == optx.RESULTS.nonlinear_max_steps_reached


def test_broyden_update_satisfies_the_secant_condition():
    """Eq. (34): the updated Jacobian maps the step onto the change of the residual."""
    f = lambda s: jnp.array([jnp.sin(s[0]) + s[1] ** 2, s[0] * s[1] - 0.3])  # noqa: E731
    fn, s, step = _with_ok(f), jnp.array([0.4, 0.7]), jnp.array([0.05, -0.02])

    @jax.jit
    def update(s, step):
        state = sj.Broyden().init(fn, s, None, {}, None, None, frozenset())
        return state.f, sj.Broyden().trial(fn, s + step, None, state, step, by_value=False)

    f_old, (f_new, _, jac, solves, fresh) = update(s, step)
    np.testing.assert_allclose(jac @ step, f_new - f_old, rtol=1e-12)
    assert solves == 1 and not bool(fresh)  # a secant update, not a Jacobian evaluated at s + step


def test_finite_difference_jacobian_matches_the_exact_one():
    f = lambda s, a: (jnp.array([jnp.exp(s[0]) * s[1], s[0] ** 3 - jnp.cos(s[1])]), jnp.array(True))  # noqa: E731
    s = jnp.array([0.3, -0.8])
    (f0, _, exact), (f1, ok, fd) = jax.jit(
        lambda s: (value_and_jacobian(f, s, None), value_and_fd_jacobian(f, s, None, 1e-7))
    )(s)
    np.testing.assert_allclose(f1, f0)
    np.testing.assert_allclose(fd, exact, rtol=1e-5)
    assert bool(ok)


def test_bad_broyden_option_raises():
    with pytest.raises(ValueError, match="initial_jacobian"):
        sj.Broyden(initial_jacobian="secant")


# ----------------------------------------------------------------- the paper's triangle
def _start(formulation, t0=T0):
    return jnp.asarray(V0 if formulation == "event" else np.r_[V0, t0])


@pytest.fixture(scope="module")
def answers(triangle):
    """Every solver x formulation, `optx.Newton`, and Newton/tpbv from a stop time three times
    too long, through `optx.root_find`, in one compiled call (one compilation is cheaper
    than nine)."""
    args = (triangle, jnp.asarray(GOAL), Tolerance())

    def solve_all():
        out = {
            f"{m}/{f}": _root_find(RESIDUALS[f], SOLVERS[m], _start(f), args)
            for f in RESIDUALS
            for m in SOLVERS
        }
        out["optx.Newton"] = _root_find(
            sj.EventResidual(), optx.Newton(rtol=1e-8, atol=1.0), _start("event"), args
        )
        # Newton/tpbv also from T_f three times too long: one vmapped solve for both starts.
        both = jax.vmap(lambda y: _root_find(RESIDUALS["tpbv"], SOLVERS["newton"], y, args))
        pair = both(jnp.stack([_start("tpbv"), _start("tpbv", 3.0 * T0)]))
        out["newton/tpbv"], out["tpbv_far"] = (jax.tree.map(lambda x, i=i: x[i], pair) for i in (0, 1))
        return out

    return jax.jit(solve_all, compiler_options=FAST)()


@pytest.mark.parametrize("formulation", RESIDUALS)
@pytest.mark.parametrize("method", SOLVERS)
def test_each_solver_and_formulation_lands_on_the_triangle_goal(answers, triangle, method, formulation):
    y, result, state = answers[f"{method}/{formulation}"]
    assert result == optx.RESULTS.successful and int(state.code) == PlanStatus.CONVERGED
    assert float(optx.max_norm(state.f)) <= 1.0
    traj = sj.simulate(triangle, y[:3])
    np.testing.assert_allclose(traj.final_pose, GOAL, atol=1.5e-6)
    if formulation == "tpbv":  # T_f is where Xd, continued past the stop, reaches zero
        assert abs(float(y[3]) - float(traj.stop_time)) < 1e-4


def test_all_solvers_and_formulations_agree(answers):
    v = np.stack([np.asarray(answers[f"{m}/{f}"][0][:3]) for f in RESIDUALS for m in SOLVERS])
    np.testing.assert_allclose(v, np.broadcast_to(v[0], v.shape), rtol=2e-6)


def test_tpbv_newton_recovers_from_a_stop_time_far_past_the_stop(answers):
    """Past the stop the pose rows are flat in T_f; the continued Xd(1) row still pulls."""
    y, result, state = answers["tpbv_far"]
    assert result == optx.RESULTS.successful and int(state.code) == PlanStatus.CONVERGED
    np.testing.assert_allclose(y, answers["newton/tpbv"][0], rtol=1e-6)


def test_plugs_into_optx_root_find_beside_optx_newton(answers):
    """`optx.root_find(EventResidual(), slidejax.Newton(), ...)` runs like `optx.Newton`."""
    y, result, _ = answers["optx.Newton"]
    assert result == optx.RESULTS.successful
    np.testing.assert_allclose(y, answers["newton/event"][0], rtol=2e-6)


def test_given_jacobian_takes_the_secant_pairs_and_is_required():
    """The planner's start for Broyden: J0, then each consecutive pair's secant condition,
    the last (to s itself) held exactly."""
    from slidejax._solver._jacobians import given_jacobian, secant_update

    j0 = jnp.eye(2)
    points, values = jnp.array([[0.0, 0.0], [1.0, 0.5]]), jnp.array([[0.0, 0.0], [2.0, 1.0]])
    s, f = jnp.array([1.5, 0.2]), jnp.array([2.2, 0.1])
    jac = given_jacobian({"jacobian": j0, "secant": (points, values)}, s, f)
    np.testing.assert_allclose(jac @ (s - points[1]), f - values[1], rtol=1e-14)
    np.testing.assert_array_equal(secant_update(jac, jnp.zeros(2), jnp.ones(2)), jac)
    fn = _with_ok(quadratic)
    with pytest.raises(ValueError, match="jacobian"):
        sj.Broyden(initial_jacobian="given").init(
            fn, jnp.array([1.2, 2.1]), None, {}, None, None, frozenset()
        )


def test_vmapped_code_runs_newton_without_value_trials():
    """Under vmap a per-row lax.cond runs both branches: the chunked batch path drops them."""
    assert sj.Newton(value_margin=3.0).for_vmap() == sj.Newton(value_trials=False, value_margin=3.0)
    broyden = sj.Broyden()
    assert broyden.for_vmap() is broyden
