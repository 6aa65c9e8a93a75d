"""Friction accuracy and cost: the centred rule (default), the body-fixed Gauss cloud, edge integrals.

For the paper's triangle (Li & Payandeh, Sec. 5), with constant rho = 200 and the smooth
rho = 200 (1 + 3x + 2y^2 + 0.5 sin 20x), this measures

1. the error against node count at three instantaneous centres c (far: 5 radii; near: 2% of
   a radius outside the longest edge; inside): GaussQuadrature(3, k, 0) (the paper's cloud,
   ~1/N), the centred rule at growing orders (exponential) and EdgeIntegrals (constant rho);
   references: EdgeIntegrals (constant, itself checked against scipy) and scipy `quad` in
   polar coordinates about c (smooth). Also a log-log PNG.
2. where the centred rule hands over to the body-fixed cloud, and the jump there;
3. microseconds per friction evaluation, triangle and pentagon, all rules in one run;
4. steps per solve and final-pose differences for 24 spin-heavy launches;
5. landing errors of default plans (Newton) re-simulated at rtol 1e-11, rotation-heavy goals.

Run:  python benchmarks/friction_accuracy.py   (writes benchmarks/results/friction_accuracy.{md,json,png})
Errors are relative to mu g m (force) and mu g m L, L = sqrt(I / m) (torque); max of the two.
"""

from __future__ import annotations

import json
import os
import pathlib
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import slidejax as sj  # noqa: E402
from slidejax._friction._gauss import node_sum  # noqa: E402

sys.path.insert(0, str(pathlib.Path(__file__).parent.parent / "tests"))
from centred_reference import polar_integrals  # noqa: E402

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from provenance import commit, uptime  # noqa: E402

MU, G, RHO = 0.5, 9.8, 200.0
A = np.pi / 6
SHAPES = {
    "triangle": [(0.0, 0.0), (0.2, 0.0), (0.17 * np.cos(A), 0.17 * np.sin(A))],
    "pentagon": [(0.0, 0.0), (0.2, 0.0), (0.175, 0.1), (0.15, 0.2), (0.1, 0.15)],
}
OUT = pathlib.Path(__file__).parent / "results" / "friction_accuracy"
SUBDIVISIONS = [1, 2, 4, 8, 16, 32]
ALONG = [4, 6, 8, 12, 16, 20, 24]
SMOOTH_ORDERS = [(6, 3), (8, 4), (12, 6), (16, 8), (20, 10), (24, 12)]  # (along, radial)


def smooth_rho(x, y, np=jnp):
    return 200.0 * (1.0 + 3.0 * x + 2.0 * y**2 + 0.5 * np.sin(20.0 * x))


def body(shape, smooth, friction=None):
    return sj.Body.polygon(SHAPES[shape], smooth_rho if smooth else RHO, MU, G, friction)


def vb_about(c, w=4.0):
    return jnp.array([w * c[1], -w * c[0]]), w


def rel(b, f, t, ref):
    fs = float(b.mu * b.g * b.mass)
    return max(
        np.abs(np.asarray(f) - ref[:2]).max() / fs,
        abs(float(t) - ref[2]) / (fs * float(b.radius_of_gyration)),
    )


def centres(b):
    o = np.asarray(b.outlines[0])
    e = np.roll(o, -1, axis=0) - o
    k = int(np.argmax(np.linalg.norm(e, axis=1)))
    t = e[k] / np.linalg.norm(e[k])
    r = float(b.radius)
    return {
        "far (5 radii)": 5.0 * r * np.array([np.cos(0.4), np.sin(0.4)]),
        "near (2% outside an edge)": o[k] + 0.5 * e[k] + 0.02 * r * np.array([t[1], -t[0]]),
        "inside": 0.4 * o[1],
    }


def reference(b, c, smooth):
    """Body-frame (F, T) at spin w = 4 > 0: EdgeIntegrals (constant) or the scipy polar reference."""
    if not smooth:
        exact = body("triangle", False, sj.EdgeIntegrals(switch=1e9))
        f, t = exact.friction.body_frame(exact, *vb_about(c))
        return np.array([*np.asarray(f), float(t)])
    com = np.asarray(b.com)
    g, d = polar_integrals(
        [(np.asarray(b.outlines[0]), 1.0)], c, lambda x, y: smooth_rho(x + com[0], y + com[1], np)
    )
    k = -float(b.mu * b.g)
    return np.array([-k * g[1], k * g[0], k * (d + np.dot(c, g))])


def accuracy(results, lines):
    """Error against node count, per rule and centre, for constant and smooth rho."""
    for smooth in (False, True):
        b = body("triangle", smooth)
        cs = centres(b)
        refs = {name: reference(b, c, smooth) for name, c in cs.items()}
        if not smooth:  # the closed form against the independent scipy reference
            for name, c in cs.items():
                g, d = polar_integrals([(np.asarray(b.outlines[0]), RHO)], c)
                k = -float(b.mu * b.g)
                results["edges_vs_scipy_" + name] = rel(b, [-k * g[1], k * g[0]], k * (d + c @ g), refs[name])
        rows = []
        for k in SUBDIVISIONS:
            gb = body("triangle", smooth, sj.GaussQuadrature(3, k, 0.0))
            rows.append(
                ("gauss", 9 * k * k, [rel(b, *node_sum(gb, *vb_about(c)), refs[n]) for n, c in cs.items()])
            )
        orders = [(n, 1) for n in ALONG] if not smooth else SMOOTH_ORDERS
        for along, radial in orders:
            rule = sj.CentredRule(along=along, radial=radial)
            nodes = 3 * along * (radial if smooth else 1)
            rows.append(
                (
                    "centred",
                    nodes,
                    [rel(b, *rule.body_frame(b, *vb_about(c)), refs[n]) for n, c in cs.items()],
                )
            )
        if not smooth:
            eb = body("triangle", False, sj.EdgeIntegrals())
            rows.append(
                (
                    "edges",
                    3,
                    [rel(b, *eb.friction.body_frame(eb, *vb_about(c)), refs[n]) for n, c in cs.items()],
                )
            )
        label = "smooth rho" if smooth else "constant rho"
        lines += [f"\n### Triangle, {label}: max relative error (force / mu g m, torque / mu g m L)\n"]
        lines += [
            "| rule | nodes per evaluation | " + " | ".join(cs) + " |",
            "|---|---:|" + "---:|" * len(cs),
        ]
        for name, nodes, errs in rows:
            lines.append(f"| {name} | {nodes} | " + " | ".join(f"{e:.1e}" for e in errs) + " |")
        results["accuracy_" + label] = [dict(rule=n, nodes=m, errors=dict(zip(cs, e))) for n, m, e in rows]
    lines.append(
        "\nCentred rule nodes: 3 edges x `along` (x `radial` for smooth rho); far beyond the switch the "
        "default rule hands over to its body-fixed cloud (36 nodes, 144 for smooth rho), as in the rows' "
        "far column. Gauss: GaussQuadrature(3, k, smoothing=0), 9 k^2 nodes.\n"
    )


def plot(results):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    for ax, label in zip(axes, ("constant rho", "smooth rho")):
        rows = results["accuracy_" + label]
        for rule, style in (("gauss", "o-"), ("centred", "s-"), ("edges", "*")):
            pts = [r for r in rows if r["rule"] == rule]
            if not pts:
                continue
            for k, (centre, colour) in enumerate(zip(pts[0]["errors"], ("C0", "C1", "C2"))):
                x = [p["nodes"] for p in pts]
                y = [max(p["errors"][centre], 1e-17) for p in pts]
                ax.loglog(x, y, style, color=colour, label=f"{rule}, {centre}", ms=5)
        ax.set_title(f"triangle, {label}")
        ax.set_xlabel("nodes per evaluation")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("max relative error")
    axes[0].set_title("triangle, constant rho (edge integrals = reference, drawn at 1e-17)", fontsize=9)
    axes[0].legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    fig.savefig(OUT.with_suffix(".png"), dpi=120)


def switch(results, lines):
    """Fan (centred) and body-fixed cloud errors against |c| / radius, and the jump at the switch."""
    lines += ["\n## Where the centred rule switches to the body-fixed cloud\n"]
    for smooth in (False, True):
        b = body("pentagon", smooth)
        rule = b.friction
        ref_rule = sj.CentredRule(along=48, radial=48, switch=1e9, smooth_switch=1e9)
        at = rule.smooth_switch if smooth else rule.switch
        dists = [1.25, 1.5, 2.0, 3.0, 5.0, 8.0, 12.0] if not smooth else [1.25, 1.5, 1.75, 2.0, 2.5, 3.0]
        ang = np.linspace(0, 2 * np.pi, 13)[:-1]
        fan_rule = sj.CentredRule(switch=1e9, smooth_switch=1e9)
        exact = body("pentagon", False, sj.EdgeIntegrals(switch=1e9))
        rows = []
        for dist in sorted(set(dists) | {at}):
            ef, ec, jump = 0.0, 0.0, 0.0
            for a in ang:
                c = dist * float(b.radius) * np.array([np.cos(a), np.sin(a)])
                if smooth:
                    fr, tr = ref_rule.body_frame(b, *vb_about(c))
                else:
                    fr, tr = exact.friction.body_frame(exact, *vb_about(c))
                ref = np.array([*np.asarray(fr), float(tr)])
                fan = fan_rule.body_frame(b, *vb_about(c))
                cloud = node_sum(b, *vb_about(c))
                ef, ec = max(ef, rel(b, *fan, ref)), max(ec, rel(b, *cloud, ref))
                jump = max(jump, rel(b, *fan, np.array([*np.asarray(cloud[0]), float(cloud[1])])))
            rows.append((dist, ef, ec, jump))
        label = "smooth rho" if smooth else "constant rho"
        ref_name = "CentredRule(48, 48) (checked against scipy in tests)" if smooth else "EdgeIntegrals"
        lines += [
            f"\n**Pentagon, {label}**, reference {ref_name}, max over 12 directions; default switch "
            f"{at:g} radii, cloud GaussQuadrature rule {rule.node_rule(smooth)}\n"
        ]
        lines += ["| abs(c) / radius | fan error | cloud error | fan - cloud |", "|---:|---:|---:|---:|"]
        for dist, ef, ec, jump in rows:
            mark = " (switch)" if dist == at else ""
            lines.append(f"| {dist:g}{mark} | {ef:.1e} | {ec:.1e} | {jump:.1e} |")
        results["switch_" + label] = dict(at=at, rows=rows)


def cost(results, lines, n_states=2000, repeats=7):
    rng = np.random.default_rng(0)
    vs = jnp.asarray(
        np.stack([rng.normal(0, 1, n_states), rng.normal(0, 1, n_states), rng.normal(0, 10, n_states)], 1)
    )
    th = jnp.asarray(rng.uniform(-np.pi, np.pi, n_states))
    rules = {
        "GaussQuadrature() (old default)": sj.GaussQuadrature(),
        "CentredRule() (default)": None,
        "EdgeIntegrals()": sj.EdgeIntegrals(),
    }
    load = os.getloadavg()[0]
    lines += [
        f"\n## Cost per friction evaluation (jit + vmap over {n_states} states, best of {repeats}; "
        f"load average {load:.2f} on {os.cpu_count()} cores)\n"
    ]
    lines += [
        "| rule | rho | " + " | ".join(f"{s} us" for s in SHAPES) + " |",
        "|---|---|" + "---:|" * len(SHAPES),
    ]
    out = {}
    for name, fr in rules.items():
        for smooth in (False, True):
            if smooth and isinstance(fr, sj.EdgeIntegrals):
                continue
            cells = []
            for shape in SHAPES:
                b = body(shape, smooth, fr)
                f = jax.jit(jax.vmap(lambda v, t, b=b: sj.friction(b, v, t)))
                f(vs, th).block_until_ready()
                best = np.inf
                for _ in range(repeats):
                    t0 = time.perf_counter()
                    f(vs, th).block_until_ready()
                    best = min(best, time.perf_counter() - t0)
                out[f"{name} | {'smooth' if smooth else 'constant'} | {shape}"] = best / n_states * 1e6
                cells.append(f"{best / n_states * 1e6:.2f}")
            lines.append(f"| {name} | {'smooth' if smooth else 'constant'} | " + " | ".join(cells) + " |")
    results["cost_us"] = out
    results["load_average"] = load


@eqx.filter_jit
def _slides(b, vs, settings=sj.SolverSettings()):
    tr = jax.vmap(lambda v: sj.simulate(b, v, settings=settings))(vs)
    return tr.final_pose, tr.steps, tr.status


def steps(results, lines, n=24):
    rng = np.random.default_rng(7)
    speed, d = rng.uniform(0.2, 1.0, n), rng.uniform(0, 2 * np.pi, n)
    w = rng.uniform(5, 30, n) * rng.choice([-1.0, 1.0], n)
    vs = jnp.asarray(np.stack([speed * np.cos(d), speed * np.sin(d), w], 1))
    lines += [
        f"\n## Steps per solve: {n} spin-heavy launches of the triangle "
        "(abs(v) 0.2-1 m/s, abs(w) 5-30 rad/s), "
        "default solver settings (Tsit5, rtol = atol = 1e-9)\n"
    ]
    lines += [
        "| rho | rule | steps mean | steps max | final pose vs reference, max | all stopped |",
        "|---|---|---:|---:|---:|---|",
    ]
    out = {}
    for smooth in (False, True):
        ref_rule = sj.EdgeIntegrals() if not smooth else sj.CentredRule(along=40, radial=20)
        ref_pose, _, _ = map(np.asarray, _slides(body("triangle", smooth, ref_rule), vs))
        rules = {"EdgeIntegrals()": sj.EdgeIntegrals()} if not smooth else {}
        rules.update({"CentredRule()": None, "GaussQuadrature()": sj.GaussQuadrature()})
        for name, fr in rules.items():
            pose, st, status = map(np.asarray, _slides(body("triangle", smooth, fr), vs))
            err = float(np.abs(pose - ref_pose).max())
            label = "smooth" if smooth else "constant"
            out[f"{label} | {name}"] = dict(mean=float(st.mean()), max=int(st.max()), pose_error=err)
            lines.append(
                f"| {label} | {name} | {st.mean():.1f} | {st.max()} | {err:.1e} "
                f"| {bool(np.all(status == 0))} |"
            )
    lines.append(
        "\nReference: EdgeIntegrals (constant), CentredRule(along=40, radial=20) (smooth), same settings.\n"
    )
    results["steps"] = out


@eqx.filter_jit
def _plans(b, goals):
    p = jax.vmap(lambda g: sj.plan(b, g))(goals)
    tight = sj.SolverSettings(rtol=1e-11, atol=1e-11, max_steps=8192)
    land = jax.vmap(lambda v: sj.simulate(b, v, settings=tight))(p.velocity)
    return p.converged, p.iterations, land.final_pose


def landings(results, lines):
    rng = np.random.default_rng(11)
    goals = [[1.5, 2.0, 1.0], [0.05, 0.0, 3.0], [0.0, 0.0, 3.0], [0.0, 0.0, -3.0]]
    for _ in range(12):
        d, a = rng.uniform(0.02, 0.3), rng.uniform(0, 2 * np.pi)
        goals.append([d * np.cos(a), d * np.sin(a), rng.choice([-1, 1]) * rng.uniform(1.5, 3.0)])
    goals = jnp.asarray(goals)
    lines += [
        f"\n## Landing errors of default plans (Newton, event form), {len(goals)} goals: the paper's, "
        "(0.05 m, 3 rad), pure spins of +-3 rad and 12 rotation-heavy ones (0.02-0.3 m, 1.5-3 rad); "
        "plans re-simulated at rtol 1e-11\n"
    ]
    lines += [
        "| body | converged | iterations mean | landing error max | median |",
        "|---|---|---:|---:|---:|",
    ]
    out = {}
    for name, b in (
        ("triangle, constant", body("triangle", False)),
        ("triangle, smooth rho", body("triangle", True)),
        (
            "uneven rectangle",
            sj.Body.regions(
                [
                    ([(0, 0), (0.1, 0), (0.1, 0.1), (0, 0.1)], 100.0),
                    ([(0.1, 0), (0.2, 0), (0.2, 0.1), (0.1, 0.1)], 200.0),
                ],
                MU,
                G,
            ),
        ),
    ):
        conv, it, pose = map(np.asarray, _plans(b, goals))
        err = np.abs(pose - np.asarray(goals)).max(axis=1)
        out[name] = dict(converged=int(conv.sum()), errors=err.tolist())
        lines.append(
            f"| {name} | {conv.sum()}/{len(goals)} | {it.mean():.1f} | {err.max():.1e} "
            f"| {np.median(err):.1e} |"
        )
    results["landings"] = out


def main():
    t0 = time.time()
    results, lines = (
        {},
        [
            "# Friction accuracy: the centred rule (default) vs the body-fixed cloud and edge integrals\n",
            "Generated by `benchmarks/friction_accuracy.py` (float64, CPU). Paper's bodies (Sec. 5), "
            f"mu = {MU}, g = {G}; constant rho = {RHO:g} kg/m^2, smooth rho = 200 (1 + 3x + 2y^2 + "
            f"0.5 sin 20x) (as-given frame). Commit {commit()}; `uptime` at the start: {uptime()}.\n",
            "## Error against nodes per evaluation\n",
        ],
    )
    for part in (accuracy, switch, cost, steps, landings):
        t = time.time()
        part(results, lines)
        print(f"{part.__name__}: {time.time() - t:.0f} s", flush=True)
    plot(results)
    lines.append(
        f"\nRun time {time.time() - t0:.0f} s; device {jax.devices()[0].device_kind}. "
        "Plot: friction_accuracy.png.\n"
    )
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.with_suffix(".md").write_text("\n".join(lines))
    OUT.with_suffix(".json").write_text(json.dumps(results, indent=1, default=float))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
