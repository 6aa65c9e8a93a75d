"""Derivatives of the default friction (CentredRule) and of slides with it, against central differences.

The special places: the instantaneous centre c exactly on an edge line (a fan triangle of zero
height whose area still grows with c), on a vertex, at the COM (pure spin), at infinity (pure
translation, w = 0) and zero velocity. Friction is C^1 in the velocity away from zero velocity
(its second derivative is log-singular where c crosses the boundary and jumps at a vertex), so
central differences are first-order accurate there: step 1e-7 agrees to ~1e-8 of the largest entry.
"""

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import MU, RHO, TRIANGLE, UNEVEN, G
from helpers import central_difference

import slidejax as sj


@pytest.fixture(scope="module")
def tri():
    return sj.Body.polygon(TRIANGLE, RHO, MU, G)


def states(body):
    """(name, world velocity, theta) at the special places, spin 3 rad/s where there is one."""
    o = np.asarray(body.outlines[0])
    mid = 0.5 * (o[0] + o[1])

    def about(c, w=3.0, theta=0.4):
        vb = np.array([w * c[1], -w * c[0]])
        rot = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
        return np.array([*(rot @ vb), w]), theta

    return {
        "on-edge": about(mid),
        "on-edge-line-beyond": about(o[0] + 1.5 * (o[1] - o[0])),
        "vertex": about(o[2]),
        "com": about(np.zeros(2)),
        "translation": (np.array([0.8, -0.3, 0.0]), 0.4),
    }


@pytest.fixture(scope="module")
def friction_fns(tri):
    f = jax.jit(lambda x: sj.friction(tri, x[:3], x[3]))
    fwd = jax.jit(jax.jacfwd(f))
    rev = jax.jit(jax.jacrev(f))
    edges = sj.Body.polygon(TRIANGLE, RHO, MU, G, sj.EdgeIntegrals())
    closed = jax.jit(jax.jacfwd(lambda x: sj.friction(edges, x[:3], x[3])))
    return f, fwd, rev, closed


@pytest.mark.parametrize("where", ["on-edge", "on-edge-line-beyond", "vertex", "com", "translation"])
def test_friction_jacobian_at_special_centres(where, tri, friction_fns):
    """jacfwd and jacrev (grad) of the world-frame friction in (velocity, theta) are finite and
    equal central differences at c on an edge, on an edge's line, on a vertex, at the COM and
    at infinity (w = 0), and the closed form's (EdgeIntegrals) derivatives to 1e-10."""
    f, fwd, rev, closed = friction_fns
    v, theta = states(tri)[where]
    x = jnp.asarray([*v, theta])
    jf, jr = np.asarray(fwd(x)), np.asarray(rev(x))
    assert np.all(np.isfinite(jf)) and np.all(np.isfinite(jr))
    fd = central_difference(lambda y: np.asarray(f(jnp.asarray(y))), np.asarray(x), 1e-7)
    scale = np.abs(fd).max()
    np.testing.assert_allclose(jf, np.asarray(closed(x)), atol=1e-10 * scale)
    np.testing.assert_allclose(jr, jf, atol=1e-12 * scale)
    # O(step log step) truncation where c sits on a vertex (observed 2e-7 of the scale there)
    np.testing.assert_allclose(jf, fd, atol=1e-6 * scale)


def test_zero_velocity_finite(tri, friction_fns):
    """At zero velocity there is no sliding: friction 0, derivatives finite (0, the convention
    of a set-valued law at rest), and just off zero the friction has full strength mu g m."""
    f, fwd, rev, _ = friction_fns
    x = jnp.zeros(4)
    np.testing.assert_array_equal(np.asarray(f(x)), 0.0)
    assert np.all(np.isfinite(np.asarray(fwd(x)))) and np.all(np.isfinite(np.asarray(rev(x))))
    small = np.asarray(f(jnp.array([1e-9, 0.0, 0.0, 0.0])))
    np.testing.assert_allclose(small[0], -MU * G * float(tri.mass), rtol=1e-12)


TIGHT = sj.SolverSettings(rtol=1e-12, atol=1e-12, max_steps=8192)


def _pose(body, v, adjoint):
    tr = sj.simulate(body, v, settings=TIGHT, adjoint=adjoint)
    return jnp.concatenate([tr.final_pose, tr.stop_time[None]])


@eqx.filter_jit
def _poses(body, vs):
    return jax.vmap(lambda v: _pose(body, v, diffrax.RecursiveCheckpointAdjoint()))(vs)


@eqx.filter_jit
def _jac_forward(body, v):
    return jax.jacfwd(lambda v: _pose(body, v, diffrax.ForwardMode()))(v)


@eqx.filter_jit
def _rest_pose_gradient(body, v):
    """Reverse mode (`simulate`'s default adjoint and settings) of the summed rest pose."""
    return jax.grad(lambda v: jnp.sum(sj.simulate(body, v).final_pose))(v)


def test_simulate_jacobians_from_special_centres(tri):
    """d(final pose, stop time)/d(initial velocity) by jacfwd (ForwardMode) through `simulate`
    (reverse mode through `simulate` is tested in test_dynamics.py), launched with c on an edge,
    on a vertex, at the COM and at infinity, equal
    central differences (relative step 1e-4, 1e-5 of each row's largest entry), and is 0 at
    rest (zero velocity), as is reverse mode's gradient there. rtol 1e-12:
    the friction's Jacobian is only continuous in time where c crosses the boundary, and the
    step control watches the state, not its tangents (at rtol 1e-9 jacfwd is off by ~4e-5)."""
    for where in ("on-edge", "vertex", "com", "translation"):
        v0, theta = states(tri)[where]
        rot = np.array([[np.cos(-theta), -np.sin(-theta)], [np.sin(-theta), np.cos(-theta)]])
        v = np.array([*(rot @ v0[:2]), v0[2]])  # the state's body-frame velocity at theta = 0
        jf = np.asarray(_jac_forward(tri, jnp.asarray(v)))
        fd = central_difference(
            lambda p: _poses(tri, jnp.asarray(p)), v, 1e-4 * np.maximum(np.abs(v), 1.0), batched=True
        )
        scale = np.abs(fd).max(axis=1, keepdims=True)
        assert np.all(np.isfinite(jf)), where
        assert np.all(np.abs(jf - fd) <= 1e-5 * scale), (where, jf, fd)
    # at rest (a start below the stop speed stops at t = 0 where it is) nothing moves to first
    # order: every derivative is 0, not NaN, in forward and in reverse mode
    np.testing.assert_array_equal(np.asarray(_jac_forward(tri, jnp.zeros(3))), 0.0)
    np.testing.assert_array_equal(np.asarray(_rest_pose_gradient(tri, jnp.zeros(3))), 0.0)


def _param_pose(make, p, v):
    return _pose(make(p), v, diffrax.ForwardMode())[:3]


@pytest.mark.parametrize("kind", ["region_density", "density_params"])
def test_differentiable_in_body_parameters(kind):
    """d(final pose)/d(densities) through the default rule, its mass properties included:
    Body.replace(region_density=...) of the uneven rectangle and density_params of a smooth
    rho(x, y, p), against central differences."""
    if kind == "region_density":
        base = sj.Body.regions(UNEVEN, MU, G)
        p0 = np.array([100.0, 200.0])

        def make(p):
            return base.replace(region_density=p)
    else:
        base = sj.Body.polygon(
            TRIANGLE,
            lambda x, y, p: p[0] * (1 + p[1] * x + 0.5 * jnp.sin(20 * x)),
            MU,
            G,
            density_params=jnp.array([200.0, 3.0]),
        )
        p0 = np.array([200.0, 3.0])

        def make(p):
            return base.replace(density_params=p)

    v = jnp.array([0.6, 0.4, 7.0])
    jac = np.asarray(eqx.filter_jit(jax.jacfwd(lambda p: _param_pose(make, p, v)))(jnp.asarray(p0)))
    f = eqx.filter_jit(jax.vmap(lambda p: _param_pose(make, p, v)))
    fd = central_difference(lambda ps: f(jnp.asarray(ps)), p0, 1e-4 * p0, batched=True)
    assert np.all(np.isfinite(jac))
    assert np.abs(fd).max() > 1e-6  # the densities do move the pose (unequal pieces)
    np.testing.assert_allclose(jac, fd, atol=1e-5 * np.abs(fd).max())
