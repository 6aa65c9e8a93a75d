"""Shooting residuals: what the root finders drive to zero (paper section III).

The problem is invariant under rigid motions of the plane, so every residual is posed from
the origin: the goal is expressed in the start frame (`to_start_frame`), and the planned
translational velocity is rotated back to the world frame (`velocity_to_world`).

- `EventResidual` (default): unknowns s = (Xd0, Yd0, w0); the simulation ends at the stop
  event and the residual is final pose - goal.
- `BoundaryValueResidual`: the paper's two-point boundary-value form, eqs. (13)-(18):
  s = (Xd0, Yd0, w0, T_f), time rescaled t = tau T_f, residual
  [X(1) - Xf, Y(1) - Yf, theta(1) - thetaf, Xd(1)].

Both return the residual divided by its tolerance, so that metres, radians and m/s are
comparable inside one norm, and "converged" means max |residual| <= 1.
"""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from ._dynamics import SolverSettings, accelerations, integrate, simulate, status_of
from ._status import SimulationStatus


def rotation(theta):
    c, s = jnp.cos(theta), jnp.sin(theta)
    return jnp.array([[c, -s], [s, c]])


def to_start_frame(goal, start) -> Float[Array, 3]:
    """The goal pose seen from the start pose (start frame at the origin)."""
    d = rotation(start[2]).T @ (goal[:2] - start[:2])
    return jnp.concatenate([d, goal[2:3] - start[2:3]])


def velocity_to_world(v_local, start) -> Float[Array, 3]:
    return jnp.concatenate([rotation(start[2]) @ v_local[:2], v_local[2:3]])


def velocity_to_start_frame(v_world, start) -> Float[Array, 3]:
    return jnp.concatenate([rotation(start[2]).T @ v_world[:2], v_world[2:3]])


class Tolerance(eqx.Module):
    """When a plan counts as landed: |pose error| <= (position m, angle rad), and for the
    boundary-value form |Xd(1)| <= velocity (m/s)."""

    position: float = 1e-6
    angle: float = 1e-6
    velocity: float = 1e-6

    def pose_scale(self):
        return jnp.array([self.position, self.position, self.angle])


class EventResidual(eqx.Module):
    """Final pose at the stop event minus the goal, unknowns (Xd0, Yd0, w0)."""

    settings: SolverSettings = SolverSettings()
    n_unknowns = 3

    def __call__(self, s, args):
        """`args` = (body, goal in the start frame, Tolerance); returns (scaled residual, ok)."""
        body, goal, tol = args
        traj = simulate(body, s, settings=self.settings, adjoint=diffrax.ForwardMode())
        r = (traj.final_pose - goal) / tol.pose_scale()
        return r, traj.status == SimulationStatus.STOPPED

    def velocity(self, s):
        return s[:3]

    def unknowns(self, velocity, stop_time):
        return velocity


class BoundaryValueResidual(eqx.Module):
    """The paper's eqs. (13)-(18), unknowns (Xd0, Yd0, w0, T_f).

    Past the stop the pose no longer depends on T_f and Xd(1) = 0, so the paper's residual
    goes flat in T_f and Newton's Jacobian turns singular. We integrate eq. (13) with the
    stop event still armed and, when the body stops at t_s < T_f, continue the fourth
    component linearly: Xd(1) := Xd(t_s) + Xdd(t_s) (T_f - t_s). That is exactly Xd(1)
    before the stop, continuous and once differentiable across it, and it keeps a slope
    Xdd(t_s) in T_f beyond it, so Newton is pulled back to T_f = (extrapolated) stop time.
    """

    settings: SolverSettings = SolverSettings()
    n_unknowns = 4

    def __call__(self, s, args):
        body, goal, tol = args
        tf = jnp.maximum(s[3], 1e-9)  # the rescaled time runs forward only
        state0 = jnp.concatenate([jnp.zeros(3), s[:3]])
        sol = integrate(
            body, state0, 1.0, time_scale=tf, settings=self.settings, adjoint=diffrax.ForwardMode()
        )
        end = sol.ys[-1]
        tau_end = sol.ts[-1]
        xd1 = end[3] + accelerations(body, end)[0] * tf * (1.0 - tau_end)
        r = jnp.concatenate([(end[:3] - goal) / tol.pose_scale(), (xd1 / tol.velocity)[None]])
        code = status_of(sol, end)
        ok = (code == SimulationStatus.STOPPED) | (code == SimulationStatus.NOT_STOPPED)
        return r, ok

    def velocity(self, s):
        return s[:3]

    def unknowns(self, velocity, stop_time):
        return jnp.concatenate([velocity, jnp.reshape(stop_time, (1,))])
