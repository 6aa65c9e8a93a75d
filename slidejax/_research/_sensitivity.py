"""Sensitivities of a slide: how the rest pose and stop time move with the velocity and mu.

Forward-mode (`jax.jacfwd` with `diffrax.ForwardMode`): four tangents (three velocity
components and mu) through one simulation, the stop event's moving end time included.
With a velocity covariance S the linearised rest-pose covariance is J S J^T,
J = d pose / d velocity: first-order propagation, accurate while the noise is small
against the velocity (the error is second order in the noise).
"""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from .._dynamics._simulate import SolverSettings, simulate
from .._plan._planner import Plan, _check_pose


class Sensitivity(eqx.Module):
    """Result of `sensitivity`.

    **Fields:** `velocity`, `start`; `final_pose`, `stop_time`, `status` of the slide;
    `d_pose_d_velocity` (3, 3), row i = pose component, column j = velocity component;
    `d_pose_d_mu` (3,); `d_stop_time_d_velocity` (3,); `d_stop_time_d_mu`; `pose_cov`
    (3, 3) = J S J^T when `velocity_cov` S was given, else None.
    """

    velocity: Float[Array, 3]
    start: Float[Array, 3]
    final_pose: Float[Array, 3]
    stop_time: Float[Array, ""]
    status: Int[Array, ""]
    d_pose_d_velocity: Float[Array, "3 3"]
    d_pose_d_mu: Float[Array, 3]
    d_stop_time_d_velocity: Float[Array, 3]
    d_stop_time_d_mu: Float[Array, ""]
    pose_cov: Float[Array, "3 3"] | None = None


@eqx.filter_jit
def _jacobians(body, velocity, start, settings):
    def slide(x):
        traj = simulate(body.replace(mu=x[3]), x[:3], start, settings=settings, adjoint=diffrax.ForwardMode())
        out = jnp.concatenate([traj.final_pose, traj.stop_time[None]])
        return out, (out, traj.status)

    x = jnp.concatenate([velocity, body.mu[None]])
    jac, (out, status) = jax.jacfwd(slide, has_aux=True)(x)
    return out, status, jac


def sensitivity(
    body,
    plan_or_velocity,
    start=(0.0, 0.0, 0.0),
    velocity_cov=None,
    *,
    settings: SolverSettings = SolverSettings(),
) -> Sensitivity:
    """Jacobians of the rest pose and stop time w.r.t. the initial velocity and mu.

    **Arguments:**
    - `body`: a `Body`.
    - `plan_or_velocity`: a `Plan` (its `velocity` is used) or (Xd, Yd, w) world frame.
    - `start`: the start pose the slide begins from (a `Plan` does not store it).
    - `velocity_cov`: optional (3, 3) covariance of the executed velocity; gives `pose_cov`.

    **Returns:** a `Sensitivity`.

    Example:
    >>> s = slidejax.sensitivity(body, p, velocity_cov=np.diag([0.01, 0.01, 0.05]) ** 2)
    >>> np.sqrt(np.diag(s.pose_cov))  # one-sigma rest-pose spread, m, m, rad
    """
    velocity = plan_or_velocity.velocity if isinstance(plan_or_velocity, Plan) else plan_or_velocity
    try:
        v = np.asarray(velocity, dtype=np.float64)
    except (TypeError, ValueError):
        v = None
    if v is None or v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f"plan_or_velocity must be a Plan or 3 finite numbers (Xd, Yd, w), got {velocity!r}")
    _check_pose("start", start)
    cov = None
    if velocity_cov is not None:
        try:
            cov = np.asarray(velocity_cov, dtype=np.float64)
        except (TypeError, ValueError):
            cov = None
        if cov is None or cov.shape != (3, 3) or not np.all(np.isfinite(cov)):
            raise ValueError(f"velocity_cov must be a finite (3, 3) covariance matrix, got {velocity_cov!r}")
        if not np.allclose(cov, cov.T, rtol=1e-10, atol=1e-14):
            raise ValueError("velocity_cov must be symmetric")
        lam = np.linalg.eigvalsh(cov)
        if lam.min() < -1e-12 * max(lam.max(), 1e-300):
            raise ValueError(f"velocity_cov must be positive semi-definite (eigenvalues {lam})")
    start_a = jnp.asarray(start, dtype=float)
    out, status, jac = _jacobians(body, jnp.asarray(v), start_a, settings)
    j_v = jac[:3, :3]
    return Sensitivity(
        velocity=jnp.asarray(v),
        start=start_a,
        final_pose=out[:3],
        stop_time=out[3],
        status=status,
        d_pose_d_velocity=j_v,
        d_pose_d_mu=jac[:3, 3],
        d_stop_time_d_velocity=jac[3, :3],
        d_stop_time_d_mu=jac[3, 3],
        pose_cov=None if cov is None else j_v @ jnp.asarray(cov) @ j_v.T,
    )
