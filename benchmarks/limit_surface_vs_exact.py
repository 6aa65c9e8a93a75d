"""Limit-surface friction (ellipsoid, convex quartic) against exact pressure-integrated friction.

For the paper's four bodies (slidejax/examples/*.toml), a non-convex L and a strongly
non-uniform pressure (a 4 x 4 grid of densities from 20 to 800 kg/m^2), each with its exact
friction (`EdgeIntegrals`, exact for piecewise-constant density):
- wrench fit error |u - u_exact| (dimensionless, u = -(F, T/L) / (mu g m), |u| <= 1): RMS and
  max over the fit's 400 twist directions, and over 2000 held-out random directions;
- forward final-pose error of the model against exact friction, same initial velocities;
- landing error: plans made with each model (Newton, event formulation), re-simulated with
  exact friction: median and max over random goals (distance 0.05-3 m, any direction,
  rotation -3..3 rad), max(|dX|, |dY|) in m and |dtheta| in rad;
- speed: wall time per plan of a vmapped batch, after compilation, every model in the same run.

    .venv/bin/python benchmarks/limit_surface_vs_exact.py [--goals 200] [--velocities 200]

Writes benchmarks/results/limit_surface_vs_exact.{md,json,png}.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import slidejax as sj
from slidejax._friction._limit_surface import exact_wrenches

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from provenance import commit  # noqa: E402

HERE = pathlib.Path(__file__).parent
EXAMPLES = pathlib.Path(sj.__file__).parent / "examples"
L_SHAPE = [(0.0, 0.0), (0.2, 0.0), (0.2, 0.05), (0.05, 0.05), (0.05, 0.2), (0.0, 0.2)]
MODELS = ("exact", "ellipsoid", "quartic")


def bodies() -> dict:
    exact = sj.EdgeIntegrals()
    out = {
        n: sj.load_body(EXAMPLES / f"{n}.toml").with_friction(exact)
        for n in ("triangle", "rectangle", "pentagon", "uneven_rectangle")
    }
    out["l_shape"] = sj.Body.polygon(L_SHAPE, 200.0, 0.5, 9.8, friction=exact)
    rho = 20.0 * 40.0 ** (np.add.outer(np.arange(4), np.arange(4)) / 6.0)  # 20 .. 800, corner to corner
    out["nonuniform_grid"] = sj.Body.grid((0.2, 0.2), 4, 4, rho, 0.5, 9.8, friction=exact)
    return out


def random_goals(n, rng):
    d = rng.uniform(0.05, 3.0, n)
    a = rng.uniform(-np.pi, np.pi, n)
    return np.stack([d * np.cos(a), d * np.sin(a), rng.uniform(-3.0, 3.0, n)], axis=1)


def pose_error(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return np.maximum(np.abs(a[:, 0] - b[:, 0]), np.abs(a[:, 1] - b[:, 1])), np.abs(a[:, 2] - b[:, 2])


def stats(x):
    x = np.asarray(x)
    return {"median": float(np.median(x)), "max": float(np.max(x))}


def run_body(name, exact, goals, velocities, rng):
    row = {"body": name}
    fits = {k: sj.LimitSurface.fit(exact, k) for k in ("ellipsoid", "quartic")}
    t = rng.normal(size=(2000, 3))
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    u = np.asarray(exact_wrenches(exact, jnp.asarray(t)))
    simulate = {}
    for model in MODELS:
        body = exact if model == "exact" else exact.with_friction(fits[model])
        simulate[model] = jax.jit(jax.vmap(lambda v, b=body: sj.simulate(b, v).final_pose))
        if model != "exact":
            pred = np.asarray(jax.jit(jax.vmap(fits[model].wrench))(jnp.asarray(t)))
            err = np.linalg.norm(pred - u, axis=1)
            row[f"{model}_fit_rms"], row[f"{model}_fit_max"] = fits[model].fit_error
            row[f"{model}_heldout_rms"], row[f"{model}_heldout_max"] = (
                float(np.sqrt(np.mean(err**2))),
                float(err.max()),
            )
    ref = np.asarray(simulate["exact"](jnp.asarray(velocities)))
    for model in MODELS[1:]:
        pos, ang = pose_error(simulate[model](jnp.asarray(velocities)), ref)
        row[f"{model}_forward_pos"], row[f"{model}_forward_ang"] = stats(pos), stats(ang)
    landing = {}
    for model in MODELS:
        body = exact if model == "exact" else exact.with_friction(fits[model])
        t0 = time.perf_counter()
        plan = jax.jit(jax.vmap(lambda g, b=body: sj.plan(b, g))).lower(jnp.asarray(goals)).compile()
        compile_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        p = jax.block_until_ready(plan(jnp.asarray(goals)))
        per_plan = (time.perf_counter() - t0) / len(goals)
        land = np.asarray(simulate["exact"](p.velocity))
        pos, ang = pose_error(land, goals)
        ok = np.asarray(p.converged)
        row[f"{model}_plan"] = {
            "converged": float(ok.mean()),
            "landing_pos": stats(pos[ok]) if ok.any() else None,
            "landing_ang": stats(ang[ok]) if ok.any() else None,
            "ms_per_plan": 1e3 * per_plan,
            "compile_s": compile_s,
        }
        landing[model] = np.maximum(pos[ok], ang[ok])
    return row, landing, fits


def write(rows, landing, surfaces, args, load):
    out = HERE / "results"
    out.mkdir(exist_ok=True)
    hist = {b: {m: np.asarray(x).tolist() for m, x in land.items()} for b, land in landing.items()}
    meta = {"goals": args.goals, "velocities": args.velocities, "uptime": load, "cpus": os.cpu_count()}
    meta["commit"] = commit()
    (out / "limit_surface_vs_exact.json").write_text(
        json.dumps({"meta": meta, "rows": rows, "surfaces": surfaces, "landing": hist})
    )
    lines = [
        "# Limit surfaces vs exact friction",
        "",
        f"{args.goals} random goals and {args.velocities} random initial velocities per body "
        f"(1000 goals were asked for; this shared 2-core machine fits {args.goals}). "
        f"Commit {meta['commit']}. Load: `{load}`.",
        "Wrench error: |u - u_exact|, u = -(F, T/L)/(mu g m) (|u| <= 1), fit samples / held-out. "
        "Forward: final pose, model vs exact, same velocity (median / max, m and rad). Landing: the "
        "plan of each model re-simulated with exact friction (median / max over converged plans). "
        "Speed: ms per plan, vmapped batch, compiled, same run.",
        "",
        "| body | model | wrench RMS / max (fit) | held-out RMS / max | forward pos med / max (m) "
        "| forward ang med / max | landing pos med / max (m) | landing ang med / max (rad) "
        "| converged | ms/plan |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        for m in MODELS:
            p = r[f"{m}_plan"]
            lp, la = (
                p["landing_pos"] or {"median": np.nan, "max": np.nan},
                p["landing_ang"] or {"median": np.nan, "max": np.nan},
            )
            if m == "exact":
                w = h = fp = fa = "-"
            else:
                w = f"{r[f'{m}_fit_rms']:.3g} / {r[f'{m}_fit_max']:.3g}"
                h = f"{r[f'{m}_heldout_rms']:.3g} / {r[f'{m}_heldout_max']:.3g}"
                fp = f"{r[f'{m}_forward_pos']['median']:.2g} / {r[f'{m}_forward_pos']['max']:.2g}"
                fa = f"{r[f'{m}_forward_ang']['median']:.2g} / {r[f'{m}_forward_ang']['max']:.2g}"
            lines.append(
                f"| {r['body']} | {m} | {w} | {h} | {fp} | {fa} | {lp['median']:.2g} / {lp['max']:.2g} | "
                f"{la['median']:.2g} / {la['max']:.2g} | {p['converged']:.3f} | {p['ms_per_plan']:.2f} |"
            )
    (out / "limit_surface_vs_exact.md").write_text("\n".join(lines) + "\n")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 3, figsize=(13, 7), sharex=True)
    bins = np.logspace(-12, 0.5, 45)
    for ax, (name, land) in zip(axes.ravel(), landing.items()):
        for m in MODELS:
            ax.hist(np.maximum(land[m], 1e-12), bins=bins, histtype="step", label=m)
        ax.set_xscale("log")
        ax.set_title(name)
    axes[0, 0].legend()
    for ax in axes[1]:
        ax.set_xlabel("landing error in exact physics, max(|dX|, |dY|, |dtheta|) (m, rad)")
    fig.tight_layout()
    fig.savefig(out / "limit_surface_vs_exact.png", dpi=110)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--goals", type=int, default=200)
    parser.add_argument("--velocities", type=int, default=200)
    parser.add_argument("--bodies", nargs="*", default=None, help="a subset, for a quick check")
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    goals = random_goals(args.goals, rng)
    velocities = np.c_[rng.uniform(-2, 2, (args.velocities, 2)), rng.uniform(-15, 15, args.velocities)]
    rows, landing, surfaces = [], {}, {}
    for name, exact in bodies().items():
        if args.bodies and name not in args.bodies:
            continue
        t0 = time.perf_counter()
        row, land, fits = run_body(name, exact, goals, velocities, rng)
        rows.append(row)
        landing[name] = land
        surfaces[name] = {k: list(f.coefficients) for k, f in fits.items()}
        print(f"{name}: {time.perf_counter() - t0:.0f} s", flush=True)
    write(rows, landing, surfaces, args, os.popen("uptime").read().strip())


if __name__ == "__main__":
    main()
