"""Throughput of `slidejax.plan_batch` against batch size, and against a plain SciPy planner.

Bodies: the paper's triangle and pentagon (rho 200, mu 0.5, g 9.8). Goals: distance
0.3-3 m in any direction, rotation -3..3 rad, pose tolerance 1e-6 (the default). Two
configurations of the planner (event formulation):
- `default`: the library defaults: GaussQuadrature(3, 4) friction (144 nodes per
  triangle), Newton with the exact Jacobian, rtol = atol = 1e-9;
- `fast`: exact friction, EdgeIntegrals(fallback_order=3) (closed-form edge integrals, the
  node cloud only for near-pure translation), Broyden (paper Alg. 2), rtol = atol = 1e-8.
Accuracy: both are compared on the first 100 goals with `exact` (EdgeIntegrals(), Newton,
rtol 1e-9), the most accurate model and solver in the library.
The SciPy baseline (`scipy_baseline.py`) plans the first goals with the default node cloud,
in the same model and algorithm as `default`; its cost is set by Python overhead, hardly
by the node count (16 vs 144 nodes measured 3.5 vs 3.0 plans/s).

Runs unchanged on a GPU machine (plan_batch shards over jax.devices(); workers are for CPU).
Writes benchmarks/results/batch_throughput.{json,md}.

    python benchmarks/batch_throughput.py [--sizes 1 10 100 1000 10000] [--bodies triangle pentagon]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import sys
import time
from pathlib import Path

import jax
import numpy as np

import slidejax as sj

sys.path.insert(0, str(Path(__file__).parent))
from scipy_baseline import body_to_numpy, plan_scipy  # noqa: E402

A = np.pi / 6
SHAPES = {
    "triangle": [(0.0, 0.0), (0.2, 0.0), (0.17 * np.cos(A), 0.17 * np.sin(A))],
    "pentagon": [(0.0, 0.0), (0.2, 0.0), (0.175, 0.1), (0.15, 0.2), (0.1, 0.15)],
}
CONFIGS = {  # friction, ODE settings, root finder
    "fast": (sj.EdgeIntegrals(fallback_order=3), sj.SolverSettings(rtol=1e-8, atol=1e-8), "broyden"),
    "default": (sj.GaussQuadrature(), sj.SolverSettings(), "newton"),
    "exact": (sj.EdgeIntegrals(), sj.SolverSettings(), "newton"),
}
OUT = Path(__file__).parent / "results"


def make_goals(n, seed=0):
    rng = np.random.default_rng(seed)
    d, a, th = rng.uniform(0.3, 3.0, n), rng.uniform(-np.pi, np.pi, n), rng.uniform(-3.0, 3.0, n)
    return np.stack([d * np.cos(a), d * np.sin(a), th], axis=1)


def cpu_seconds():
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def peak_mb():
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    kid = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    return own, kid


def timed(fn):
    t, c = time.perf_counter(), cpu_seconds()
    out = fn()
    return out, time.perf_counter() - t, cpu_seconds() - c


def run_batch(body, goals, config, chunk, workers):
    _, settings, method = CONFIGS[config]
    kw = dict(chunk_size=chunk, workers=workers, settings=settings, method=method)
    out, wall, cpu = timed(lambda: sj.plan_batch(body, goals, **kw))
    n = len(goals)
    row = dict(n=n, workers=workers, wall_s=wall, cpu_s=cpu, plans_per_s=n / wall, plans_per_cpu_s=n / cpu)
    row.update(converged=float(np.mean(np.asarray(out.converged))))
    row.update(iterations_mean=float(np.mean(out.iterations)), ode_solves_mean=float(np.mean(out.ode_solves)))
    return out, row


def scipy_row(body, goals, reference):
    bnp = body_to_numpy(body)
    res, wall, cpu = timed(lambda: [plan_scipy(bnp, g) for g in goals])
    dv = np.abs(np.array([r[0] for r in res]) - reference[: len(goals)])
    return dict(
        n=len(goals),
        plans_per_s=len(goals) / wall,
        plans_per_cpu_s=len(goals) / cpu,
        converged=float(np.mean([r[1] for r in res])),
        nfev_mean=float(np.mean([r[2] for r in res])),
        max_dv_vs_default=float(np.max(dv)),
    )


def bench_body(name, sizes, chunk, cpu_box, n_scipy, log, one_worker_max):
    rows, extra, velocity = [], {}, {}
    goals = make_goals(max(sizes))
    k = min(100, max(sizes))
    for config in ("fast", "default", "exact"):
        friction, settings, _ = CONFIGS[config]
        body = sj.Body.polygon(SHAPES[name], 200.0, 0.5, 9.8, friction=friction)
        extra[f"{config}_nodes"] = int(body.nodes.shape[0])
        # first call: trace + compile + one padded chunk, as much work as any N <= chunk
        _, first, _ = timed(lambda: run_batch(body, goals[:1], config, chunk, 1))
        # default (~5x slower): N = 100 only; exact: the accuracy reference at N = 100
        wanted = {"fast": sizes, "default": [k], "exact": [k]}[config]
        for n in [n for n in wanted if n <= one_worker_max or not cpu_box]:
            out, row = run_batch(body, goals[:n], config, chunk, 1)
            if n <= chunk and f"{config}_compile_s" not in extra:  # one padded chunk, no compiling
                extra[f"{config}_compile_s"] = first - row["wall_s"]
                log(f"{name} {config}: nodes {body.nodes.shape[0]}, compile {first - row['wall_s']:.1f} s")
            if n == k:
                velocity[config] = np.asarray(out.velocity)
                steps = jax.vmap(lambda v: sj.simulate(body, v, settings=settings).steps)(out.velocity)
                extra[f"{config}_steps_per_solve"] = float(np.mean(steps))
            if config != "exact":
                rows.append(dict(body=name, config=config, **row))
                log(f"  N={n} workers=1: {row['plans_per_s']:.1f} plans/s, converged {row['converged']:.4f}")
        if cpu_box and config != "exact":
            two = [n for n in sizes if n >= 1000] if config == "fast" else [1000] * (one_worker_max > 1000)
            for n in two:
                _, row = run_batch(body, goals[:n], config, chunk, 2)
                rows.append(dict(body=name, config=config, **row))
                log(f"  N={n} workers=2: {row['plans_per_s']:.1f} plans/s, converged {row['converged']:.4f}")
        if config == "default":
            extra["scipy"] = scipy_row(body, goals[:n_scipy], velocity["default"])
            log(f"  scipy: {extra['scipy']['plans_per_s']:.2f} plans/s ({n_scipy} goals)")
    for config in ("fast", "default"):
        extra[f"{config}_max_dv_vs_exact"] = float(np.max(np.abs(velocity[config] - velocity["exact"])))
    return rows, extra


def markdown(result):
    lines = [
        "# plan_batch throughput",
        "",
        f"{result['machine']}; load average {result['load_before']:.1f} before, "
        f"{result['load_after']:.1f} after (the 2 CPUs were shared with other jobs, so wall-clock "
        "plans/s are pessimistic; plans per CPU-second is the steadier figure).",
        "",
        "| body | config | N | workers | plans/s | plans/CPU-s | converged | iterations | ODE solves |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in result["rows"]:
        lines.append(
            f"| {r['body']} | {r['config']} | {r['n']} | {r['workers']} | {r['plans_per_s']:.1f} | "
            f"{r['plans_per_cpu_s']:.1f} | {100 * r['converged']:.2f} % | {r['iterations_mean']:.2f} | "
            f"{r['ode_solves_mean']:.1f} |"
        )
    lines += [
        "",
        "| body | config | nodes | compile s | steps/solve | max abs dv vs exact | JAX/SciPy plans/s |",
    ]
    lines += ["|---|---|---:|---:|---:|---:|---:|"]
    for name, ex in result["bodies"].items():
        sp = ex["scipy"]
        for config in ("fast", "default"):
            best = max(
                (r for r in result["rows"] if r["body"] == name and r["config"] == config),
                key=lambda r: (r["n"], r["plans_per_s"]),
            )
            compile_s = ex.get(f"{config}_compile_s", np.nan)
            lines.append(
                f"| {name} | {config} | {ex[f'{config}_nodes']} | {compile_s:.1f} | "
                f"{ex[f'{config}_steps_per_solve']:.0f} | {ex[f'{config}_max_dv_vs_exact']:.1e} | "
                f"{best['plans_per_s'] / sp['plans_per_s']:.0f}x (N={best['n']}, {best['workers']} workers; "
                f"per CPU-s {best['plans_per_cpu_s'] / sp['plans_per_cpu_s']:.0f}x) |"
            )
        lines.append(
            f"| {name} | SciPy | {ex['default_nodes']} | | | vs default {sp['max_dv_vs_default']:.0e} | "
            f"{sp['plans_per_s']:.2f} plans/s ({sp['n']} goals), {sp['nfev_mean']:.1f} ODE solves/plan, "
            f"{100 * sp['converged']:.0f} % converged |"
        )
    mb = result["peak_mb"]
    lines += ["", f"Peak memory (maxrss): this process {mb[0]:.0f} MB, largest worker {mb[1]:.0f} MB."]
    lines += [f"Total benchmark time {result['total_s']:.0f} s."]
    return "\n".join(lines) + "\n"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[1, 10, 100, 1000, 10000])
    parser.add_argument("--bodies", nargs="+", default=list(SHAPES), choices=list(SHAPES))
    parser.add_argument("--scipy-goals", type=int, default=20)
    parser.add_argument("--chunk", type=int, default=None, help="default 256 on CPU, 4096 on GPU")
    args = parser.parse_args(argv)
    start = time.perf_counter()
    device = jax.devices()[0]
    cpu_box = device.platform == "cpu"
    chunk = args.chunk or (256 if cpu_box else 4096)

    def log(msg):
        print(f"[{time.perf_counter() - start:6.0f} s] {msg}", flush=True)

    result = dict(
        machine=f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
        f"jax {jax.__version__} on {device.platform} ({len(jax.devices())} device(s)), chunk {chunk}",
        load_before=os.getloadavg()[0],
        rows=[],
        bodies={},
    )
    for k, name in enumerate(args.bodies):
        # workers=1 vs 2 sustained at the largest N for the first body; up to 1000 for the others
        one_worker_max = max(args.sizes) if k == 0 else 1000
        rows, extra = bench_body(
            name, sorted(args.sizes), chunk, cpu_box, args.scipy_goals, log, one_worker_max
        )
        result["rows"] += rows
        result["bodies"][name] = extra
    result["load_after"] = os.getloadavg()[0]
    result["peak_mb"] = peak_mb()
    result["total_s"] = time.perf_counter() - start
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "batch_throughput.json").write_text(json.dumps(result, indent=1))
    (OUT / "batch_throughput.md").write_text(markdown(result))
    print(markdown(result))


if __name__ == "__main__":
    main()
