"""Friction accuracy and cost: GaussQuadrature against the exact EdgeIntegrals.

For the paper's triangle and pentagon (Li & Payandeh, Sec. 5) this measures

1. the relative force and torque error of GaussQuadrature(order, subdivisions, smoothing)
   against EdgeIntegrals (exact for constant density), at three instantaneous centres of
   rotation: far outside (near pure translation), just outside an edge, and inside;
2. microseconds per friction evaluation (jitted, vmapped over 1000 states, divided);
3. the final-pose error of `simulate` for 20 rotation-heavy launches of the triangle
   against EdgeIntegrals, and the solver steps, for several smoothing values.

Run:  python benchmarks/friction_accuracy.py   (writes benchmarks/results/friction_accuracy.md)

Orders 5 and 7 are left out of the grid: every new node count costs a fresh compile of the
body's array code on this 2-core machine, and orders {2, 4, 8} and {3, 6} share node
counts across subdivisions, which keeps the whole run to a few minutes.
"""

from __future__ import annotations

import pathlib
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import slidejax as sj  # noqa: E402

MU, G, RHO = 0.5, 9.8, 200.0
A = np.pi / 6
SHAPES = {
    "triangle": [(0.0, 0.0), (0.2, 0.0), (0.17 * np.cos(A), 0.17 * np.sin(A))],
    "pentagon": [(0.0, 0.0), (0.2, 0.0), (0.175, 0.1), (0.15, 0.2), (0.1, 0.15)],
}
ORDERS = [2, 3, 4, 6, 8]
SUBDIVISIONS = [1, 2, 4, 8, 16, 32]
SMOOTHINGS = [0.0, 1.0]
SPIN = 4.0  # rad/s for the accuracy states; friction depends only on the centre's position
OUT = pathlib.Path(__file__).parent / "results" / "friction_accuracy.md"


def velocity_about(c, w):
    """Body-frame velocity (theta = 0) whose instantaneous centre of rotation is c."""
    return np.array([w * c[1], -w * c[0], w])


def inside(c, outline):
    """Crossing-number point-in-polygon test."""
    x, y = c
    hit = False
    for (x1, y1), (x2, y2) in zip(outline, np.roll(outline, -1, axis=0)):
        if (y1 > y) != (y2 > y) and x < x1 + (y - y1) * (x2 - x1) / (y2 - y1):
            hit = not hit
    return hit


def states(exact):
    """Three centres in the body frame: 15 body radii away (EdgeIntegrals still uses its edge
    formulas below 20), 2% of a radius outside the midpoint of the longest edge, and inside,
    40% of the way from the COM to vertex 1 (inside, the shapes being convex)."""
    o = np.asarray(exact.outlines[0])
    r = float(exact.radius)
    edges = np.roll(o, -1, axis=0) - o
    k = int(np.argmax(np.linalg.norm(edges, axis=1)))
    t = edges[k] / np.linalg.norm(edges[k])
    n = np.array([t[1], -t[0]])  # outward for counter-clockwise outlines
    mid = o[k] + 0.5 * edges[k]
    centres = {
        "far": 15.0 * r * np.array([np.cos(0.4), np.sin(0.4)]),
        "edge": mid + 0.02 * r * n,
        "inside": 0.4 * o[1],
    }
    assert not inside(centres["far"], o) and not inside(centres["edge"], o) and inside(centres["inside"], o)
    return {name: velocity_about(c, SPIN) for name, c in centres.items()}


def rel_errors(f, ref):
    return np.linalg.norm(f[:2] - ref[:2]) / np.linalg.norm(ref[:2]), abs(f[2] - ref[2]) / abs(ref[2])


def accuracy_tables(lines):
    summary = {}
    for shape, verts in SHAPES.items():
        exact = sj.Body.polygon(verts, RHO, MU, G, friction=sj.EdgeIntegrals())
        st = states(exact)
        vs = jnp.asarray(np.stack(list(st.values())))
        ref = np.asarray(jax.vmap(lambda v: sj.friction(exact, v, 0.0))(vs))
        lines.append(f"\n### {shape}\n")
        lines.append(
            "Reference (EdgeIntegrals): "
            + "; ".join(
                f"{name}: |F| = {np.linalg.norm(r[:2]):.4g} N, T = {r[2]:.4g} N m" for name, r in zip(st, ref)
            )
            + "\n"
        )
        for sm in SMOOTHINGS:
            lines.append(f"\n**{shape}, smoothing = {sm:g}** (relative error of |F| vector, of T)\n")
            lines.append("| order | subdiv | nodes | far F | far T | edge F | edge T | inside F | inside T |")
            lines.append("|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
            for order in ORDERS:
                for k in SUBDIVISIONS:
                    body = sj.Body.polygon(verts, RHO, MU, G, friction=sj.GaussQuadrature(order, k, sm))
                    got = np.asarray(jax.vmap(lambda v: sj.friction(body, v, 0.0))(vs))
                    errs = [rel_errors(g, r) for g, r in zip(got, ref)]
                    summary[(shape, sm, order, k)] = errs
                    cells = " | ".join(f"{e:.1e}" for pair in errs for e in pair)
                    lines.append(f"| {order} | {k} | {len(body.nodes)} | {cells} |")
    return summary


def timing_table(lines, n_states=1000, repeats=5):
    strategies = {
        "GaussQuadrature() [3, 4, 1.0]": sj.GaussQuadrature(),
        "GaussQuadrature(3, 4, 0.0)": sj.GaussQuadrature(3, 4, 0.0),
        "GaussQuadrature(3, 16, 1.0)": sj.GaussQuadrature(3, 16, 1.0),
        "GaussQuadrature(3, 8, 1.0)": sj.GaussQuadrature(3, 8, 1.0),
        "EdgeIntegrals()": sj.EdgeIntegrals(),
    }
    rng = np.random.default_rng(0)
    vs = jnp.asarray(
        np.stack([rng.normal(0, 1, n_states), rng.normal(0, 1, n_states), rng.normal(0, 10, n_states)], 1)
    )
    thetas = jnp.asarray(rng.uniform(-np.pi, np.pi, n_states))
    lines.append(f"\n## Cost per evaluation (jit + vmap over {n_states} random states, best of {repeats})\n")
    lines.append("| strategy | " + " | ".join(f"{s} nodes | {s} us/eval" for s in SHAPES) + " |")
    lines.append("|---|" + "---:|---:|" * len(SHAPES))
    out = {}
    for name, fr in strategies.items():
        cells = []
        for shape, verts in SHAPES.items():
            body = sj.Body.polygon(verts, RHO, MU, G, friction=fr)
            f = jax.jit(jax.vmap(lambda v, th, b=body: sj.friction(b, v, th)))
            f(vs, thetas).block_until_ready()
            best = np.inf
            for _ in range(repeats):
                t0 = time.perf_counter()
                f(vs, thetas).block_until_ready()
                best = min(best, time.perf_counter() - t0)
            us = best / n_states * 1e6
            out[(name, shape)] = us
            cells += [str(len(body.nodes)), f"{us:.2f}"]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return out


def simulation_table(lines, n=20):
    """Rotation-heavy launches: speed 0.2-1 m/s, spin 10-30 rad/s of random sign."""
    rng = np.random.default_rng(7)
    speed, d = rng.uniform(0.2, 1.0, n), rng.uniform(0, 2 * np.pi, n)
    w = rng.uniform(10, 30, n) * rng.choice([-1.0, 1.0], n)
    vs = jnp.asarray(np.stack([speed * np.cos(d), speed * np.sin(d), w], 1))
    verts = SHAPES["triangle"]

    def run(fr):
        body = sj.Body.polygon(verts, RHO, MU, G, friction=fr)
        tr = jax.jit(jax.vmap(lambda v: sj.simulate(body, v)))(vs)
        return jax.tree_util.tree_map(np.asarray, tr)

    ref = run(sj.EdgeIntegrals())
    assert np.all(ref.status == 0)
    lines.append(
        f"\n## Simulation: {n} rotation-heavy launches of the triangle "
        "(|v| 0.2-1 m/s, |w| 10-30 rad/s), default order 3 / subdivisions 4\n"
    )
    lines.append(
        "Final-pose error against the EdgeIntegrals run (same solver settings); "
        f"EdgeIntegrals itself: steps mean {ref.steps.mean():.1f}, max {ref.steps.max()}; "
        f"mean distance travelled {np.linalg.norm(ref.final_pose[:, :2], axis=1).mean():.3f} m, "
        f"mean |theta| {np.abs(ref.final_pose[:, 2]).mean():.2f} rad.\n"
    )
    lines.append("Errors are over the launches that stopped (status STOPPED).\n")
    lines.append(
        "| smoothing | position err mean (m) | position err max (m) | angle err mean (rad) "
        "| angle err max (rad) | stop-time rel err max | steps mean | steps max | status |"
    )
    lines.append("|---:|---:|---:|---:|---:|---:|---:|---:|---|")
    out = {}
    for sm in [0.0, 0.5, 1.0, 2.0]:
        tr = run(sj.GaussQuadrature(smoothing=sm))
        ok = tr.status == 0
        dpos = np.linalg.norm(tr.final_pose[ok, :2] - ref.final_pose[ok, :2], axis=1)
        dth = np.abs(tr.final_pose[ok, 2] - ref.final_pose[ok, 2])
        dt = np.abs(tr.stop_time[ok] / ref.stop_time[ok] - 1)
        out[sm] = (dpos.mean(), dpos.max(), dth.mean(), dth.max(), tr.steps.mean(), tr.steps.max())
        codes, counts = np.unique(tr.status, return_counts=True)
        status = ", ".join(f"{c} {sj.SimulationStatus(int(k)).name}" for k, c in zip(codes, counts))
        lines.append(
            f"| {sm:g} | {dpos.mean():.2e} | {dpos.max():.2e} | {dth.mean():.2e} | {dth.max():.2e} "
            f"| {dt.max():.2e} | {tr.steps.mean():.1f} | {tr.steps.max()} | {status} |"
        )
    return out, ref


def main():
    t0 = time.time()
    lines = [
        "# Friction accuracy: GaussQuadrature vs the exact EdgeIntegrals\n",
        "Generated by `benchmarks/friction_accuracy.py` (float64, CPU). Bodies of the paper's "
        f"Sec. 5, rho = {RHO:g} kg/m^2, mu = {MU}, g = {G}. Errors are relative: |F - F_ref| / |F_ref| "
        "for the force vector, |T - T_ref| / |T_ref| for the torque about the COM.\n",
        "## Accuracy against node count\n",
    ]
    accuracy_tables(lines)
    t1 = time.time()
    timing_table(lines)
    t2 = time.time()
    simulation_table(lines)
    t3 = time.time()
    lines.append(
        f"\nDevice: {jax.devices()[0].device_kind} ({jax.default_backend()}); run time "
        f"{t3 - t0:.0f} s (accuracy {t1 - t0:.0f} s, timing {t2 - t1:.0f} s, simulation {t3 - t2:.0f} s).\n"
    )
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
