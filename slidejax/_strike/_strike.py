"""From a planned velocity to the strike that produces it: where to hit the body, and how hard.

An impulse P applied at rest at a boundary point c (body frame, from the COM) gives
v = P / m and w = (c x P) / I. A planned (v, w) therefore fixes P = m v, and c must lie on
the line of action parallel to v at signed distance d = I w / (m |v|) from the COM
(c x u = d, u = v / |v|). A point striker with friction coefficient mu_s pushes only
within its friction cone, half-angle atan(mu_s), about the inward normal; at a vertex
about the vertex's normal cone (between its two edges' normals). Among the line's
crossings of the boundary where the impulse points into the body, the one with the widest
margin (cone half-angle minus the impulse's deviation from the cone's axis) is chosen.

Everything traced takes a `Boundary` (see `_boundary.py`) and works under `jit`/`vmap`;
`plan_strike` is the Python-boundary entry point with readable reasons.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from .._body._boundary import Boundary, boundary_at, build_boundary
from .._frames import rotate, unrotate
from .._status import _Coded

EDGE, VERTEX, NO_FEATURE = 0, 1, -1


class StrikeStatus(_Coded):
    FEASIBLE = 0
    PURE_SPIN = 1
    OUT_OF_REACH = 2
    OUTSIDE_CONE = 3
    PLAN_FAILED = 4
    NO_MOTION = 5
    NEAREST = 6

    @classmethod
    def _messages(cls):
        return {
            cls.FEASIBLE: "feasible: the impulse at this contact produces the planned velocity",
            cls.PURE_SPIN: "infeasible: a pure spin (v = 0) needs a couple; no single impulse makes one",
            cls.OUT_OF_REACH: "infeasible: spin too high for this shape; the line of action misses the body",
            cls.OUTSIDE_CONE: "infeasible: the impulse is outside the striker's cone at every contact",
            cls.PLAN_FAILED: "infeasible: the velocity plan did not converge",
            cls.NO_MOTION: "nothing to do: the goal is the start pose (zero impulse)",
            cls.NEAREST: "nearest feasible strike: see pose_error for how far it lands from the goal",
        }


class Strike(eqx.Module):
    """A strike: an impulse applied at a boundary point of the resting body.

    **Fields:** `point` (2,) the contact in the body frame (from the COM), `point_world` (2,)
    the same at the start pose; `feature` (2,) int, (kind, index): kind 0 = edge, 1 =
    vertex, -1 = no contact, index into the body's union boundary (`strike_boundary`);
    `feature_name` reads it as ("edge", i) / ("vertex", j). `impulse` (2,) world frame, N s;
    `direction` (2,) its unit vector in the body frame; `magnitude` its norm; `angle` (rad)
    the impulse's signed (counter-clockwise) angle from the inward normal (at a vertex from
    the bisector of its normal cone); `margin` (rad) how far inside the striker's cone it
    lies (< 0: outside); `offset` d (m), the signed distance of the line of action from the
    COM; `feasible`, `status` (a `StrikeStatus` code) and `reason`, a sentence with the
    numbers (only from `plan_strike`). With no contact `point` and `angle` are NaN.

    As arrays (under `vmap`) every field gains a leading axis; `feature[..., 0]` and
    `feature[..., 1]` are then the kinds and indices.
    """

    point: Float[Array, 2]
    point_world: Float[Array, 2]
    feature: Int[Array, 2]
    impulse: Float[Array, 2]
    direction: Float[Array, 2]
    magnitude: Float[Array, ""]
    angle: Float[Array, ""]
    margin: Float[Array, ""]
    offset: Float[Array, ""]
    feasible: Bool[Array, ""]
    status: Int[Array, ""]
    reason: str = eqx.field(static=True, default="")

    @property
    def feature_name(self) -> tuple[str, int] | None:
        kind, index = (int(x) for x in np.asarray(self.feature))
        return None if kind == NO_FEATURE else ("edge" if kind == EDGE else "vertex", index)

    @property
    def message(self):
        return StrikeStatus.describe(self.status)


def strike_boundary(body) -> Boundary:
    """The union boundary of `body`'s outlines (body frame), where a striker can touch it."""
    if len(body.outlines) == 0:
        raise ValueError(
            "this body has no outline to strike; give Body.points(..., outline=...) the shape of the object"
        )
    return build_boundary([np.asarray(o) for o in body.outlines])


def wrap(a):
    """Angle wrapped into (-pi, pi]."""
    return jnp.arctan2(jnp.sin(a), jnp.cos(a))


def inward_angle(e):
    """Angle of the inward normal (-e_y, e_x) of edge vectors e (material on the left)."""
    return jnp.arctan2(e[..., 0], -e[..., 1])


def cross(a, b):
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _strike_for_velocity(
    body,
    boundary: Boundary,
    velocity,
    start,
    striker_friction,
    contact_tol: float | Array = 1e-6,
    angle_tol: float | Array = 1e-6,
    still_speed: float | Array = 0.0,
) -> Strike:
    """Traceable core of `strike_for_velocity`."""
    velocity, start = jnp.asarray(velocity, dtype=float), jnp.asarray(start, dtype=float)
    vb, w = unrotate(velocity[:2], start[2]), velocity[2]
    speed = jnp.sqrt(jnp.sum(vb**2))
    lgyr = jnp.sqrt(body.inertia / body.mass)
    no_motion = (speed == 0) & (w == 0)
    # |d| > 1e9 L: the line of action is at infinity for every practical purpose.
    pure_spin = ~no_motion & (w != 0) & ((speed <= still_speed) | (speed <= 1e-9 * lgyr * jnp.abs(w)))
    safe = jnp.where(pure_spin | no_motion, 1.0, speed)
    u = jnp.where(pure_spin | no_motion, jnp.array([1.0, 0.0]), vb / safe)
    d = jnp.where(pure_spin | no_motion, jnp.inf * jnp.sign(w), body.inertia * w / (body.mass * safe))
    a, e = boundary.starts, boundary.ends - boundary.starts
    den = cross(e, u)
    t = (d - cross(a, u)) / jnp.where(den != 0, den, 1.0)  # (a + t e) x u = d
    hit = (den != 0) & (t >= -1e-12) & (t <= 1 + 1e-12) & ~pure_spin & ~no_motion
    t = jnp.clip(t, 0.0, 1.0)
    c = a + t[:, None] * e
    length = jnp.sqrt(jnp.sum(e**2, axis=-1))
    phi = inward_angle(e)
    idx = jnp.arange(len(t))
    vert = jnp.where(
        t * length <= contact_tol, idx, jnp.where((1 - t) * length <= contact_tol, boundary.next, -1)
    )
    at_vertex = vert >= 0
    v = jnp.maximum(vert, 0)
    alpha = jnp.arctan(striker_friction)
    mid = jnp.where(at_vertex, phi[boundary.prev[v]] + 0.5 * boundary.turn[v], phi)
    half = jnp.where(at_vertex, 0.5 * jnp.abs(boundary.turn[v]), 0.0) + alpha
    dev = wrap(jnp.arctan2(u[1], u[0]) - mid)
    valid = hit & (jnp.abs(dev) < 0.5 * jnp.pi)  # the impulse points into the body
    score = jnp.where(valid, half - jnp.abs(dev), -jnp.inf)
    best = jnp.argmax(score)
    found = valid[best]
    margin = score[best]
    feasible = (found & (margin >= -angle_tol)) | no_motion
    status = jnp.select(
        [no_motion, pure_spin, ~found, feasible],
        [StrikeStatus.NO_MOTION, StrikeStatus.PURE_SPIN, StrikeStatus.OUT_OF_REACH, StrikeStatus.FEASIBLE],
        StrikeStatus.OUTSIDE_CONE,
    )
    point = jnp.where(found, c[best], jnp.nan)
    feature = jnp.where(
        found,
        jnp.where(at_vertex[best], jnp.stack([VERTEX, vert[best]]), jnp.stack([EDGE, best])),
        NO_FEATURE,
    )
    impulse = body.mass * velocity[:2]
    return _placed(
        point,
        start,
        feature,
        impulse=impulse,
        direction=u,
        magnitude=jnp.sqrt(jnp.sum(impulse**2)),
        angle=jnp.where(found, dev[best], jnp.nan),
        margin=margin,
        offset=d,
        feasible=feasible,
        status=status.astype(jnp.int32),
    )


def _placed(point, start, feature, **fields) -> Strike:
    """A `Strike` at body-frame `point`, placed in the world by the start pose."""
    return Strike(
        point=point,
        point_world=start[:2] + rotate(point, start[2]),
        feature=feature.astype(jnp.int32),
        **fields,
    )


def strike_velocity(body, strike: Strike, start=(0.0, 0.0, 0.0)) -> Float[Array, 3]:
    """World-frame (Xd, Yd, w) that `strike` gives the resting body: P / m and (c x P) / I."""
    start = jnp.asarray(start, dtype=float)
    r = strike.point_world - start[:2]
    return jnp.concatenate([strike.impulse / body.mass, (cross(r, strike.impulse) / body.inertia)[None]])


_strike_jit = eqx.filter_jit(_strike_for_velocity)


def strike_for_velocity(
    body,
    boundary: Boundary,
    velocity,
    start=(0.0, 0.0, 0.0),
    striker_friction=0.0,
    contact_tol=1e-6,
    angle_tol=1e-6,
    still_speed=0.0,
) -> Strike:
    """The strike that gives the resting `body` at pose `start` the world-frame `velocity`.

    **Arguments:** `boundary` from `strike_boundary(body)`; `striker_friction` mu_s >= 0;
    a crossing within `contact_tol` (m) of a vertex uses the vertex's cone; the strike is
    feasible when its margin is >= -`angle_tol` (rad); a spinning velocity whose speed is
    at most `still_speed` counts as a pure spin (`plan_strike` passes sqrt(2 mu g tol), the
    speed whose slide, v^2 / (2 mu g), is below the plan's position tolerance: a planner
    leaves such a speed undetermined).

    **Returns:** a `Strike` (its `reason` empty; `StrikeStatus.describe(strike.status)`
    reads the code). Compiled once per body shape; works under `jit` and `vmap`.
    """
    numbers = (velocity, start, striker_friction, contact_tol, angle_tol, still_speed)
    return _strike_jit(body, boundary, *(jnp.asarray(x, dtype=float) for x in numbers))


def describe_strike(body, boundary: Boundary, strike: Strike, striker_friction: float) -> str:
    """The reason, with the numbers, for one concrete strike."""
    code = StrikeStatus(int(strike.status))
    if code == StrikeStatus.OUT_OF_REACH:
        d = float(strike.offset)
        u = np.asarray(strike.impulse) / float(strike.magnitude)
        proj = np.asarray(cross(boundary.starts, jnp.asarray(u)))  # offsets of the vertices' lines
        reach = proj.max() if d > 0 else -proj.min()
        return (
            f"spin too high for this shape: |d| = {abs(d):.3g} m exceeds the body's reach of {reach:.3g} m "
            "on that side (the impulse's line of action, d = I w / (m |v|) from the COM, misses the body); "
            "plan less spin or more speed, or use nearest=True"
        )
    if code == StrikeStatus.OUTSIDE_CONE:
        feature = strike.feature_name
        assert feature is not None  # a crossing was found (else OUT_OF_REACH), outside the cone
        kind, index = feature
        margin = np.degrees(float(strike.margin))
        # margin = atan(mu_s) + (geometric half-width) - |deviation|, so the cone it needs is
        deficit = np.arctan(striker_friction) - float(strike.margin)
        needs = np.tan(min(deficit, np.pi / 2 - 1e-9))
        return (
            f"impulse outside the friction cone at every contact: widest margin {margin:.3g} deg "
            f"(at {kind} {index}); it needs striker_friction >= {needs:.3g}, "
            "or use nearest=True for the closest reachable pose"
        )
    if code == StrikeStatus.FEASIBLE:
        feature = strike.feature_name
        assert feature is not None  # a feasible strike has its contact (NO_MOTION is its own code)
        kind, index = feature
        return (
            f"feasible: impulse {float(strike.magnitude):.4g} N s at {kind} {index}, "
            f"{np.degrees(float(strike.angle)):.3g} deg from the inward normal "
            f"(margin {np.degrees(float(strike.margin)):.3g} deg)"
        )
    return code.message


def strike_map(body, boundary: Boundary, loop, params, alpha_max, p_scale, start) -> Strike:
    """Strike parameters -> the `Strike` they describe (always feasible).

    params = (s, beta, gamma): the contact at s (period 1) along loop `loop`, the impulse
    turned alpha_max tanh(beta) from the inward normal (at a vertex, from the normal the
    arc has turned to) and of magnitude p_scale exp(gamma). Every value of the parameters is
    a feasible strike: the constraints hold by construction and the search is unconstrained.
    """
    s, beta, gamma = params[0], params[1], params[2]
    point, phi, feature, axis, half = boundary_at(boundary, loop, s)
    ang = phi + alpha_max * jnp.tanh(beta)
    u = jnp.stack([jnp.cos(ang), jnp.sin(ang)])
    mag = p_scale * jnp.exp(gamma)
    impulse = mag * rotate(u, start[2])
    dev = wrap(ang - axis)
    return _placed(
        point,
        start,
        feature,
        magnitude=mag,
        impulse=impulse,
        direction=u,
        angle=dev,
        margin=half + alpha_max - jnp.abs(dev),
        offset=cross(point, u),
        feasible=jnp.asarray(True),
        status=jnp.asarray(StrikeStatus.NEAREST, dtype=jnp.int32),
    )
