"""The shared Levenberg-Marquardt (`_solver._marquardt`) on Rosenbrock's residuals, minimum (1, 1):
traced and vmapped as `plan_strike` runs it, and on the host as `identify` does."""

import jax
import jax.numpy as jnp
import numpy as np

from slidejax._research import _least_squares as lsq
from slidejax._solver._marquardt import Marquardt


def rosenbrock(y):
    return jnp.stack([10.0 * (y[1] - y[0] ** 2), 1.0 - y[0]])


def test_traced_and_vmapped_reaches_the_minimum():
    method = Marquardt(max_step=np.array([0.5, 0.5]), xtol=0.0, ftol=0.0, min_cost=1e-24, max_damping=1e10)

    @jax.jit
    @jax.vmap
    def solve(y0):
        def step(carry):
            k, state = carry
            y = state.trial
            return k + 1, method.update(state, rosenbrock(y), True, jax.jacfwd(rosenbrock)(y))

        carry = (0, method.init(y0, 2))
        return jax.lax.while_loop(lambda c: (c[0] < 100) & ~method.stop(c[1]), step, carry)

    k, state = solve(jnp.array([[-1.2, 1.0], [2.0, 2.0]]))
    np.testing.assert_allclose(state.y, 1.0, atol=1e-10)
    assert np.all(np.asarray(state.cost) <= 1e-24) and np.all(np.asarray(k) < 100)


def test_a_failed_trial_is_rejected_and_steps_are_capped():
    method = Marquardt(max_step=np.array([0.1, 0.3]))
    y0 = jnp.array([-1.2, 1.0])
    state = method.update(method.init(y0, 2), rosenbrock(y0), True, jax.jacfwd(rosenbrock)(y0))
    assert bool(state.accepted) and float(state.damping) == 1e-3  # the start point is no step
    step = np.asarray(state.trial - state.y)
    assert np.all(np.abs(step) <= [0.1 + 1e-15, 0.3 + 1e-15]) and np.max(np.abs(step) / [0.1, 0.3]) > 0.999
    trial = state.trial
    rejected = method.update(state, rosenbrock(trial), False, jax.jacfwd(rosenbrock)(trial))
    assert not bool(rejected.accepted) and float(rejected.damping) == 4e-3
    np.testing.assert_array_equal(rejected.y, state.y)


def test_host_loop_fits_the_free_entries_only():
    def evaluate(theta):
        y = jnp.asarray(theta[:2])
        return np.asarray(rosenbrock(y)), np.c_[np.asarray(jax.jacfwd(rosenbrock)(y)), np.zeros(2)]

    theta = np.array([-1.2, 1.0, 7.0])
    free = np.array([True, True, False])
    theta, out, trials, losses = lsq.levenberg_marquardt(evaluate, theta, evaluate(theta), free, 100, 2.0)
    np.testing.assert_allclose(theta[:2], 1.0, atol=1e-8)
    assert theta[2] == 7.0 and 0 < trials < 100
    assert np.all(np.diff(losses) < 0) and losses[-1] == float(np.sum(out[0] ** 2)) / 2.0


def test_numpy_and_jax_take_the_same_steps():
    method = Marquardt(max_step=0.5)
    states = []
    for array in (np.asarray, jnp.asarray):
        state = method.init(array([-1.2, 1.0]), 2)
        for _ in range(8):
            y = jnp.asarray(state.trial)
            state = method.update(state, array(rosenbrock(y)), True, array(jax.jacfwd(rosenbrock)(y)))
        states.append(state)
    assert isinstance(states[0].y, np.ndarray) and not isinstance(states[1].y, np.ndarray)
    np.testing.assert_allclose(states[0].y, states[1].y, rtol=1e-12)
    np.testing.assert_allclose(states[0].damping, states[1].damping, rtol=1e-12)
