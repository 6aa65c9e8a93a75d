"""`slidejax._linalg`: the unrolled small solves against LAPACK's (numpy), and their derivative."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from slidejax._linalg import inv, solve


def test_solve_matches_lapack_within_its_conditioning():
    rng = np.random.default_rng(0)
    batched = jax.jit(jax.vmap(solve))
    for n in (1, 2, 3, 4):
        a, b = rng.normal(size=(50, n, n)), rng.normal(size=(50, n, 2))
        want = np.linalg.solve(a, b)
        got = np.asarray(batched(jnp.asarray(a), jnp.asarray(b)))
        # backward-stable elimination: error of order eps x condition number
        err = np.max(np.abs(got - want), axis=(1, 2)) / np.max(np.abs(want), axis=(1, 2))
        assert np.all(err <= 50 * np.finfo(float).eps * np.linalg.cond(a)), (n, err.max())
        np.testing.assert_allclose(np.asarray(solve(a[0], b[0, :, 0])), want[0, :, 0], rtol=1e-10)
    # a pivot of 1e-20 on the diagonal: partial pivoting swaps it away
    np.testing.assert_allclose(
        np.asarray(solve(jnp.array([[1e-20, 1.0], [1.0, 1.0]]), jnp.array([1.0, 2.0]))), [1.0, 1.0]
    )
    np.testing.assert_allclose(np.asarray(inv(jnp.asarray(a[0]))), np.linalg.inv(a[0]), rtol=1e-10)


def test_singular_is_not_finite_and_bad_shapes_say_why():
    assert not np.any(np.isfinite(np.asarray(solve(jnp.zeros((3, 3)), jnp.ones(3)))))
    with pytest.raises(ValueError, match="small"):
        solve(jnp.ones((2, 3)), jnp.ones(2))


def test_derivative_is_that_of_the_inverse():
    """d(a^-1 b)/da = -a^-1 (da) a^-1 b, against the closed form."""
    rng = np.random.default_rng(1)
    a, b, da = rng.normal(size=(3, 3)) + 3 * np.eye(3), rng.normal(size=3), rng.normal(size=(3, 3))
    _, tangent = jax.jvp(lambda m: solve(m, jnp.asarray(b)), (jnp.asarray(a),), (jnp.asarray(da),))
    x = np.linalg.solve(a, b)
    np.testing.assert_allclose(np.asarray(tangent), -np.linalg.solve(a, da @ x), rtol=1e-10)
