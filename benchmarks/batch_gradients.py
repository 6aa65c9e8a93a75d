"""Gradients at batch speed: `jax.grad` through `plan_batch` against `vmap(jacrev(plan))`.

In one run, on a 3 x 3 density grid (`Body.grid`, mu plus nine cell densities):
- plans/s of `plan_batch` (warm), the gradient of a scalar loss over the rows (plans
  included, warm) and the backward pass alone (the slides' Jacobians and the implicit
  solves), as rows/s;
- the baseline of the issue, `jax.jit(jax.vmap(jax.jacrev(lambda mu, g:
  sj.plan(body.replace(mu=mu), g, method="newton").velocity), in_axes=(None, 0)))` on
  `--baseline-goals` goals: its compilation and its rows/s;
- the first gradient in a fresh process with empty caches (`SLIDEJAX_CACHE_DIR` and JAX's
  compilation cache in a new temporary folder): seconds from the call to the answer;
- accuracy: the derivatives of the planned velocity and stop time in each parameter kind,
  the goals and the starts, against central differences of plans re-solved at tight
  tolerances, on the paper's triangle, a non-convex L and a smooth rho(x, y) body.

    PYTHONPATH=. .venv/bin/python benchmarks/batch_gradients.py [--rows 10000] [--baseline-goals 64]

Writes benchmarks/results/batch_gradients.{md,json}, naming the commit and the load.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import slidejax as sj
import slidejax._batch._backward as _backward
from slidejax._batch._parallel import default_threads

sys.path.insert(0, str(Path(__file__).parent))
from provenance import commit, uptime  # noqa: E402

OUT = Path(__file__).parent / "results"
A = np.pi / 6
TRIANGLE = [(0.0, 0.0), (0.2, 0.0), (0.17 * np.cos(A), 0.17 * np.sin(A))]
L_SHAPE = [(0.0, 0.0), (0.2, 0.0), (0.2, 0.05), (0.05, 0.05), (0.05, 0.2), (0.0, 0.2)]
PENTAGON = [(0.0, 0.0), (0.2, 0.0), (0.175, 0.1), (0.15, 0.2), (0.1, 0.15)]
RHO_GRID = 200.0 * (1.0 + 0.3 * np.arange(9).reshape(3, 3) / 8.0)
TIGHT = dict(
    tol=sj.Tolerance(position=1e-11, angle=1e-11),
    settings=sj.SolverSettings(rtol=1e-12, atol=1e-12),
    check_settings=sj.SolverSettings(rtol=1e-13, atol=1e-13),
    warm_start=False,
)


def smooth_density(x, y, c):
    """rho(x, y) = c0 (1 + c1 x + c2 y^2 + 0.5 sin 20 x), kg/m^2 (the design notes' body)."""
    return c[0] * (1.0 + c[1] * x + c[2] * y**2 + 0.5 * jnp.sin(20.0 * x))


def grid_body():
    return sj.Body.grid((0.2, 0.1), 3, 3, RHO_GRID, 0.5, 9.8)


def goals_for(n, seed=0):
    rng = np.random.default_rng(seed)
    r, phi = rng.uniform(0.3, 1.5, n), rng.uniform(-np.pi, np.pi, n)
    return np.c_[r * np.cos(phi), r * np.sin(phi), rng.uniform(-1.5, 1.5, n)]


def loss_fn(body, goals):
    def loss(mu, rho):
        p = sj.converged_only(sj.plan_batch(body.replace(mu=mu, region_density=rho), goals))
        return jnp.sum(jnp.linalg.norm(p.velocity[:, :2], axis=1)) / jnp.sum(p.converged)

    return jax.grad(loss, argnums=(0, 1))


def throughput(rows: int) -> dict:
    body = grid_body()
    goals = goals_for(rows)
    mu, rho = body.mu, body.region_density
    grad = loss_fn(body, goals)
    warm = goals_for(64, seed=1)
    grad_warm = loss_fn(body, warm)
    t0 = time.perf_counter()
    jax.block_until_ready(grad_warm(mu, rho))  # compiles everything the timed calls use
    warmup = time.perf_counter() - t0
    t0, c0 = time.perf_counter(), time.process_time()
    plan = sj.plan_batch(body, goals)
    t_plan, c_plan = time.perf_counter() - t0, time.process_time() - c0
    t0, c0 = time.perf_counter(), time.process_time()
    g = jax.block_until_ready(grad(mu, rho))
    t_grad, c_grad = time.perf_counter() - t0, time.process_time() - c0
    ok = np.asarray(plan.converged)
    v_local = np.asarray(plan.velocity)[ok]  # starts at the origin: the start frame is the world
    names = ("mu", "region_density")
    t0, c0 = time.perf_counter(), time.process_time()
    jac = _backward.slide_jacobians(body, False, names, v_local, threads=default_threads())
    _backward.implicit_derivatives(jac)
    t_back, c_back = time.perf_counter() - t0, time.process_time() - c0
    return dict(
        rows=rows,
        converged=float(np.mean(ok)),
        warmup_s=warmup,
        plans_per_s=rows / t_plan,
        gradient_rows_per_s=rows / t_grad,
        backward_rows_per_s=int(ok.sum()) / t_back,
        # per CPU-second of the process (all its threads): comparable on a loaded machine
        plans_per_cpu_s=rows / c_plan,
        gradient_rows_per_cpu_s=rows / c_grad,
        backward_rows_per_cpu_s=int(ok.sum()) / c_back,
        gradient_finite=bool(np.all(np.isfinite(g[0])) and np.all(np.isfinite(g[1]))),
    )


def baseline(n: int) -> dict:
    body = sj.Body.grid((0.2, 0.1), 3, 3, RHO_GRID, 0.5, 9.8)
    goals = jnp.asarray(goals_for(n, seed=2))

    def velocity(mu, g):
        return sj.plan(body.replace(mu=mu), g, method="newton").velocity

    fn = jax.jit(jax.vmap(jax.jacrev(velocity), in_axes=(None, 0)))
    t0 = time.perf_counter()
    compiled = fn.lower(body.mu, goals).compile()
    t_compile = time.perf_counter() - t0
    t0 = time.perf_counter()
    d = jax.block_until_ready(compiled(body.mu, goals))
    t_run = time.perf_counter() - t0
    ours = sj.velocity_sensitivities(body, np.asarray(goals), params=("mu",)).velocity["mu"]
    agree = float(np.nanmax(np.abs(np.asarray(d) - ours)) / np.nanmax(np.abs(ours)))
    return dict(goals=n, compile_s=t_compile, rows_per_s=n / t_run, max_relative_difference=agree)


COLD = """
import time, numpy as np, jax, jax.numpy as jnp
t0 = time.perf_counter()
import slidejax as sj
sys_path = __import__("sys").path.insert(0, {here!r})
from batch_gradients import grid_body, goals_for, loss_fn
body = grid_body()
g = jax.block_until_ready(loss_fn(body, goals_for(64))(body.mu, body.region_density))
from slidejax._compiled import _aot
print({{"first_gradient_s": time.perf_counter() - t0, "executables": _aot.TIMINGS}})
"""


def cold_start() -> dict:
    with tempfile.TemporaryDirectory(prefix="slidejax-cold-") as tmp:
        env = dict(os.environ, SLIDEJAX_CACHE_DIR=tmp, JAX_COMPILATION_CACHE_DIR=str(Path(tmp) / "jax"))
        env["PYTHONPATH"] = os.pathsep.join([str(Path(__file__).parent.parent), env.get("PYTHONPATH", "")])
        code = COLD.format(here=str(Path(__file__).parent))
        t0 = time.perf_counter()
        out = subprocess.run(
            [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
        )
        total = time.perf_counter() - t0
    info = eval(out.stdout.strip().splitlines()[-1], {"__builtins__": {}})  # our own dict literal
    compile_s = sum(sum(v.values()) for v in info["executables"].values())
    return dict(process_s=total, first_gradient_s=info["first_gradient_s"], executables_s=compile_s)


COM_HEIGHT = 0.02  # m: com_height's derivative is taken on the body raised this high (load transfer)


def accuracy_bodies():
    return {
        "triangle": (sj.Body.polygon(TRIANGLE, 200.0, 0.5, 9.8), ("mu", "region_density", "com_height")),
        "L": (sj.Body.polygon(L_SHAPE, 200.0, 0.5, 9.8), ("mu", "region_density", "com_height")),
        "smooth": (
            sj.Body.polygon(PENTAGON, smooth_density, 0.5, 9.8, density_params=jnp.array([200.0, 3.0, 2.0])),
            ("mu", "density_params", "com_height"),
        ),
    }


def accuracy(n: int) -> list[dict]:
    rows = []
    rng = np.random.default_rng(5)
    for label, (body, params) in accuracy_bodies().items():
        goals = goals_for(n, seed=3)
        starts = np.c_[rng.uniform(-0.3, 0.3, (n, 2)), rng.uniform(-1, 1, n)]

        def planned(body, goals, starts):
            p = sj.plan_batch(body, goals, starts)
            return p.velocity, p.stop_time

        def tight(body, goals, starts):
            p = sj.plan_batch(body, goals, starts, **TIGHT)
            return np.asarray(p.velocity), np.asarray(p.stop_time)

        dv_g, dt_g = jax.jacrev(lambda g: planned(body, g, starts))(goals)
        dv_s, dt_s = jax.jacrev(lambda s: planned(body, goals, s))(starts)
        kinds = []
        for name in params:
            base = body.replace(com_height=COM_HEIGHT) if name == "com_height" else body
            sens = sj.velocity_sensitivities(base, goals, starts, params=(name,))
            flat = np.ravel(np.asarray(getattr(base, name)))
            for k in range(flat.size):
                h = 1e-6 * max(1.0, abs(flat[k]))
                moved = [flat.copy(), flat.copy()]
                moved[0][k] += h
                moved[1][k] -= h
                outs = [
                    tight(base.replace(**{name: m.reshape(np.shape(getattr(base, name)))}), goals, starts)
                    for m in moved
                ]
                ad_v = sens.velocity[name].reshape(n, 3, -1)[:, :, k]
                ad_t = sens.stop_time[name].reshape(n, -1)[:, k]
                kinds.append((f"{name}[{k}]" if flat.size > 1 else name, outs, h, ad_v, ad_t))
        for what, dv, dt in (("goal", dv_g, dt_g), ("start", dv_s, dt_s)):
            for c in range(3):
                h = 1e-6
                outs = []
                for sign in (1, -1):
                    g2, s2 = goals.copy(), starts.copy()
                    (g2 if what == "goal" else s2)[:, c] += sign * h
                    outs.append(tight(body, g2, s2))
                idx = np.arange(n)
                kinds.append(
                    (f"{what}[{c}]", outs, h, np.asarray(dv)[idx, :, idx, c], np.asarray(dt)[idx, idx, c])
                )
        for name, outs, h, ad_v, ad_t in kinds:
            fd_v = (outs[0][0] - outs[1][0]) / (2 * h)
            fd_t = (outs[0][1] - outs[1][1]) / (2 * h)
            rows.append(
                dict(
                    body=label,
                    parameter=name,
                    velocity=float(np.max(np.abs(ad_v - fd_v)) / np.max(np.abs(fd_v))),
                    stop_time=float(np.max(np.abs(ad_t - fd_t)) / max(np.max(np.abs(fd_t)), 1e-300)),
                )
            )
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rows", type=int, default=10_000)
    ap.add_argument("--baseline-goals", type=int, default=64)
    ap.add_argument("--accuracy-goals", type=int, default=4)
    ap.add_argument("--skip", nargs="*", default=[], choices=["baseline", "cold", "accuracy"])
    args = ap.parse_args()
    before = uptime()
    t0 = time.perf_counter()
    result = dict(commit=commit(), uptime_before=before, jax=jax.__version__)
    result.update(cold=None, throughput=None, baseline=None, accuracy=[])
    parts = [
        ("throughput", lambda: throughput(args.rows)),
        ("baseline", lambda: baseline(args.baseline_goals)),
        ("accuracy", lambda: accuracy(args.accuracy_goals)),
        ("cold", cold_start),
    ]
    for name, run in parts:  # each part written as soon as it is measured
        if name in args.skip:
            continue
        result[name] = run()
        result["uptime_after"], result["total_s"] = uptime(), time.perf_counter() - t0
        OUT.mkdir(exist_ok=True)
        (OUT / "batch_gradients.json").write_text(json.dumps(result, indent=1))
        (OUT / "batch_gradients.md").write_text(report(result))
        print(report(result), flush=True)


def report(r: dict) -> str:
    t, b, c = r["throughput"] or {}, r["baseline"], r["cold"]
    lines = [
        "# Gradients through plan_batch",
        "",
        f"Commit {r['commit']}; jax {r['jax']} on CPU, 2 shared cores. "
        f"`uptime` before: {r['uptime_before']}; after: {r['uptime_after']}. "
        "Body: a 0.2 x 0.1 m rectangle as a 3 x 3 density grid (`Body.grid`, CentredRule); "
        "the gradient in mu and the nine densities of a mean planned launch speed.",
        "",
        "| measure | rows | rows/s | x baseline | rows per CPU-s |",
        "|---|---:|---:|---:|---:|",
    ]
    base = b["rows_per_s"] if b else float("nan")
    for name, key, cpu in (
        ("plan_batch (warm)", "plans_per_s", "plans_per_cpu_s"),
        ("jax.grad, plans included", "gradient_rows_per_s", "gradient_rows_per_cpu_s"),
        ("backward pass alone", "backward_rows_per_s", "backward_rows_per_cpu_s"),
    ):
        if t:
            lines.append(
                f"| {name} | {t['rows']} | {t[key]:.1f} | {t[key] / base:.1f} | {t.get(cpu, np.nan):.1f} |"
            )
    if b and t:
        lines.append(
            f"| baseline vmap(jacrev(plan newton)), mu only | {b['goals']} | {b['rows_per_s']:.1f} | 1.0 | |"
        )
        lines += [
            "",
            f"Baseline compilation {b['compile_s']:.1f} s; its derivatives agree with ours to "
            f"{b['max_relative_difference']:.1e} (max relative). "
            f"Converged rows: {100 * t['converged']:.2f} %; gradient finite: {t['gradient_finite']}; "
            f"warm-up (compilation) of the timed calls {t['warmup_s']:.1f} s.",
        ]
    if c:
        lines += [
            "",
            f"Fresh process, empty caches: first gradient (64 goals) {c['first_gradient_s']:.1f} s after the "
            f"import began ({c['executables_s']:.1f} s of it tracing and compiling slidejax's executables); "
            f"the process {c['process_s']:.1f} s.",
        ]
    if r["accuracy"]:
        lines += [
            "",
            "Accuracy: max |AD - FD| / max |FD| over the rows, FD central over plans re-solved at "
            "tolerance 1e-11 with rtol 1e-12 slides. Bodies: the paper's triangle, a non-convex L "
            "and a pentagon of smooth rho(x, y) = c0 (1 + c1 x + c2 y^2 + 0.5 sin 20 x); goals and "
            f"starts at random; com_height on the body raised to {COM_HEIGHT} m (load transfer).",
            "",
            "| body | parameter | velocity | stop time |",
            "|---|---|---:|---:|",
        ]
        lines += [
            f"| {a['body']} | {a['parameter']} | {a['velocity']:.1e} | {a['stop_time']:.1e} |"
            for a in r["accuracy"]
        ]
    lines += ["", f"Total benchmark time {r['total_s']:.0f} s."]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
