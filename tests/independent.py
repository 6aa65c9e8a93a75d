"""An integrator of the sliding dynamics independent of diffrax and of slidejax's friction code.

Plain NumPy + SciPy (only `reference_body` reads a `slidejax.Body`), accurate to ~1e-10 in
the final pose, to check that plans reported as converged really land within tolerance.

Friction per unit area is -mu g rho u/|u|, u the velocity of the point. With spin w the
body-frame velocity field is w J (r - c) about the instantaneous centre c = (-vby, vbx)/w,
so F = -mu g sign(w) J G and T = -mu g sign(w) (D + c . G), G = int rho (r - c)/|r - c| dA,
D = int rho |r - c| dA, summed over the signed triangles (c, a, b) of the boundary edges:
- constant density: the closed-form edge integrals (as `benchmarks/scipy_baseline.py`);
- a density function: polar coordinates about c, Gauss-Legendre in the radius and in the
  angle, the angle split geometrically toward the span's ends, where the integrand has
  poles (the direction parallel to the edge) within about |h|/|a - c| when c is near the
  edge's line;
- c beyond `FAR` radii (near pure translation, where both lose digits to cancellation):
  u/|u| directly on a collapsed Gauss rule of `GAUSS_N` points per axis on the body's
  triangles (the integrand is analytic there, its singularity at c far away).
The friction is only C^1 in c where c crosses the boundary: `simulate` restarts there.

    ref = reference_body(slidejax.load_body("triangle"))
    pose, stop_time, stopped = simulate(ref, (1.0, 0.5, 3.0))
"""

from __future__ import annotations

import numpy as np
from scipy import integrate
from scipy.optimize import brentq

STOP_SPEED = 1e-4
FAR = 2.0  # radii; beyond, the body-fixed Gauss cloud (check_far: both agree to ~1e-14 there)
GAUSS_N = 16  # collapsed Gauss points per axis on each triangle: exact to degree 30
ANGLE_POINTS, RADIAL_POINTS, GROWTH = 12, 12, 4.0  # polar rule: per panel, per ray, panel ratio


def reference_body(body) -> dict:
    """Mass properties, friction data and geometry of a `slidejax.Body`, as NumPy.

    The regions are the body's outlines (counter-clockwise) in the COM frame with their
    constant densities; for a density function, `rho` is a NumPy callable of COM-frame
    coordinates (the user's function, evaluated on as-given ones). Mass, COM and inertia are
    recomputed here and must agree with the body's to 1e-10.
    """
    com = np.asarray(body.com, dtype=float)
    fn, params = body.density_fn, body.density_params
    rho = None
    if fn is not None:
        args = () if params is None else (params,)

        probe = fn(np.zeros(2) + com[0], np.zeros(2) + com[1], *args)
        if not isinstance(probe, np.ndarray):  # jax.numpy code: compiled, eager dispatch is ~10x slower
            import jax

            fn = jax.jit(fn)

        def rho(x, y):
            x, y = np.asarray(x, float), np.asarray(y, float)
            return np.broadcast_to(np.asarray(fn(x + com[0], y + com[1], *args), dtype=float), x.shape)

    dens = np.asarray(body.region_density, dtype=float)
    outlines = [np.asarray(o, dtype=float) + com for o in body.outlines]  # as-given frame
    tris = np.asarray(body.triangles, dtype=float)
    tri_dens = dens[np.asarray(body.triangle_region)]
    # mass properties, independently: shoelace moments, or the Gauss rule for rho(x, y)
    nodes, w = triangle_rule(tris, GAUSS_N)
    w = w * np.repeat(tri_dens, GAUSS_N**2)
    if rho is None:
        mass, first, second = _polygon_moments(outlines, dens)
    else:
        w = w * rho(nodes[:, 0] - com[0], nodes[:, 1] - com[1])
        mass, first, second = w.sum(), w @ nodes, w @ np.sum(nodes**2, axis=1)
    my_com = first / mass
    inertia = second - mass * my_com @ my_com
    for name, mine, theirs in (("mass", mass, body.mass), ("inertia", inertia, body.inertia)):
        assert abs(mine - float(theirs)) <= 1e-10 * abs(mine), (name, mine, float(theirs))
    radius = max(np.max(np.hypot(*(o - my_com).T)) for o in outlines)
    assert np.max(np.abs(my_com - com)) <= 1e-10 * radius, (my_com, com)
    assert abs(radius - float(body.radius)) <= 1e-10 * radius, (radius, float(body.radius))
    com_outlines = [o - com for o in outlines]  # the body frame is the body's own COM frame
    edges = np.concatenate([np.stack([o, np.roll(o, -1, axis=0)], axis=1) for o in com_outlines])
    return dict(
        mass=float(mass),
        inertia=float(inertia),
        mu=float(body.mu),
        g=float(body.g),
        radius=float(radius),
        regions=[(o, float(d)) for o, d in zip(com_outlines, dens)],
        edges=edges,
        edge_density=np.concatenate([np.full(len(o), d) for o, d in zip(com_outlines, dens)]),
        nodes=nodes - com,
        node_mass=w,
        rho=rho,
        lines=edge_lines(edges, radius),
    )


def triangle_rule(tris, n):
    """Collapsed (Duffy) Gauss-Legendre rule, n x n points per triangle: (nodes, area weights)."""
    x, wx = np.polynomial.legendre.leggauss(n)
    s, ws = (x + 1) / 2, wx / 2
    S, T = np.meshgrid(s, s, indexing="ij")
    u, v, wt = (S * (1 - T)).ravel(), (S * T).ravel(), (np.outer(ws, ws) * S).ravel()
    p0, e1, e2 = tris[:, 0], tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]
    area2 = np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    nodes = p0[:, None] + u[None, :, None] * e1[:, None] + v[None, :, None] * e2[:, None]
    return nodes.reshape(-1, 2), (area2[:, None] * wt[None, :]).ravel()


def _polygon_moments(outlines, dens):
    """(mass, first moment (2,), second polar moment about the origin), shoelace formulas."""
    mass, first, second = 0.0, np.zeros(2), 0.0
    for o, d in zip(outlines, dens):
        x0, y0 = o.T
        x1, y1 = np.roll(o, -1, axis=0).T
        cr = x0 * y1 - x1 * y0
        mass += d * cr.sum() / 2
        first += d * np.array([cr @ (x0 + x1), cr @ (y0 + y1)]) / 6
        second += d * cr @ (x0**2 + x0 * x1 + x1**2 + y0**2 + y0 * y1 + y1**2) / 12
    return mass, first, second


def edge_integrals(edges, density, c):
    """(G, D) for constant densities, closed form per signed triangle (c, a, b)."""
    a, b = edges[:, 0] - c, edges[:, 1] - c
    d = b - a
    length = np.hypot(d[:, 0], d[:, 1])
    t = d / length[:, None]
    n = np.stack([t[:, 1], -t[:, 0]], axis=-1)
    x1 = np.sum(a * t, axis=-1)
    x2 = x1 + length
    h = np.sum(a * n, axis=-1)
    r1, r2 = np.hypot(x1, h), np.hypot(x2, h)
    ah = np.abs(h)
    with np.errstate(divide="ignore", invalid="ignore"):
        log_term = np.where(ah > 0, h**2 * (np.arcsinh(x2 / ah) - np.arcsinh(x1 / ah)), 0.0)
    line = 0.5 * (x2 * r2 - x1 * r1 + log_term)  # int |r - c| ds along the edge
    return (density * line) @ n, (density * h) @ line / 3.0


_GL_ANGLE = np.polynomial.legendre.leggauss(ANGLE_POINTS)
_GL_RADIAL = np.polynomial.legendre.leggauss(RADIAL_POINTS)


def polar_integrals(edges, density, rho, c):
    """(G, D) for density `rho(x, y)` times the edges' densities: polar rule about c."""
    a, b = edges[:, 0] - c, edges[:, 1] - c
    d = b - a
    t = d / np.hypot(d[:, 0], d[:, 1])[:, None]
    n = np.stack([t[:, 1], -t[:, 0]], axis=-1)
    h, x1, x2 = np.sum(a * n, axis=-1), np.sum(a * t, axis=-1), np.sum(b * t, axis=-1)
    fa, fn = np.arctan2(a[:, 1], a[:, 0]), np.arctan2(n[:, 1], n[:, 0])
    span = np.mod(np.arctan2(b[:, 1], b[:, 0]) - fa + np.pi, 2 * np.pi) - np.pi
    live = (h != 0) & (span != 0)
    aspan = np.where(live, np.abs(span), 1.0)
    # distance (share of the span) from each end to the direction parallel to the edge
    ends = np.stack([np.arctan2(np.abs(h), -x1), np.arctan2(np.abs(h), x2)], axis=1) / aspan[:, None]
    ends = np.where(live[:, None], np.clip(ends, 1e-15, None), 0.5)  # dead edges: no split
    k = int(np.max(np.ceil(np.log(0.5 / np.minimum(ends, 0.5)) / np.log(GROWTH))))
    # break points 0, delta, delta q, ... (capped at 1/2) from each end
    half = np.minimum(ends[:, :, None] * GROWTH ** np.arange(k), 0.5)
    zeros, mids = np.zeros((len(h), 1)), np.full((len(h), 1), 0.5)
    bp = np.concatenate([zeros, half[:, 0], mids, 1 - half[:, 1, ::-1], zeros + 1], axis=1)
    lo, width = bp[:, :-1], np.diff(bp, axis=1)  # (E, P)
    xg, wg = _GL_ANGLE
    u = lo[:, :, None] + width[:, :, None] * (xg + 1) / 2
    wu = width[:, :, None] * wg / 2 * span[:, None, None] * live[:, None, None]
    phi = fa[:, None, None] + u * span[:, None, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        top = np.where(live[:, None, None], h[:, None, None] / np.cos(phi - fn[:, None, None]), 0.0)
    xr, wr = _GL_RADIAL
    r = top[..., None] * (xr + 1) / 2  # (E, P, M, R)
    wrr = top[..., None] * wr / 2
    ex, ey = np.cos(phi)[..., None], np.sin(phi)[..., None]
    f = rho(c[0] + r * ex, c[1] + r * ey) * density[:, None, None, None] * wrr * r * wu[..., None]
    return np.array([np.sum(f * ex), np.sum(f * ey)]), np.sum(f * r)


def centre_integrals(ref, c):
    """(G, D) about the instantaneous centre c (body frame) with the body's own rule."""
    if ref["rho"] is None:
        return edge_integrals(ref["edges"], ref["edge_density"], c)
    return polar_integrals(ref["edges"], ref["edge_density"], ref["rho"], c)


def body_forces(ref, vbx, vby, w):
    """(Fx, Fy, T) in the body frame for body-frame velocity (vbx, vby) and spin w."""
    k = -ref["mu"] * ref["g"]
    if vbx * vbx + vby * vby >= (FAR * ref["radius"] * w) ** 2:
        x, y = ref["nodes"][:, 0], ref["nodes"][:, 1]
        ux, uy = vbx - w * y, vby + w * x
        mw = ref["node_mass"] / np.hypot(ux, uy)  # no node sits at c, that far away
        return k * (mw @ ux), k * (mw @ uy), k * (mw @ (x * uy - y * ux))
    c = np.array([-vby, vbx]) / w
    grad, dist = centre_integrals(ref, c)
    sign = np.sign(w)
    return -k * sign * grad[1], k * sign * grad[0], k * sign * (dist + c @ grad)


def accelerations(ref, theta, v):
    """World-frame (Xdd, Ydd, wd) at orientation theta and world velocity v."""
    c, s = np.cos(theta), np.sin(theta)
    fx, fy, t = body_forces(ref, c * v[0] + s * v[1], -s * v[0] + c * v[1], v[2])
    m = ref["mass"]
    return np.array([(c * fx - s * fy) / m, (s * fx + c * fy) / m, t / ref["inertia"]])


def time_bound(ref, velocity):
    """slidejax._dynamics._simulate.time_bound: the proven upper bound on the stopping time."""
    l = np.sqrt(ref["inertia"] / ref["mass"])
    s0 = np.sqrt(max(velocity[0] ** 2 + velocity[1] ** 2 + (l * velocity[2]) ** 2, 1e-300))
    return 1.5 * np.sqrt(2.0) * ref["radius"] / l * s0 / (ref["mu"] * ref["g"]) + 1e-3


def edge_lines(edges, radius):
    """The distinct lines of the boundary edges: unit normals (k, 2), offsets (k,) and per
    line the (lo, hi) intervals its edges cover along the direction (-n_y, n_x)."""
    d = edges[:, 1] - edges[:, 0]
    n = np.stack([d[:, 1], -d[:, 0]], axis=1) / np.hypot(d[:, 0], d[:, 1])[:, None]
    n = np.where(((n[:, 0] < -1e-12) | ((np.abs(n[:, 0]) <= 1e-12) & (n[:, 1] < 0)))[:, None], -n, n)
    p = np.sum(n * edges[:, 0], axis=1)
    key = np.round(np.column_stack([n, p / radius]) * 1e9).astype(np.int64)
    _, first, which = np.unique(key, axis=0, return_index=True, return_inverse=True)
    along = np.einsum("ejk,ek->ej", edges, np.stack([-n[:, 1], n[:, 0]], axis=1))
    spans = [np.sort(along[which.ravel() == k], axis=1) for k in range(len(first))]
    return n[first], p[first], spans


def simulate(ref, velocity, rtol=1e-11, atol=1e-13, stop_speed=STOP_SPEED, method="DOP853"):
    """(final pose (3,), stop time, stopped?) of a slide from the origin with world `velocity`.

    A SciPy stepper (`method`: "DOP853", "RK45", ...) up to the stop, where the speed
    sqrt(Xd^2 + Yd^2 + (I/m) w^2) falls to `stop_speed` (it only falls: the friction's
    power is negative), by t_max = slidejax's bound. The friction is only C^1 in c where c
    crosses the boundary (the density jumps there) and a high-order step across that loses
    its order (errors ~1e-8 in the pose): each crossing is located on the dense output and
    the integration restarts there. The stop and each restart are reached by a step that
    ends on them, not from the interpolant, whose error adds up over tens of restarts.
    """
    stepper = getattr(integrate, method)
    l2 = ref["inertia"] / ref["mass"]
    y = np.concatenate([np.zeros(3), np.asarray(velocity, dtype=float)])
    n, p, spans = ref["lines"]
    margin = 1e-6 * ref["radius"]

    def speed(y):
        return np.sqrt(y[3] ** 2 + y[4] ** 2 + l2 * y[5] ** 2)

    if speed(y) <= stop_speed:
        return np.zeros(3), 0.0, True

    def rhs(t, y):
        return np.concatenate([y[3:], accelerations(ref, y[2], y[3:])])

    def body_velocity(y):
        c, s = np.cos(y[2]), np.sin(y[2])
        return c * y[3] + s * y[4], -s * y[3] + c * y[4], y[5]

    def sides(y):  # w times the signed distance of c from each line: smooth in the state
        vbx, vby, w = body_velocity(y)
        return w * p - (n[:, 1] * vbx - n[:, 0] * vby)

    def on_boundary(y, k):
        vbx, vby, w = body_velocity(y)
        if w == 0:
            return False
        s = (-n[k, 1] * -vby + n[k, 0] * vbx) / w
        return bool(np.any((spans[k][:, 0] - margin <= s) & (s <= spans[k][:, 1] + margin)))

    def reach(t0, y0, t1):  # integrate exactly to t1 (a step lands on it)
        if t1 <= t0:
            return y0
        sub = stepper(rhs, t0, y0, t1, rtol=rtol, atol=atol)
        while sub.status == "running":
            sub.step()
        return sub.y

    t_max = time_bound(ref, y[3:])
    solver = stepper(rhs, 0.0, y, t_max, rtol=rtol, atol=atol)
    side = np.sign(sides(y))
    while True:
        t0, y0 = solver.t, solver.y.copy()
        solver.step()
        if solver.status == "failed":
            return y0[:3], float(t0), False
        t1, y1 = solver.t, solver.y
        if speed(y1) <= stop_speed:
            dense = solver.dense_output()
            ts = brentq(lambda s: speed(dense(s)) - stop_speed, t0, t1, xtol=1e-16, rtol=1e-15)
            return reach(t0, y0, ts)[:3], float(ts), True
        if solver.status == "finished":
            return y1[:3], float(t1), False
        g = sides(y1)
        # a sign change since the step's start (a touch-and-return right after a restart is none)
        hit = np.flatnonzero((side != 0) & (np.sign(g) == -side) & (np.sign(sides(y0)) != np.sign(g)))
        side = np.where(g != 0, np.sign(g), side)
        if hit.size:
            dense = solver.dense_output()
            roots = [(brentq(lambda s, k=k: sides(dense(s))[k], t0, t1, xtol=1e-16), k) for k in hit]
            roots = [(tr, k) for tr, k in roots if on_boundary(dense(tr), k)]
            if roots:
                tr, k = min(roots)
                yr = reach(t0, y0, tr)
                solver = stepper(rhs, tr, yr, t_max, rtol=rtol, atol=atol)
                side = np.sign(sides(yr))
                side[k] = np.sign(g[k])  # c is on line k here: it is past it


def landing_offsets(ref, velocities, goals, starts, **kw):
    """(n, 3) final pose - goal of world `velocities` from world `starts`, and (n,) stopped.

    The motion is invariant under rigid motions: simulate in the start frame from the origin,
    then move the final pose onto the start pose."""
    velocities, goals = np.atleast_2d(velocities), np.atleast_2d(goals)
    starts = np.zeros_like(goals) if starts is None else np.broadcast_to(starts, goals.shape)
    out, stopped = np.empty(goals.shape), np.empty(len(goals), bool)
    for i, (v, goal, start) in enumerate(zip(velocities, goals, starts)):
        c, s = np.cos(start[2]), np.sin(start[2])
        local = np.array([c * v[0] + s * v[1], -s * v[0] + c * v[1], v[2]])
        p, _, stopped[i] = simulate(ref, local, **kw)
        pose = np.array([start[0] + c * p[0] - s * p[1], start[1] + s * p[0] + c * p[1], start[2] + p[2]])
        out[i] = pose - goal
    return out, stopped


def landing_errors(ref, velocities, goals, starts=None, **kw):
    """(n,) max |final pose - goal| (m, rad) per row; inf where the slide did not stop."""
    off, stopped = landing_offsets(ref, velocities, goals, starts, **kw)
    return np.where(stopped, np.max(np.abs(off), axis=1), np.inf)


# ---------------------------------------------------------------- self-checks of the friction
def _scaled(ref, grad, torque):
    """(force / (mu g m), torque / (mu g m L)) for unit spin, torque = D + c . G: the errors' scale."""
    m, l = ref["mass"], np.sqrt(ref["inertia"] / ref["mass"])
    return np.array([-grad[1] / m, grad[0] / m, torque / (m * l)])


def check_friction(ref, centres):
    """Max scaled force/torque difference from the adaptive reference
    (`centred_reference.polar_integrals`, slow) at each body-frame centre c."""
    from centred_reference import polar_integrals as adaptive

    out = []
    for c in np.atleast_2d(centres):
        grad, dist = centre_integrals(ref, c)
        ref_grad, ref_dist = adaptive(ref["regions"], c, ref["rho"])
        diff = _scaled(ref, grad, dist + c @ grad) - _scaled(ref, ref_grad, ref_dist + c @ ref_grad)
        out.append(float(np.max(np.abs(diff))))
    return np.array(out)


def check_far(ref, radii, angles=8):
    """Max scaled force/torque difference between the centred rule (closed form or polar)
    and the body-fixed Gauss cloud, for centres at `radii` body radii (the crossover's check)."""
    out = []
    for rr in radii:
        worst = 0.0
        for a in np.linspace(0, 2 * np.pi, angles, endpoint=False):
            c = rr * ref["radius"] * np.array([np.cos(a), np.sin(a)])
            grad, dist = centre_integrals(ref, c)
            x, y = ref["nodes"].T
            q = ref["node_mass"] / np.hypot(x - c[0], y - c[1])
            # the torque straight from r x u/|u|, free of the D + c . G cancellation
            torque = q @ (x * (x - c[0]) + y * (y - c[1]))
            far = _scaled(ref, np.array([q @ (x - c[0]), q @ (y - c[1])]), torque)
            worst = max(worst, float(np.max(np.abs(_scaled(ref, grad, dist + c @ grad) - far))))
        out.append(worst)
    return np.array(out)
