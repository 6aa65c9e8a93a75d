"""A step-size controller for a slide to rest.

Coulomb friction depends only on the direction of the velocity, and near the stop the
motion is self-similar in the time left: the direction of (v, w L) settles like a power of
it, so the step an error tolerance allows is a fixed share of the time left. diffrax's
integral controller proposes the next step from the last one as if the problem were
stationary; here the needed step shrinks by that share every step, so about every other
step is rejected.

`StopApproach` wraps a `diffrax.PIDController` and predicts the stop after each accepted
step from the secant of the speed S over it, t* = t1 + S1 (t1 - t0) / (S0 - S1). Then:
- **the proposal keeps its share of the time left**: it is scaled by (t* - t1) / (t* - t0),
  the shrinking of the time left over the step just taken (no more reject-accept cycles);
- **no step lands past the stop**: the next step may take at most `fraction` of t* - t1,
  because past the stop the friction flips and the step would be rejected;
- optionally (`weighted`) **velocity errors count in units of the landing**: weighted by
  the share of the initial speed left, S / S0. A velocity error dv at speed S moves the
  final pose by about dv S / (mu g) (it persists until the stop, S / (mu g) later), so at
  S = S0 the control is diffrax's own, and later the same tolerance buys the same accuracy
  of the landing instead of ever more in a tail that moves the body by S^2 / (2 mu g).
  The velocities near the stop are then loose (~1e-4): for planning, not for reading them.

It also estimates the **landing error** of the final pose: each accepted step's local error
moves the end of the slide by about |e_pose| + |e_velocity| x (time left), the velocity error
persisting until the stop; the sum over the steps is carried in the controller's state
(`landing_error`). With `landing_control` the steps are chosen on that measure instead of
diffrax's norm: each step may move the landing by about `atol` (the certifying re-simulation
of the planner, `_certify`).

The controller only chooses steps, so (like diffrax's own) it carries no gradient: the
derivatives of a solution are those of its discretisation.
"""

from __future__ import annotations

from collections.abc import Callable

import diffrax
import equinox as eqx
import jax.numpy as jnp
from jax import lax


class StopApproach(diffrax.AbstractAdaptiveStepSizeController):
    """`controller` with its steps kept to the shrinking time left and short of the stop.

    **Arguments:**
    - `controller`: the `diffrax.PIDController` whose proposals are used and capped.
    - `speed`: `speed(y, args)`, the scalar that reaches zero at the stop; the state is
      (pose (3), velocity (3)).
    - `fraction`: share of the predicted time left that one step may take (0 < f < 1).
    - `weighted`: weight the velocity errors by S / S0 (False: the plain error norm).
      Only for uses that need the final pose, not the velocities near the stop.
    - `time_scale(args)`: real seconds per unit of the solver's time (1 unless rescaled).
    - `landing_control`: choose the steps on their landing error (see the module).
    """

    controller: diffrax.PIDController
    speed: Callable = eqx.field(static=True)
    fraction: float = 0.8
    weighted: bool = eqx.field(default=False, static=True)
    time_scale: Callable | None = eqx.field(default=None, static=True)
    landing_control: bool = eqx.field(default=False, static=True)

    # diffrax's AbstractVars, read through to the wrapped controller (as diffrax's own
    # ClipStepSizeController does); equinox allows a property where pyright does not
    @property
    def rtol(self):  # pyright: ignore[reportIncompatibleVariableOverride]
        return self.controller.rtol

    @property
    def atol(self):  # pyright: ignore[reportIncompatibleVariableOverride]
        return self.controller.atol

    @property
    def norm(self):  # pyright: ignore[reportIncompatibleMethodOverride]
        return self.controller.norm

    def __check_init__(self):
        if not 0.0 < self.fraction < 1.0:
            raise ValueError(f"stop_approach fraction must be in (0, 1) (got {self.fraction})")

    def wrap(self, direction):
        return eqx.tree_at(lambda c: c.controller, self, self.controller.wrap(direction))

    def init(self, terms, t0, t1, y0, dt0, args, func, error_order):
        t1, inner = self.controller.init(terms, t0, t1, y0, dt0, args, func, error_order)
        # (inner state, initial speed, landing error so far, last time left to the stop)
        landing = jnp.zeros(3, dtype=jnp.result_type(y0))
        return t1, (inner, lax.stop_gradient(self.speed(y0, args)), landing, jnp.asarray(_FAR, landing.dtype))

    def adapt_step_size(self, t0, t1, y0, y1_candidate, args, y_error, error_order, controller_state):
        assert y_error is not None  # the adaptive solvers' error estimate, of the 6-state
        inner, s_ref, landing, left_before = controller_state
        s0, s1 = self.speed(y0, args), self.speed(y1_candidate, args)
        drop = s0 - s1
        decelerating = (drop > 0) & (s1 > 0)
        left = jnp.where(decelerating, s1 * (t1 - t0) / jnp.where(decelerating, drop, 1.0), jnp.inf)
        # A velocity error persists until the stop: it moves the landing by itself x time left.
        scale = 1.0 if self.time_scale is None else self.time_scale(args)
        persists = jnp.where(decelerating, left, left_before) * scale
        moved = lax.stop_gradient(jnp.abs(y_error[:3]) + jnp.abs(y_error[3:]) * persists)
        if self.landing_control:
            # the inner controller divides by atol + rtol |y|: hand it moved / atol instead
            c = self.controller
            tol = c.atol + c.rtol * jnp.maximum(jnp.abs(y0[:3]), jnp.abs(y1_candidate[:3]))
            y_error = jnp.concatenate([moved * lax.stop_gradient(tol) / c.atol, jnp.zeros_like(y_error[3:])])
        elif self.weighted:
            share = jnp.minimum(1.0, jnp.maximum(s0, s1) / jnp.where(s_ref > 0, s_ref, 1.0))
            y_error = jnp.concatenate([y_error[:3], lax.stop_gradient(share) * y_error[3:]])
        keep, next_t0, next_t1, made_jump, inner, result = self.controller.adapt_step_size(
            t0, t1, y0, y1_candidate, args, y_error, error_order, inner
        )
        landing = landing + jnp.where(keep, moved, 0.0)
        left_before = lax.stop_gradient(jnp.where(keep & decelerating, left, left_before))
        # Only an accepted, decelerating step predicts the stop; otherwise keep the proposal.
        usable = keep & decelerating
        left = jnp.where(usable, left, jnp.inf)
        # The step the error allowed was a share of the time left then; keep that share.
        shrink = jnp.where(usable, left / jnp.where(usable, left + (t1 - t0), 1.0), 1.0)
        next_t1 = next_t0 + lax.stop_gradient(shrink) * (next_t1 - next_t0)
        cap = lax.stop_gradient(next_t0 + self.fraction * left)
        state = (inner, s_ref, landing, left_before)
        return keep, next_t0, jnp.minimum(next_t1, cap), made_jump, state, result


# The time left before a first decelerating step has predicted it: large, so that an early
# velocity error counts fully (finite: 0 x it stays 0).
_FAR = 1e30
