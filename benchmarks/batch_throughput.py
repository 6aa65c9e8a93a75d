"""Throughput of `slidejax.plan_batch` with the default body and default arguments, against
batch size, threads and root finder, beside a plain SciPy planner of the same physics.

Bodies: the paper's triangle and pentagon (`slidejax/examples/*.toml`: rho 200, mu 0.5,
g 9.8, the default friction rule). Goals: distance 0.3-3 m in any direction, rotation
-3..3 rad, pose tolerance 1e-6 (the default). Setups:
- `default`: `plan_batch(body, goals)`: Broyden from the model / a neighbour's Jacobian,
  rtol 2e-8 with the slide-to-rest step control and landing-weighted errors, warm-started
  waves, continuous batching, threads = the CPU cores;
- `default, 1 thread`: the same on one thread; `default, 1 core (pinned)`: the same with every
  thread of the process pinned to one CPU (`one_cpu`). The two-core speed-ups are from these
  runs and a run on all cores between them;
- `newton`: `method="newton"`, exact-Jacobian Newton, otherwise the defaults;
- `default, XLA's CPU options` (largest N only): the defaults compiled with XLA's own CPU
  options (its MLIR fusion emitters), not slidejax's fast-compile ones (`_aot.CPU_OPTIONS`);
- `plain PID rtol 1e-7` (largest N only): the defaults but diffrax's plain `PIDController`
  at rtol 1e-7, the batch's step control before `_stop_step` (the same engine otherwise).
The first `plan_batch` call (compilation) is timed in this process (the triangle's is the
process's first) and in two fresh processes per body with either set of CPU options.
The one-thread and Newton rows run at N = 1000 and up to --others-max (default 10000).
For each: plans/s, mean initial-value problems (IVPs) per plan as `Plan.ode_solves`
counts them, iterations, lane utilisation (useful / executed ODE steps), converged share,
the largest landing error of the plans' own checks, and for 100 random converged plans the
landing error when re-simulated by an independent integrator (SciPy DOP853, rtol 1e-11,
exact edge friction in NumPy). SciPy baseline: `scipy_baseline.plan_scipy` (solve_ivp RK45
rtol 1e-8 + terminal event + root hybr) on the first goals, in the same run.

Writes benchmarks/results/batch_throughput.{json,md,png}.

    python benchmarks/batch_throughput.py [--sizes 1 10 100 1000 10000] [--bodies triangle pentagon]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np

import slidejax as sj
from slidejax import _aot

sys.path.insert(0, str(Path(__file__).parent))
from scipy_baseline import body_to_numpy, plan_scipy, simulate  # noqa: E402

EXAMPLES = Path(sj.__file__).parent / "examples"
OUT = Path(__file__).parent / "results"
ROUNDS = 2  # automatic guess rounds per plan (slidejax._planner.ROUNDS)


def make_goals(n, seed=0):
    rng = np.random.default_rng(seed)
    d, a, th = rng.uniform(0.3, 3.0, n), rng.uniform(-np.pi, np.pi, n), rng.uniform(-3.0, 3.0, n)
    return np.stack([d * np.cos(a), d * np.sin(a), th], axis=1)


@contextlib.contextmanager
def one_cpu():
    """Pin every thread of this process (XLA's own included) to one CPU, then restore.

    A run on one Python thread is not a run on one core: the process has other threads, XLA's
    among them, and `plans/CPU-s` shows the one-thread rows using about 1.15 cores. The
    pinned row is the one-core baseline of the two-core speed-up."""
    tasks = [int(t) for t in os.listdir("/proc/self/task")] if hasattr(os, "sched_setaffinity") else []
    saved = {t: os.sched_getaffinity(t) for t in tasks}
    try:
        for t in tasks:
            os.sched_setaffinity(t, {min(saved[tasks[0]])})
        yield
    finally:
        for t, cpus in saved.items():
            try:
                os.sched_setaffinity(t, cpus)
            except OSError:  # a thread that has ended
                pass


def cpu_seconds():
    own = resource.getrusage(resource.RUSAGE_SELF)
    return own.ru_utime + own.ru_stime


def run(body, goals, setup, **kw):
    stats = {}
    t, c = time.perf_counter(), cpu_seconds()
    out = sj.plan_batch(body, goals, stats=stats, **kw)
    wall, cpu = time.perf_counter() - t, cpu_seconds() - c
    steps = np.asarray(out.steps)
    guess = np.mean(np.sum(steps[:, :ROUNDS] >= 0, axis=1))
    row = dict(
        setup=setup,
        n=len(goals),
        threads=kw.get("threads") or "cores",
        wall_s=wall,
        cpu_s=cpu,
        plans_per_s=len(goals) / wall,
        plans_per_cpu_s=len(goals) / cpu,
        converged=float(np.mean(np.asarray(out.converged))),
        iterations=float(np.mean(out.iterations)),
        ivps=float(np.mean(out.ode_solves)),
        guess_ivps=float(guess),
        utilisation=stats["useful_steps"] / max(stats["executed_steps"], 1),
        retried=stats["retried"],
        max_residual=float(np.nanmax(np.where(out.converged, out.residual, np.nan))),
        load=os.getloadavg()[0],
    )
    return out, row


def independent_check(body_np, out, goals, k=100, seed=1):
    """Largest landing error of k random converged plans re-simulated by SciPy DOP853 at rtol 1e-11."""
    conv = np.flatnonzero(np.asarray(out.converged))
    pick = np.random.default_rng(seed).choice(conv, size=min(k, conv.size), replace=False)
    v = np.asarray(out.velocity)
    err = [
        np.max(np.abs(simulate(body_np, v[i], rtol=1e-11, atol=1e-11, method="DOP853")[0] - goals[i]))
        for i in pick
    ]
    return float(np.max(err)), int(len(pick))


# A process's first `plan_batch` call, timed in a fresh interpreter after import and body
# loading; "xla" clears slidejax's fast-compile options (`_aot.CPU_OPTIONS`).
FIRST_CALL = """
import sys, time
import slidejax as sj
from slidejax import _aot
if sys.argv[2] == "xla":
    _aot.CPU_OPTIONS.clear()
body = sj.load_body(sys.argv[1])
t = time.perf_counter()
sj.plan_batch(body, [[1.0, 0.5, 0.3]])
print(time.perf_counter() - t)
"""


def fresh_first_calls(name, reps=2):
    """{"default": [s, ...], "xla": [s, ...]}: first calls in fresh processes, alternating."""
    out = {"default": [], "xla": []}
    for _ in range(reps):
        for kind in out:
            args = [sys.executable, "-c", FIRST_CALL, str(EXAMPLES / f"{name}.toml"), kind]
            done = subprocess.run(args, capture_output=True, text=True, check=True)
            out[kind].append(float(done.stdout.split()[-1]))
    return out


def bench_body(name, sizes, n_scipy, log, others_max):
    body = sj.load_body(EXAMPLES / f"{name}.toml")
    goals = make_goals(max(sizes))
    rows, extra = [], {"friction": repr(body.friction)}
    t = time.perf_counter()
    sj.plan_batch(body, goals[:1])
    extra["first_call_s"] = time.perf_counter() - t
    log(f"{name}: first plan_batch call {extra['first_call_s']:.1f} s")
    extra["fresh_first_calls"] = fresh_first_calls(name)
    log(f"  in fresh processes: {extra['fresh_first_calls']}")
    sj.plan_batch(body, goals[:600])  # compile the warm-start path too (waves start at 512 goals)
    sj.plan_batch(body, goals[:600], threads=1)
    for n in sizes:
        out, row = run(body, goals[:n], "default")
        rows.append(dict(body=name, **row))
        log(
            f"  default N={n}: {row['plans_per_s']:.0f} plans/s, {row['ivps']:.2f} IVPs, "
            f"util {row['utilisation']:.2f}"
        )
        if n == max(sizes):
            extra["independent_max_error"], extra["independent_k"] = independent_check(
                body_to_numpy(body), out, goals
            )
            log(
                f"  independent re-simulation of {extra['independent_k']}: "
                f"max error {extra['independent_max_error']:.2e}"
            )
    # XLA's own CPU options (its MLIR fusion emitters) against slidejax's fast-compile ones,
    # right after the default run at the largest N: what `_aot.CPU_OPTIONS` costs in speed.
    saved = dict(_aot.CPU_OPTIONS)
    _aot.CPU_OPTIONS.clear()
    try:
        sj.plan_batch(body, goals[:600])
        _, row = run(body, goals[: max(sizes)], "default, XLA's CPU options")
    finally:
        _aot.CPU_OPTIONS.update(saved)
    rows.append(dict(body=name, **row))
    log(f"  XLA's CPU options N={max(sizes)}: {row['plans_per_s']:.0f} plans/s")
    # The same engine with the step control before this round (diffrax's plain PID at rtol
    # 1e-7, the batch default then): what `_stop_step` and the landing weights gained.
    n = max(sizes)
    plain = sj.SolverSettings(rtol=1e-7, atol=1e-7, stop_approach=None)
    sj.plan_batch(body, goals[:600], settings=plain)
    _, row = run(body, goals[:n], "plain PID rtol 1e-7", settings=plain)
    rows.append(dict(body=name, **row))
    log(f"  plain PID rtol 1e-7 N={n}: {row['plans_per_s']:.0f} plans/s")
    others = [s for s in sizes if 1000 <= s <= others_max]
    extra["thread_pairs"] = {}
    for n in others:
        _, row = run(body, goals[:n], "default, 1 thread", threads=1)
        rows.append(dict(body=name, **row))
        # the two-core speed-up from runs back to back, so that the machine's load drifts as
        # little as possible between them: one thread, all cores, one thread pinned to one CPU
        _, both = run(body, goals[:n], "default")
        with one_cpu():
            _, pinned = run(body, goals[:n], "default, 1 core (pinned)", threads=1)
        rows.append(dict(body=name, **pinned))
        extra["thread_pairs"][str(n)] = dict(
            cores=both["plans_per_s"], one=row["plans_per_s"], pinned=pinned["plans_per_s"]
        )
        log(
            f"  1 thread N={n}: {row['plans_per_s']:.0f} plans/s, then cores {both['plans_per_s']:.0f}, "
            f"then 1 core {pinned['plans_per_s']:.0f}"
        )
    sj.plan_batch(body, goals[:600], method="newton")
    for n in others:
        _, row = run(body, goals[:n], "newton", method="newton")
        rows.append(dict(body=name, **row))
        log(
            f"  newton N={n}: {row['plans_per_s']:.0f} plans/s, {row['ivps']:.2f} IVPs, "
            f"{row['iterations']:.2f} it"
        )
    bnp = body_to_numpy(body)
    t, c = time.perf_counter(), cpu_seconds()
    res = [plan_scipy(bnp, g) for g in goals[:n_scipy]]
    wall, cpu = time.perf_counter() - t, cpu_seconds() - c
    extra["scipy"] = dict(
        n=n_scipy,
        plans_per_s=n_scipy / wall,
        plans_per_cpu_s=n_scipy / cpu,
        converged=float(np.mean([r[1] for r in res])),
        ivps=float(np.mean([r[2] for r in res])),
    )
    log(f"  scipy: {extra['scipy']['plans_per_s']:.2f} plans/s")
    return rows, extra


def _thread_speedups(pairs):
    """Two-core speed-up of the default setup from back-to-back runs, over one thread and over
    one pinned core: "N: x / x"."""
    cells = [
        f"{n}: {p['cores'] / p['one']:.2f}x / {p['cores'] / p['pinned']:.2f}x"
        for n, p in pairs.items()
        if "pinned" in p
    ]
    return ", ".join(cells) or "-"


def _seconds(values):
    return ", ".join(f"{v:.1f}" for v in values) if values else "-"


def markdown(result):
    lines = [
        "# plan_batch throughput, default body and arguments",
        "",
        f"{result['machine']}; load average {result['load_before']:.1f} before, {result['load_after']:.1f} "
        "after (the 2 CPUs are shared with other jobs: wall-clock plans/s are pessimistic, plans per "
        "CPU-second the steadier figure). x SciPy: plans/s over the SciPy baseline's plans/s (one core) "
        "of the same run.",
        "",
        "| body | setup | N | threads | plans/s | plans/CPU-s | IVPs/plan | iterations | guess IVPs "
        "| utilisation | converged | max own residual | x SciPy | load |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in result["rows"]:
        sp = result["bodies"][r["body"]]["scipy"]["plans_per_s"]
        lines.append(
            f"| {r['body']} | {r['setup']} | {r['n']} | {r['threads']} | {r['plans_per_s']:.0f} | "
            f"{r['plans_per_cpu_s']:.0f} | {r['ivps']:.2f} | {r['iterations']:.2f} | {r['guess_ivps']:.2f} | "
            f"{100 * r['utilisation']:.0f} % | {100 * r['converged']:.2f} % | {r['max_residual']:.1e} | "
            f"{r['plans_per_s'] / sp:.0f}x | {r['load']:.1f} |"
        )
    lines += [
        "",
        "| body | friction | first call s | first call s, fresh processes | with XLA's CPU options "
        "| independent re-sim max error (k) | SciPy plans/s | SciPy IVPs "
        "| SciPy converged | cores over 1 thread / over 1 pinned core, back to back, by N |",
    ]
    lines += ["|---|---|---:|---:|---:|---:|---:|---:|---:|---|"]
    for name, ex in result["bodies"].items():
        sp, fresh = ex["scipy"], ex.get("fresh_first_calls", {})
        lines.append(
            f"| {name} | {ex['friction']} | {ex['first_call_s']:.1f} | {_seconds(fresh.get('default'))} "
            f"| {_seconds(fresh.get('xla'))} | {ex['independent_max_error']:.2e} "
            f"({ex['independent_k']}) | {sp['plans_per_s']:.2f} ({sp['n']} goals) | {sp['ivps']:.1f} | "
            f"{100 * sp['converged']:.0f} % | {_thread_speedups(ex.get('thread_pairs', {}))} |"
        )
    lines += ["", f"Total benchmark time {result['total_s']:.0f} s."]
    return "\n".join(lines) + "\n"


def plot(result, path):
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return
    fig, axes = plt.subplots(1, len(result["bodies"]), figsize=(5 * len(result["bodies"]), 4), squeeze=False)
    for ax, name in zip(axes[0], result["bodies"]):
        for setup in (
            "default",
            "default, 1 thread",
            "default, 1 core (pinned)",
            "newton",
            "default, XLA's CPU options",
            "plain PID rtol 1e-7",
        ):
            rs = [r for r in result["rows"] if r["body"] == name and r["setup"] == setup]
            if rs:
                ax.loglog([r["n"] for r in rs], [r["plans_per_s"] for r in rs], "o-", label=setup)
        sp = result["bodies"][name]["scipy"]["plans_per_s"]
        ax.axhline(sp, color="k", ls=":", label="SciPy (1 core)")
        ax.axhline(500, color="r", ls="--", lw=0.8, label="target 500/s")
        ax.set(title=name, xlabel="goals N", ylabel="plans/s")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def merge(tags):
    """One result from runs of single bodies (started side by side on a shared machine)."""
    parts = [json.loads((OUT / f"batch_throughput{t}.json").read_text()) for t in tags]
    result = dict(parts[0], rows=[], bodies={}, total_s=max(p["total_s"] for p in parts))
    result["load_before"] = max(p["load_before"] for p in parts)
    result["load_after"] = max(p["load_after"] for p in parts)
    for p in parts:
        result["rows"] += p["rows"]
        result["bodies"].update(p["bodies"])
    (OUT / "batch_throughput.json").write_text(json.dumps(result, indent=1))
    text = markdown(result).replace(
        "\n\n|", f"\n\nThe bodies ran as {len(parts)} processes side by side ({', '.join(tags)}).\n\n|", 1
    )
    (OUT / "batch_throughput.md").write_text(text)
    plot(result, OUT / "batch_throughput.png")
    print(text)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[1, 10, 100, 1000, 10000])
    parser.add_argument("--bodies", nargs="+", default=["triangle", "pentagon"])
    parser.add_argument("--scipy-goals", type=int, default=20)
    parser.add_argument("--merge", nargs="+", metavar="TAG", help="combine tagged result files into one")
    parser.add_argument("--tag", default="", help="suffix of the result files (batch_throughput<tag>.*)")
    parser.add_argument(
        "--others-max", type=int, default=10000, help="largest N of the 1-thread and Newton rows"
    )
    args = parser.parse_args(argv)
    if args.merge:
        return merge(args.merge)
    start = time.perf_counter()
    device = jax.devices()[0]

    def log(msg):
        print(f"[{time.perf_counter() - start:6.0f} s] {msg}", flush=True)

    result = dict(
        machine=f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
        f"jax {jax.__version__} on {device.platform}",
        load_before=os.getloadavg()[0],
        rows=[],
        bodies={},
    )
    for k, name in enumerate(args.bodies):
        # the one-thread and Newton rows up to N = --others-max (time on a shared machine)
        others_max = args.others_max
        rows, extra = bench_body(name, sorted(args.sizes), args.scipy_goals, log, others_max)
        result["rows"] += rows
        result["bodies"][name] = extra
    result["load_after"] = os.getloadavg()[0]
    result["total_s"] = time.perf_counter() - start
    OUT.mkdir(parents=True, exist_ok=True)
    stem = OUT / f"batch_throughput{args.tag}"
    stem.with_suffix(".json").write_text(json.dumps(result, indent=1))
    stem.with_suffix(".md").write_text(markdown(result))
    plot(result, stem.with_suffix(".png"))
    print(markdown(result))


if __name__ == "__main__":
    main()
