"""Least-squares machinery shared by `identify` and `plan_robust`.

Both minimise a mean of squared residuals r(theta) of a few parameters, each residual a
simulated final pose. One compiled function returns r and its forward-mode Jacobian J; the
optax phase steps along the gradient 2 J^T r / n and the refinement is Levenberg-Marquardt
(`_solver._marquardt`) on (r, J), so a whole fit compiles the simulation once.
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
import optimistix as optx

from .._solver._marquardt import Marquardt


@eqx.filter_jit
def evaluate(theta, problem):
    """(r, J, *extras) at theta: `problem.residual(theta)` returns (r, (r, *extras)).

    Forward mode: the callers' residuals run `simulate` with `diffrax.ForwardMode()`.
    """
    jac, aux = jax.jacfwd(problem.residual, has_aux=True)(theta)
    return (aux[0], jac, *aux[1:])


@eqx.filter_jit
def _optax_update(grad, opt_state, theta, optimizer):
    updates, opt_state = optimizer.update(grad, opt_state, theta)
    return optax.apply_updates(theta, updates), opt_state


@functools.lru_cache(maxsize=16)
def default_optimizer(steps: int, learning_rate: float) -> optax.GradientTransformation:
    """Adam with a cosine-decayed step; cached so repeated calls reuse one compilation."""
    return optax.adam(optax.cosine_decay_schedule(learning_rate, max(int(steps), 1), alpha=0.02))


def descend(evaluate, theta, free, optimizer, steps, scale, first=None):
    """`steps` optax steps on loss = |r|^2 / scale, gradient 2 J^T r / scale (free entries).

    Returns (best loss, best iterate, its evaluation) and the loss history; the loss is
    deterministic, so "best" is exact. A non-finite gradient contributes no update.
    `first`: the evaluation at `theta`, when the caller already has it.
    """
    opt_state = optimizer.init(jnp.asarray(theta))
    best = (np.inf, theta, None)
    history = []
    for i in range(steps + 1):
        out = first if i == 0 and first is not None else evaluate(theta)
        r, jac = np.asarray(out[0]), np.asarray(out[1])
        loss = float(r @ r) / scale
        if np.isfinite(loss) and loss < best[0]:
            best = (loss, theta, out)
        if i == steps:
            break
        history.append(loss)
        grad = np.where(free, 2.0 * (jac.T @ r) / scale, 0.0)
        grad = np.where(np.isfinite(grad), grad, 0.0)
        new, opt_state = _optax_update(jnp.asarray(grad), opt_state, jnp.asarray(theta), optimizer)
        # a zero gradient does not hold a parameter still under every optimizer (weight decay)
        theta = np.where(free, np.asarray(new), theta)
    return best, history


def levenberg_marquardt(evaluate, theta, out, free, steps, scale, max_step=np.inf):
    """Levenberg-Marquardt (`Marquardt`) on the residual vector, free entries of theta only.

    Each trial is one call of the compiled `evaluate` of the optax phase (`out` is its
    evaluation at `theta`); the steps themselves are numpy, so nothing more compiles.
    `max_step` caps each |step| (for log-parameters, 0.5 is a factor 1.65), so that a far
    start does not jump into a basin where a density collapses to zero.
    Returns (theta, evaluation, trials evaluated, losses of the accepted steps).
    """
    method = Marquardt(max_step=max_step)
    r0 = np.asarray(out[0])
    state = method.update(method.init(theta[free], r0.shape[0]), r0, True, np.asarray(out[1])[:, free])
    losses, iterations = [], 0
    while iterations < steps and not bool(method.stop(state)):
        trial = theta.copy()
        trial[free] = np.asarray(state.trial)
        new = evaluate(trial)
        iterations += 1
        state = method.update(state, np.asarray(new[0]), True, np.asarray(new[1])[:, free])
        if bool(state.accepted):
            theta, out = trial, new
            losses.append(float(state.cost) / scale)
    return theta, out, iterations, losses


@eqx.filter_jit
def optx_refine(theta, free_idx, problem, solver, max_steps):
    """optimistix least squares on the free entries of theta.

    The residual gets a custom JVP that materialises the forward-mode Jacobian, because
    optimistix linearises the residual and transposes it, and a diffrax `ForwardMode`
    solve cannot be transposed; J @ t is a matrix product, which can.
    """
    idx = jnp.asarray(free_idx)

    def full(y):
        return theta.at[idx].set(y)

    @jax.custom_jvp
    def residual(y):
        return problem.residual(full(y))[0]

    @residual.defjvp
    def _(primals, tangents):
        jac, (r, *_) = jax.jacfwd(lambda y: problem.residual(full(y)), has_aux=True)(primals[0])
        return r, jac @ tangents[0]

    sol = optx.least_squares(
        lambda y, args: residual(y), solver, theta[idx], max_steps=max_steps, throw=False
    )
    return full(sol.value), sol.stats["num_steps"]


def as_float_array(name, value, shape_text, ndim_ok) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be an array of numbers {shape_text}, got {value!r}") from None
    if not ndim_ok(arr):
        raise ValueError(f"{name} must have shape {shape_text}, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite (no NaN or inf); drop or repair those trials")
    return arr


def fit_settings(steps, refine_steps, angle_weight, optimizer, learning_rate) -> optax.GradientTransformation:
    """Check the settings `identify` and `plan_robust` share; returns the optimizer to use."""
    if int(steps) < 0 or int(refine_steps) < 0:
        raise ValueError(f"steps and refine_steps must be >= 0, got {steps} and {refine_steps}")
    if not np.isfinite(angle_weight) or angle_weight < 0:
        raise ValueError(f"angle_weight must be finite and >= 0 (m/rad), got {angle_weight}")
    optimizer = default_optimizer(int(steps), float(learning_rate)) if optimizer is None else optimizer
    check_optimizer(optimizer)
    return optimizer


def check_optimizer(optimizer):
    if not (hasattr(optimizer, "init") and hasattr(optimizer, "update")):
        raise ValueError(
            f"optimizer must be an optax.GradientTransformation, e.g. optax.adam(1e-2); got {optimizer!r}"
        )
