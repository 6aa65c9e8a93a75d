"""Robust planning: the initial velocity that lands best on average when mu is uncertain.

Objective: the expected weighted squared final-pose error
    E(v) = mean over samples j of  dX_j^2 + dY_j^2 + (angle_weight dtheta_j)^2   (m^2),
over every pair (mu_i, eps_k) of the given friction samples and the velocity-noise draws,
the executed velocity being v + L eps_k with L L^T the noise covariance. The draws are fixed
("common random numbers") so E is a deterministic function of v, and the optimiser, the
nominal plan and the robust plan are all scored on exactly the same samples.

Why it differs from the nominal plan: the slide is long when mu is low and short when mu is
high, so with a spread of mu the best single aim falls short of the goal (for a pure
translation exactly at goal * E[c] / E[c^2], c = mu_nominal / mu).
"""

from __future__ import annotations

import functools
from typing import TYPE_CHECKING

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jaxtyping import Array, Float

import slidejax._research._least_squares as lsq

from .._dynamics._simulate import SolverSettings, simulate
from .._plan._planner import Plan, _check_pose, plan

if TYPE_CHECKING:
    from .._body._body import Body


class RobustPlan(eqx.Module):
    """Result of `plan_robust`.

    **Fields:** `velocity` (the robust initial velocity, world frame); `nominal` (the `Plan`
    at the nominal body, the optimiser's start); `expected_error` and
    `nominal_expected_error` (E(v) of the module docstring, m^2, on the same samples;
    the first never exceeds the second); `improved`; `loss` (E before each optax step,
    then after each accepted Levenberg-Marquardt step); `mu_samples` (M,), `noise` (n, 3)
    (the executed-velocity perturbations); `final_poses` and `nominal_final_poses`
    (M, n, 3), where each sample comes to rest.
    """

    velocity: Float[Array, 3]
    nominal: Plan
    expected_error: Float[Array, ""]
    nominal_expected_error: Float[Array, ""]
    improved: bool
    loss: Float[Array, " k"]
    mu_samples: Float[Array, " m"]
    noise: Float[Array, "n 3"]
    final_poses: Float[Array, "m n 3"]
    nominal_final_poses: Float[Array, "m n 3"]


class _Objective(eqx.Module):
    body: Body
    goal: Float[Array, 3]
    start: Float[Array, 3]
    mus: Float[Array, " p"]  # one entry per (mu sample, noise draw) pair
    noise: Float[Array, "p 3"]
    weights: Float[Array, 3]
    settings: SolverSettings

    def residual(self, v):
        def one(mu, eps):
            traj = simulate(
                self.body.replace(mu=mu),
                v + eps,
                self.start,
                settings=self.settings,
                adjoint=diffrax.ForwardMode(),
            )
            return traj.final_pose

        pose = jax.vmap(one)(self.mus, self.noise)
        r = ((pose - self.goal) * self.weights).reshape(-1)
        return r, (r, pose)


def _noise_factor(velocity_noise) -> np.ndarray:
    """L with L L^T = covariance, from a (3,) standard deviation or a (3, 3) covariance."""
    arr = lsq.as_float_array(
        "velocity_noise", velocity_noise, "(3,) std or (3, 3) cov", lambda a: a.shape in ((3,), (3, 3))
    )
    if arr.shape == (3,):
        if np.any(arr < 0):
            raise ValueError(f"velocity_noise as a standard deviation must be >= 0, got {arr}")
        return np.diag(arr)
    if not np.allclose(arr, arr.T, rtol=1e-10, atol=1e-14):
        raise ValueError("velocity_noise as a covariance must be symmetric")
    lam, vecs = np.linalg.eigh(arr)
    if lam.min() < -1e-12 * max(lam.max(), 1e-300):
        raise ValueError(f"velocity_noise covariance must be positive semi-definite (eigenvalues {lam})")
    return vecs * np.sqrt(np.maximum(lam, 0.0))  # eigh rather than Cholesky: singular is fine


def plan_robust(
    body,
    goal,
    mu_samples=None,
    velocity_noise=None,
    optimizer: optax.GradientTransformation | None = None,
    steps: int = 200,
    n_noise: int = 32,
    key=None,
    start=(0.0, 0.0, 0.0),
    *,
    refine: bool = True,
    refine_steps: int = 20,
    angle_weight: float = 1.0,
    learning_rate: float = 0.05,
    nominal: Plan | None = None,
    settings: SolverSettings = SolverSettings(),
) -> RobustPlan:
    """Plan the initial velocity minimising the expected squared final-pose error.

    **Arguments:**
    - `body`, `goal`, `start`: as for `plan`; `body.mu` is the nominal friction.
    - `mu_samples`: (M,) friction coefficients to average over (None: only `body.mu`).
    - `velocity_noise`: None, a (3,) standard deviation or a (3, 3) covariance of the
      executed velocity (m/s, m/s, rad/s); `n_noise` Gaussian draws from `key` (a
      `jax.random.key` or an int seed; default seed 0), shared by every mu sample.
    - `optimizer`: an `optax.GradientTransformation` on the velocity; default Adam,
      cosine-decayed from `learning_rate` (m/s) over `steps`.
    - `refine`: finish with up to `refine_steps` Levenberg-Marquardt iterations on the
      stacked residuals (the objective is a sum of squares).
    - `angle_weight`: metres per radian in the error, see the module docstring.
    - `nominal`: a `Plan` to start from (default `plan(body, goal, start)`).

    **Returns:** a `RobustPlan`. Every optimiser iterate is scored on the same samples and
    the best is returned, so `expected_error <= nominal_expected_error` always holds
    (equality: the nominal velocity is returned when nothing beat it).

    Example:
    >>> rp = slidejax.plan_robust(body, (1.5, 2.0, 1.0), mu_samples=np.linspace(0.4, 0.6, 9))
    >>> rp.expected_error, rp.nominal_expected_error
    """
    _check_pose("goal", goal)
    _check_pose("start", start)
    if mu_samples is None:
        mus = np.asarray([float(body.mu)])
    else:
        mus = lsq.as_float_array("mu_samples", mu_samples, "(M,)", lambda a: a.ndim == 1 and a.size > 0)
        if np.any(mus <= 0):
            raise ValueError(f"mu_samples must all be > 0, got min {mus.min()}")
    if velocity_noise is None:
        eps = np.zeros((1, 3))
    else:
        if int(n_noise) < 1:
            raise ValueError(f"n_noise must be >= 1, got {n_noise}")
        factor = _noise_factor(velocity_noise)
        if key is None or isinstance(key, int):
            key = jax.random.key(0 if key is None else key)
        try:
            eps = np.asarray(jax.random.normal(key, (int(n_noise), 3), dtype=jnp.float64)) @ factor.T
        except (TypeError, ValueError):
            raise ValueError(f"key must be a jax.random.key(...) or an int seed, got {key!r}") from None
    optimizer = lsq.fit_settings(steps, refine_steps, angle_weight, optimizer, learning_rate)
    if nominal is None:
        nominal = plan(body, goal, start, settings=settings)
    elif not isinstance(nominal, Plan):
        raise ValueError(f"nominal must be a slidejax Plan or None, got {type(nominal).__name__}")

    m, n = len(mus), len(eps)
    objective = _Objective(
        body,
        jnp.asarray(goal, dtype=float),
        jnp.asarray(start, dtype=float),
        jnp.asarray(np.repeat(mus, n)),
        jnp.asarray(np.tile(eps, (m, 1))),
        jnp.array([1.0, 1.0, angle_weight]),
        settings,
    )
    evaluate_at = functools.partial(lsq.evaluate, problem=objective)
    v0 = np.asarray(nominal.velocity, dtype=np.float64)
    free = np.ones(3, dtype=bool)
    out0 = evaluate_at(v0)
    (_, v, out), history = lsq.descend(evaluate_at, v0, free, optimizer, int(steps), m * n, first=out0)
    if out is None:  # every evaluation non-finite: nothing to improve on
        v, out = v0, out0
    if refine and refine_steps > 0:
        v, out, _, more = lsq.levenberg_marquardt(evaluate_at, v, out, free, int(refine_steps), m * n)
        history += more
    error = float(np.sum(np.asarray(out[0]) ** 2)) / (m * n)
    error0 = float(np.sum(np.asarray(out0[0]) ** 2)) / (m * n)
    if not np.isfinite(error) or error > error0:  # the guarantee, explicit: never worse than nominal
        v, out, error = v0, out0, error0
    return RobustPlan(
        velocity=jnp.asarray(v),
        nominal=nominal,
        expected_error=jnp.asarray(error),
        nominal_expected_error=jnp.asarray(error0),
        improved=bool(error < error0),
        loss=jnp.asarray(history),
        mu_samples=jnp.asarray(mus),
        noise=jnp.asarray(eps),
        final_poses=out[2].reshape(m, n, 3),
        nominal_final_poses=out0[2].reshape(m, n, 3),
    )
