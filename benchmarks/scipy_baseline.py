"""What a user would write without slidejax: the same model and algorithm in NumPy + SciPy.

Same physics, exact friction: the closed-form edge integrals of `slidejax.EdgeIntegrals`
(written again here in NumPy), with the body-fixed Gauss cloud only near pure translation
(the instantaneous centre beyond 20 body radii), the same stop event (speed
sqrt(Xd^2 + Yd^2 + (w L)^2) falls to `stop_speed`), `solve_ivp` (RK45, the 5(4) pair
closest to diffrax's Tsit5, or DOP853) with a terminal event, the same physics-based
initial guess as `slidejax.initial_guess`, and `scipy.optimize.root(method="hybr")` on the
same scaled residual (final pose - goal) / tolerance. hybr stops on a relative step size
(`xtol`); to be fair to it, the residual function also ends the search as soon as a trial
lands within tolerance, which is the planner's own stopping rule.

`simulate(..., rtol=1e-11, method="DOP853")` is also the independent integrator that
`batch_throughput.py` re-simulates plans with.

    body_np = body_to_numpy(slidejax.Body.polygon(...))
    velocity, converged, nfev = plan_scipy(body_np, goal)
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import root

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
# sum_e rho_e n_e L_e and (1/3) sum_e rho_e h_e L_e, L_e = int_e |r - c| ds (see EdgeIntegrals)
from independent import edge_integrals as _edge_integrals  # noqa: E402


def body_to_numpy(body) -> dict:
    """The fields the model needs, as NumPy (float64): the outline's edges and, for the
    near-translation branch, the order-3 Gauss cloud of the same polygon."""
    import slidejax as sj

    twin = sj.Body.polygon(
        np.asarray(body.outlines[0]), 1.0, 0.5, 9.8, friction=sj.EdgeIntegrals(fallback_order=3)
    )
    out = {
        k: np.asarray(getattr(body, k), dtype=np.float64) for k in ("mass", "inertia", "radius", "mu", "g")
    }
    # the twin has density 1: rescale its node masses and edge densities to this body's mass
    ratio = out["mass"] / float(twin.mass)
    out["nodes"] = np.asarray(twin.nodes)  # body frame: the same polygon, the same COM
    out["node_mass"] = np.asarray(twin.node_mass) * ratio
    out["edges"] = np.asarray(twin.edges)
    out["edge_density"] = np.asarray(twin.edge_density) * ratio
    # the guess's spin deceleration, int rho |r| dA, on this body's own cloud (as slidejax's)
    out["spin_moment"] = float(np.sum(np.asarray(body.node_mass) * np.hypot(*np.asarray(body.nodes).T)))
    return out


def accelerations(b, theta, v):
    """Eqs. (1)-(8), exact: edge closed forms about the instantaneous centre, the Gauss
    cloud when the centre is beyond 20 radii (near pure translation)."""
    c, s = np.cos(theta), np.sin(theta)
    vbx, vby, w = c * v[0] + s * v[1], -s * v[0] + c * v[1], v[2]
    k = -b["mu"] * b["g"]
    if vbx * vbx + vby * vby >= (20.0 * b["radius"] * w) ** 2:
        x, y = b["nodes"][:, 0], b["nodes"][:, 1]
        ux, uy = vbx - w * y, vby + w * x
        sq = ux * ux + uy * uy
        with np.errstate(divide="ignore"):
            inv = np.where(sq > 0, 1.0 / np.sqrt(np.where(sq > 0, sq, 1.0)), 0.0)
        mw = b["node_mass"] * inv
        fx, fy, t = k * mw @ ux, k * mw @ uy, k * mw @ (x * uy - y * ux)
    else:
        centre = np.array([-vby, vbx]) / w
        grad, dist = _edge_integrals(b["edges"], b["edge_density"], centre)
        sign = np.sign(w)
        fx, fy = k * sign * -grad[1], k * sign * grad[0]
        t = k * sign * (dist + centre @ grad)
    return np.array([(c * fx - s * fy) / b["mass"], (s * fx + c * fy) / b["mass"], t / b["inertia"]])


def simulate(b, velocity, rtol=1e-9, atol=1e-9, stop_speed=1e-4, method="RK45"):
    """(final pose, stop time, stopped?) from the origin."""
    l2 = b["inertia"] / b["mass"]

    def rhs(t, y):
        return np.concatenate([y[3:], accelerations(b, y[2], y[3:])])

    def stop(t, y):
        return np.sqrt(y[3] ** 2 + y[4] ** 2 + l2 * y[5] ** 2) - stop_speed

    stop.terminal, stop.direction = True, -1
    v = np.asarray(velocity, dtype=np.float64)
    s0 = np.sqrt(v[0] ** 2 + v[1] ** 2 + l2 * v[2] ** 2)
    if s0 <= stop_speed:
        return np.zeros(3), 0.0, True
    # the same proven bound on the stopping time as slidejax.simulate
    t_max = 1.5 * np.sqrt(2.0) * b["radius"] / np.sqrt(l2) * s0 / (b["mu"] * b["g"]) + 1e-3
    sol = solve_ivp(
        rhs, (0.0, t_max), np.concatenate([np.zeros(3), v]), method, rtol=rtol, atol=atol, events=stop
    )
    stopped = sol.status == 1
    return sol.y[:3, -1], sol.t[-1], stopped


def initial_guess(b, goal, rounds=2, **kw):
    """slidejax.initial_guess in NumPy: closed forms, then `rounds` rescaling corrections."""
    d, dth = np.asarray(goal[:2], float), float(goal[2])
    dist = np.hypot(*d)
    direction = d / dist if dist > 0 else np.array([1.0, 0.0])
    alpha = b["mu"] * b["g"] * b["spin_moment"] / b["inertia"]
    v = np.sqrt(2 * b["mu"] * b["g"] * dist) * direction
    w = np.sign(dth) * np.sqrt(2 * alpha * abs(dth))

    def ratio(want, got):
        ok = abs(got) > 0 and np.sign(got) == np.sign(want) and abs(want) > 0
        return np.sqrt(want / got if ok else 1.0)

    for _ in range(rounds):
        reached, _, _ = simulate(b, np.array([v[0], v[1], w]), **kw)
        got = np.hypot(*reached[:2])
        turn = (
            np.arctan2(reached[0] * d[1] - reached[1] * d[0], reached[:2] @ d)
            if got > 0 and dist > 0
            else 0.0
        )
        c, s = np.cos(turn), np.sin(turn)
        v = ratio(dist, got) * np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])
        w = w * ratio(dth, reached[2])
    return np.array([v[0], v[1], w]), rounds


class _Landed(Exception):
    pass


def plan_scipy(body_np, goal, tol=1e-6, method="RK45", rtol=1e-8, atol=1e-8, stop_speed=1e-4):
    """Initial velocity that slides the body from the origin to rest at `goal`.

    **Returns:** (velocity, converged, nfev), nfev counting initial-value problems (ODE
    solves), the guess's included, like `Plan.ode_solves`.
    """
    goal = np.asarray(goal, dtype=np.float64)
    kw = dict(rtol=rtol, atol=atol, stop_speed=stop_speed, method=method)
    x0, nfev = initial_guess(body_np, goal, **kw)
    calls = [0]

    def residual(x):
        calls[0] += 1
        pose, _, stopped = simulate(body_np, x, **kw)
        r = (pose - goal) / tol
        if stopped and np.max(np.abs(r)) <= 1.0:
            raise _Landed(x.copy())
        return r

    try:
        sol = root(residual, x0, method="hybr", options=dict(xtol=1e-12, maxfev=200))
        x, converged = sol.x, False
    except _Landed as landed:
        x, converged = landed.args[0], True
    return x, converged, nfev + calls[0]
