"""The automatic initial guess of the planner, and the closed-form model Jacobian.

Both start from the decoupled closed forms of a pure slide and a pure spin (paper Sec. V
uses the same physics for its guesses); the guess then corrects them with a few
simulations (`rescale`), and `model_jacobian` differentiates them.
"""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, Int

from .._dynamics._simulate import SolverSettings, simulate
from .._frames import rotate


def _spin_deceleration(body):
    """alpha = mu g (int rho |r| dA) / I: angular deceleration of a pure spin about the COM."""
    moment = jnp.sum(body.node_mass * jnp.sqrt(jnp.sum(body.nodes**2, axis=-1)))
    return body.mu * body.g * moment / body.inertia


ROUNDS = 2  # guess rounds of the automatic guess


def initial_guess(body, goal_local, settings: SolverSettings = SolverSettings(), rounds: int = ROUNDS):
    """Physics-based guess in the start frame: (velocity, stop time, ode solves).

    Start from the decoupled closed forms: pure translation stops after v^2 / (2 mu g), so
    v = sqrt(2 mu g d) toward the goal; a pure spin stops after w^2 / (2 alpha). Spinning
    and sliding share the friction, so each travels further than alone and the path bends:
    `rounds` times, simulate, then turn the velocity by the angle between the reached and
    the wanted displacement and rescale speed and spin by the square root of the wanted
    over the reached distance and angle. Coulomb friction has no velocity scale, so scaling
    every velocity by k scales the path by k^2 (and time by k): the square root is that
    law, not a tuned step, and needs no clipping.

    Newton (event form) converged from this guess on every one of 10 000 random goals
    (0.05-3 m, -3..3 rad, mu 0.2-1, the paper's four bodies), and from the closed forms
    alone (`rounds=0`) on all of 900, with one iteration more on average.
    """
    v0, stop_time = closed_form(body, goal_local)

    def scan_round(carry, _):
        velocity, _ = carry
        traj = simulate(body, velocity, settings=settings, adjoint=diffrax.ForwardMode())  # no gradient here
        out = rescale(goal_local, velocity, traj.final_pose, traj.stop_time)
        return out, (velocity, traj.final_pose, traj.steps.astype(jnp.int32))

    # One compiled copy of the simulation serves every round.
    (velocity, stop_time), (tried, reached, steps) = jax.lax.scan(scan_round, (v0, stop_time), None, rounds)
    velocity = jnp.where(jnp.all(jnp.isfinite(velocity)), velocity, 0.0)
    return GuessRounds(velocity, stop_time, rounds, tried, reached, steps)


def closed_form(body, goal_local):
    """The decoupled closed forms of `initial_guess`: (velocity, stop time), start frame."""
    d = goal_local[:2]
    dist = jnp.sqrt(jnp.sum(d**2))
    direction = jnp.where(dist > 0, d / jnp.where(dist > 0, dist, 1.0), jnp.array([1.0, 0.0]))
    v = jnp.sqrt(2 * body.mu * body.g * dist) * direction
    dth = goal_local[2]
    alpha = _spin_deceleration(body)
    w = jnp.sign(dth) * jnp.sqrt(2 * alpha * jnp.abs(dth))
    stop_time = jnp.maximum(jnp.sqrt(jnp.sum(v**2)) / (body.mu * body.g), jnp.abs(w) / alpha)
    return jnp.concatenate([v, w[None]]), stop_time


def _ratio(want, got):
    ok = (jnp.abs(got) > 0) & (jnp.sign(got) == jnp.sign(want)) & (jnp.abs(want) > 0)
    return jnp.sqrt(jnp.where(ok, want / jnp.where(ok, got, 1.0), 1.0))


def rescale(goal_local, velocity, reached, stop_time):
    """One round of `initial_guess`: turn and rescale `velocity`, which slid to `reached`."""
    d, dth = goal_local[:2], goal_local[2]
    dist = jnp.sqrt(jnp.sum(d**2))
    got = jnp.sqrt(jnp.sum(reached[:2] ** 2))
    turn = jnp.arctan2(reached[0] * d[1] - reached[1] * d[0], jnp.dot(reached[:2], d))
    turn = jnp.where((got > 0) & (dist > 0), turn, 0.0)
    scale, spin = _ratio(dist, got), _ratio(dth, reached[2])
    v = scale * rotate(velocity[:2], turn)
    return jnp.concatenate([v, (velocity[2] * spin)[None]]), stop_time * jnp.maximum(scale, spin)


class GuessRounds(eqx.Module):
    """The automatic guess and what its rounds simulated: `velocity`, `stop_time`, `rounds`
    (initial-value problems spent), the velocities each round simulated, `tried`, and the
    final poses they `reached` (secant pairs for Broyden), and the ODE `steps` of each
    round."""

    velocity: Float[Array, 3]
    stop_time: Float[Array, ""]
    rounds: int = eqx.field(static=True)
    tried: Float[Array, "r 3"]
    reached: Float[Array, "r 3"]
    steps: Int[Array, " r"]

    def __iter__(self):
        # `v, t, rounds = initial_guess(...)` as before
        return iter((self.velocity, self.stop_time, self.rounds))

    def __getitem__(self, i):
        return tuple(self)[i]


def model_jacobian(body, velocity) -> Float[Array, "3 3"]:
    """d(final pose)/d(velocity) of the decoupled closed forms, start frame: no simulation.

    A slide alone (v, w = 0) ends after t_s = |v| / (mu g) at v |v| / (2 mu g), so
    d/dv = (t_s / 2)(I + v^ v^T); a small spin during it decays like the speed (torque about
    -mu g w I / |v|), turning by w t_s / 2. A spin alone ends after t_w = |w| / alpha at
    w |w| / (2 alpha), d/dw = t_w; a small slide during it moves by v t_w / 2. Each block
    takes the larger of its two limits; the coupling is left to the secant updates.
    """
    v, w = velocity[:2], velocity[2]
    speed = jnp.sqrt(jnp.sum(v**2))
    t_s = speed / (body.mu * body.g)
    t_w = jnp.abs(w) / _spin_deceleration(body)
    unit = jnp.where(speed > 0, v / jnp.where(speed > 0, speed, 1.0), 0.0)
    jxy = 0.5 * jnp.maximum(t_s, t_w) * jnp.eye(2) + 0.5 * t_s * jnp.outer(unit, unit)
    jth = jnp.maximum(t_w, 0.5 * t_s)
    return jnp.zeros((3, 3)).at[:2, :2].set(jxy).at[2, 2].set(jth)
