"""The planner: properties of plans over random bodies and goals, implicit gradients, errors.

Every property test goes through one compiled, vmapped planner (`_plan` with Newton and the
event residual, then an independent `simulate` of the answer). The random bodies share its
pytree structure: convex quadrilaterals of two triangular density regions (so a region
density has something to change), on a Gauss rule without subdivision, whose node cloud
mirrors exactly (the collapsed rule is symmetric in the two corners it does not collapse).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

import slidejax as sj
from slidejax._frames import rotation
from slidejax._plan._planner import _plan

ROWS = 6  # plans per compiled call
RULE = sj.GaussQuadrature(order=4, subdivisions=1)


def quad_body(vertices, densities, mu, g=9.81):
    v = np.asarray(vertices, dtype=float)
    return sj.Body.regions([(v[[0, 1, 2]], densities[0]), (v[[0, 2, 3]], densities[1])], mu, g, RULE)


def mirrored(vertices, densities, mu):
    """y -> -y with each region's corners reversed (counter-clockwise again)."""
    v = np.asarray(vertices, dtype=float) * [1.0, -1.0]
    return sj.Body.regions([(v[[2, 1, 0]], densities[0]), (v[[3, 2, 0]], densities[1])], mu, 9.81, RULE)


def stack(bodies):
    return jax.tree.map(lambda *x: jnp.stack(x), *bodies)


@pytest.fixture(scope="module")
def plan_rows():
    """jit(vmap): (bodies, goals, starts, tolerance) -> (Plan, pose reached by simulate)."""

    @jax.jit
    def run(bodies, goals, starts, tol):
        def one(body, goal, start):
            p = _plan(body, goal, start, None, sj.Newton(), "event", tol, 40, sj.SolverSettings())
            return p, sj.simulate(body, p.velocity, start).final_pose

        return jax.vmap(one)(bodies, goals, starts)

    def call(bodies, goals, starts=None, tol=1e-6):
        assert len(bodies) == ROWS
        starts = np.zeros((ROWS, 3)) if starts is None else starts
        t = sj.Tolerance(*(jnp.asarray(tol),) * 3)
        p, landed = run(stack(bodies), jnp.asarray(goals, float), jnp.asarray(starts, float), t)
        return jax.tree.map(np.asarray, p), np.asarray(landed)

    return call


@st.composite
def quadrilaterals(draw):
    """Convex, not too thin: corners one per quadrant around a random offset."""
    angles = [draw(st.floats(0.15, 1.4)) + k * np.pi / 2 for k in range(4)]
    radii = [draw(st.floats(0.05, 0.15)) for _ in range(4)]
    offset = np.array([draw(st.floats(-0.2, 0.2)), draw(st.floats(-0.2, 0.2))])
    v = offset + np.array([[r * np.cos(a), r * np.sin(a)] for r, a in zip(radii, angles)])
    e = np.roll(v, -1, axis=0) - v
    turns = e[:, 0] * np.roll(e, -1, axis=0)[:, 1] - e[:, 1] * np.roll(e, -1, axis=0)[:, 0]
    assume(min(turns) > 0.1 * 0.05**2)  # twice each corner triangle's area: convex, with a margin
    return v


def compose(start, local):
    """The world pose reached by moving `local` in the frame of `start`."""
    return np.r_[start[:2] + np.asarray(rotation(start[2])) @ local[:2], start[2] + local[2]]


# Goals as seen from the start: 0.05-3 m away in any direction, turned by -3..3 rad.
local_goals = st.tuples(st.floats(0.05, 3.0), st.floats(-np.pi, np.pi), st.floats(-3.0, 3.0)).map(
    lambda t: np.array([t[0] * np.cos(t[1]), t[0] * np.sin(t[1]), t[2]])
)
starts = st.tuples(st.floats(-2, 2), st.floats(-2, 2), st.floats(-4, 4)).map(np.array)


@settings(max_examples=3, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
@given(
    vertices=quadrilaterals(),
    densities=st.tuples(st.floats(50, 400), st.floats(50, 400)),
    mu=st.floats(0.2, 1.0),
    scale=st.floats(0.2, 5.0),
    goal=local_goals,
    start=starts,
    other=st.tuples(local_goals, starts),
)
def test_plan_properties(plan_rows, vertices, densities, mu, scale, goal, start, other):
    body = quad_body(vertices, densities, mu)
    mu2 = mu * scale
    bodies = [body, body, mirrored(vertices, densities, mu), body.replace(mu=mu2), body, body]
    goals = [
        compose(start, goal),
        goal,
        goal * [1.0, -1.0, -1.0],
        goal,
        compose(other[1], other[0]),
        other[0],
    ]
    starts = [start, np.zeros(3), np.zeros(3), np.zeros(3), other[1], np.zeros(3)]
    p, landed = plan_rows(bodies, goals, starts)

    # Every plan converges from the automatic guess and lands, re-simulated independently.
    assert p.converged.all(), sj.PlanStatus.describe(p.status)
    assert np.all(np.abs(landed - np.asarray(goals)) <= 1e-6 * (1 + 1e-9))
    # the residual bounds the landing error: the check's miss and its integration error
    assert np.all(p.residual <= 1e-6)
    assert np.all(p.residual >= np.max(np.abs(p.final_pose - np.asarray(goals)), axis=1) - 1e-15)
    # Rigid motion: the plan from a start pose is the plan from the origin, rotated by theta_0,
    # to 1e-7 of the speed (a component near 0, as for a goal straight ahead, is held to that too).
    for i, j, s in ((0, 1, start), (4, 5, other[1])):
        speed = float(np.linalg.norm(p.velocity[j, :2]))
        np.testing.assert_allclose(
            p.velocity[i, :2], np.asarray(rotation(s[2])) @ p.velocity[j, :2], rtol=1e-7, atol=1e-7 * speed
        )
        np.testing.assert_allclose(p.velocity[i, 2], p.velocity[j, 2], rtol=1e-7, atol=1e-12)
    # Mirror: body and goal mirrored in y -> plan (vx, -vy, -w).
    np.testing.assert_allclose(p.velocity[2], p.velocity[1] * [1.0, -1.0, -1.0], rtol=1e-7, atol=1e-9)
    # Friction scaling: time runs sqrt(mu'/mu) times faster, so v scales by it and T_f by its
    # inverse, except for the last stop_speed / |dS/dt| of the stop, which is not scaled;
    # |dS/dt| >= mu g L / (sqrt(2) r_max) (the bound behind `time_bound`).
    k = np.sqrt(mu2 / mu)
    np.testing.assert_allclose(p.velocity[3], p.velocity[1] * k, rtol=1e-5, atol=1e-8)
    unscaled = 1e-4 * np.sqrt(2) * float(body.radius / body.radius_of_gyration) / (9.81 * min(mu, mu2))
    np.testing.assert_allclose(p.stop_time[3], p.stop_time[1] / k, rtol=1e-6, atol=2 * unscaled)


# ----------------------------------------------------------------- implicit gradients
VERTS = np.array([[0.0, 0.0], [0.2, 0.02], [0.17, 0.12], [0.02, 0.1]])
RHO, MU0, GOAL = np.array([150.0, 250.0]), 0.5, np.array([1.2, 0.8, 1.5])


def test_implicit_gradients_match_central_differences_of_resolved_plans(plan_rows):
    base = quad_body(VERTS, RHO, MU0)

    def velocity(goal, mu, rho):
        b = base.replace(mu=mu, region_density=rho)
        return _plan(
            b, goal, jnp.zeros(3), None, sj.Newton(), "event", sj.Tolerance(), 40, sj.SolverSettings()
        ).velocity

    jac = jax.jit(jax.jacrev(velocity, argnums=(0, 1, 2)))(
        jnp.asarray(GOAL), jnp.asarray(MU0), jnp.asarray(RHO)
    )
    params = np.r_[GOAL, MU0, RHO]
    h = np.array([1e-3, 1e-3, 1e-3, 1e-3, 1.0, 1.0])
    rows = []  # +-h for each of the 6 parameters, 6 plans per compiled call
    for j in range(6):
        for sgn in (1.0, -1.0):
            q = params.copy()
            q[j] += sgn * h[j]
            rows.append(q)
    rows = np.array(rows)
    v = []
    for chunk in (rows[:ROWS], rows[ROWS:]):
        p, _ = plan_rows([base.replace(mu=q[3], region_density=q[4:]) for q in chunk], chunk[:, :3], tol=1e-9)
        assert p.converged.all()
        v.append(p.velocity)
    v = np.concatenate(v).reshape(6, 2, 3)
    fd = ((v[:, 0] - v[:, 1]) / (2 * h[:, None])).T  # (3 outputs, 6 parameters)
    implicit = np.concatenate([np.asarray(jac[0]), np.asarray(jac[1])[:, None], np.asarray(jac[2])], axis=1)
    scale = np.max(np.abs(fd), axis=0)  # per parameter: rho's columns are ~1e-4 of the others
    np.testing.assert_allclose(implicit / scale, fd / scale, atol=1e-4)
    assert np.all(scale > 0)


# ----------------------------------------------------------------- status and errors
def test_tiny_iteration_cap_from_a_poor_guess_reports_max_iterations(triangle):
    p = sj.plan(triangle, (1.5, 2.0, 1.0), guess=(0.3, 0.2, 0.0), max_iterations=1)
    assert not bool(p.converged)
    assert int(p.status) == sj.PlanStatus.MAX_ITERATIONS and int(p.iterations) == 1
    assert "max_iterations" in p.message
    assert np.isfinite(np.asarray(p.history)[:2]).all()


@pytest.mark.parametrize(
    "goal, what",
    [
        ((np.nan, 0.0, 0.0), "finite"),
        ((1.0, np.inf, 0.0), "finite"),
        ((1.0, 2.0), "3 numbers"),
        ((1.0, 2.0, 3.0, 4.0), "3 numbers"),
        ("north", "3 numbers"),
        ([[1.0, 2.0, 3.0]], "3 numbers"),
    ],
)
def test_invalid_goal_raises(triangle, goal, what):
    with pytest.raises(ValueError, match=what):
        sj.plan(triangle, goal)


def test_invalid_start_guess_and_options_raise(triangle):
    with pytest.raises(ValueError, match="start"):
        sj.plan(triangle, (1.0, 0.0, 0.0), start=(0.0, np.nan, 0.0))
    with pytest.raises(ValueError, match="guess"):
        sj.plan(triangle, (1.0, 0.0, 0.0), guess=(1.0, 2.0))
    with pytest.raises(ValueError, match="max_iterations"):
        sj.plan(triangle, (1.0, 0.0, 0.0), max_iterations=-1)


@pytest.mark.parametrize(
    "kwargs, what", [({"method": "secant"}, "method"), ({"formulation": "bvp"}, "formulation")]
)
def test_unknown_method_or_formulation_raises(triangle, kwargs, what):
    with pytest.raises(ValueError, match=what):
        sj.plan(triangle, (1.0, 0.0, 0.0), **kwargs)


# Each method at the settings another module plans the triangle with, so that the compiled
# planners are shared: `plan`'s defaults for Newton (test_certify.py, test_robust.py) and
# `plan_batch`'s ODE settings (its BATCH_SETTINGS) for Broyden from the model Jacobian, the
# single plans of test_batch.py.
GOAL_AT_START_SETTINGS = {
    "newton": sj.SolverSettings(),
    "broyden_model": sj.SolverSettings(rtol=2e-8, atol=2e-8, landing_errors=True),
}


@pytest.mark.parametrize("method", ["newton", "broyden_model"])
def test_goal_at_the_start_plans_zero_velocity_in_zero_iterations(triangle, method):
    start = (0.3, -0.4, 1.1)
    p = sj.plan(triangle, start, start, method, settings=GOAL_AT_START_SETTINGS[method])
    assert int(p.status) == sj.PlanStatus.CONVERGED and int(p.iterations) == 0
    np.testing.assert_array_equal(np.asarray(p.velocity), 0.0)
    np.testing.assert_array_equal(np.asarray(p.final_pose), start)


def test_model_jacobian_is_the_derivative_of_the_decoupled_closed_forms(triangle):
    """Pure slide: the pose v |v| / (2 mu g); pure spin: w |w| / (2 alpha) (alpha as in the
    guess), differentiated here by autodiff of those closed forms."""
    from slidejax._plan._guess import _spin_deceleration, model_jacobian

    mg = float(triangle.mu * triangle.g)
    slide = jax.jacfwd(lambda v: v * jnp.sqrt(jnp.sum(v**2)) / (2 * mg))(jnp.array([1.2, -0.7]))
    np.testing.assert_allclose(
        model_jacobian(triangle, jnp.array([1.2, -0.7, 0.0]))[:2, :2], slide, rtol=1e-14
    )
    alpha = float(_spin_deceleration(triangle))
    spin = jax.grad(lambda w: w * jnp.abs(w) / (2 * alpha))(-3.0)
    np.testing.assert_allclose(model_jacobian(triangle, jnp.array([0.0, 0.0, -3.0]))[2, 2], spin, rtol=1e-14)


def test_guess_jacobian_needs_a_guess(triangle):
    with pytest.raises(ValueError, match="guess_jacobian"):
        sj.plan(triangle, (1.0, 0.0, 0.0), guess_jacobian=np.eye(3))
