"""Shooting residuals: what the root finders drive to zero (paper section III).

The problem is invariant under rigid motions of the plane, so every residual is posed from
the origin: the goal is expressed in the start frame (`_frames.to_start_frame`), and the
planned translational velocity is rotated back to the world frame (`_frames.velocity_to_world`).

- `EventResidual` (default): unknowns s = (Xd0, Yd0, w0); the simulation ends at the stop
  event and the residual is final pose - goal.
- `BoundaryValueResidual`: the paper's two-point boundary-value form, eqs. (13)-(18):
  s = (Xd0, Yd0, w0, T_f), time rescaled t = tau T_f, residual
  [X(1) - Xf, Y(1) - Yf, theta(1) - thetaf, S(1)], S the speed (eq. 18 has Xd(1); see
  the class for why the speed, and how the residual continues past the stop).

Both return the residual divided by its tolerance, so that metres, radians and m/s are
comparable inside one norm, and "converged" means max |residual| <= 1, with a `Shot` as
auxiliary output: the simulation behind the residual (did it stop cleanly, the final pose,
the stop time, the solver steps), so that the planner's landing check can read the
simulation of the returned velocity instead of running it again.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import diffrax
import equinox as eqx
import jax.numpy as jnp

from .._dynamics._simulate import SolverSettings, accelerations, integrate, simulate, speed, status_of
from .._status import SimulationStatus
from ._formulation import AbstractResidual, Shot


class Tolerance(eqx.Module):
    """When a plan counts as landed: |pose error| <= (position m, angle rad), and for the
    boundary-value form |Xd(1)| <= velocity (m/s)."""

    position: float = 1e-6
    angle: float = 1e-6
    velocity: float = 1e-6

    def pose_scale(self):
        return jnp.array([self.position, self.position, self.angle])


class EventResidual(AbstractResidual):
    """Final pose at the stop event minus the goal, unknowns (Xd0, Yd0, w0)."""

    settings: SolverSettings = SolverSettings()
    n_unknowns: ClassVar[int] = 3

    def __call__(self, s, args):
        """`args` = (body, goal in the start frame, Tolerance); returns (scaled residual, Shot)."""
        body, goal, tol = args
        traj = simulate(body, s, settings=self.settings, adjoint=diffrax.ForwardMode())
        r = (traj.final_pose - goal) / tol.pose_scale()
        shot = Shot(
            ok=traj.status == SimulationStatus.STOPPED,
            pose=traj.final_pose,
            stop_time=traj.stop_time,
            steps=traj.steps,
        )
        return r, shot

    def unknowns(self, velocity, stop_time):
        return velocity


class BoundaryValueResidual(AbstractResidual):
    """The paper's two-point boundary-value form, eqs. (13)-(18), unknowns (Xd0, Yd0, w0, T_f).

    The fourth condition says the body is at rest at T_f. Eq. (18) writes it Xd(1) = 0, but
    Xd also vanishes whenever the path turns through the Y direction while the body still
    slides and spins, and those are spurious roots: a body sent mostly along Y (or along a
    curve that turns) passes the goal pose with Xd = 0 and does not stop there. So by
    default (`terminal="speed"`) the condition is on the speed S = sqrt(Xd^2 + Yd^2 + L^2 w^2)
    of the stop event (the paper's own stop criterion, Sec. II), which is positive until the
    stop; `terminal="x_velocity"` is eq. (18) as printed.

    Past the stop the pose no longer depends on T_f, so a residual taken at tau = 1 goes flat
    in T_f and Newton's Jacobian turns singular. We integrate eq. (13) with the stop event
    still armed and, when the body stops at t_s < T_f, continue the fourth component
    linearly in time: q(1) := q(t_s) + q'(t_s) (T_f - t_s), q = S or Xd. That is exactly q(1)
    before the stop, continuous and once differentiable across it, and beyond it keeps the
    slope q'(t_s) in T_f (for S, minus about mu g), so Newton is pulled back to the
    extrapolated stop time, within about stop_speed / (mu g) of the stop event.

    The fourth component is a velocity at tau = 1, so this form never weights the errors
    for the landing (`SolverSettings.landing_errors`): that loosens the velocity tolerance
    near the stop, where this residual needs it.
    """

    settings: SolverSettings = SolverSettings()
    terminal: str = eqx.field(static=True, default="speed")
    n_unknowns: ClassVar[int] = 4

    def __check_init__(self):
        if self.terminal not in ("speed", "x_velocity"):
            raise ValueError(f"terminal must be 'speed' or 'x_velocity' (eq. 18), got {self.terminal!r}")

    def __call__(self, s, args):
        body, goal, tol = args
        tf = jnp.maximum(s[3], 1e-9)  # the rescaled time runs forward only
        state0 = jnp.concatenate([jnp.zeros(3), s[:3]])
        settings = dataclasses.replace(self.settings, landing_errors=False)
        sol = integrate(body, state0, 1.0, time_scale=tf, settings=settings, adjoint=diffrax.ForwardMode())
        assert sol.ts is not None and sol.ys is not None  # SaveAt(t1=True)
        end = sol.ys[-1]
        past_stop = tf * (1.0 - sol.ts[-1])  # T_f - t_s, or 0 when it has not stopped
        acc = accelerations(body, end)
        if self.terminal == "speed":
            q = jnp.maximum(speed(body, end), 1e-300)  # >= stop_speed when the event fires
            rate = jnp.vdot(end[3:5], acc[:2]) + body.inertia / body.mass * end[5] * acc[2]
            q1 = q + rate / q * past_stop
        else:
            q1 = end[3] + acc[0] * past_stop
        r = jnp.concatenate([(end[:3] - goal) / tol.pose_scale(), (q1 / tol.velocity)[None]])
        code = status_of(sol, end)
        ok = (code == SimulationStatus.STOPPED) | (code == SimulationStatus.NOT_STOPPED)
        shot = Shot(ok=ok, pose=end[:3], stop_time=tf * sol.ts[-1], steps=sol.stats["num_accepted_steps"])
        return r, shot

    def unknowns(self, velocity, stop_time):
        return jnp.concatenate([velocity, jnp.reshape(stop_time, (1,))])
