"""Throughput of `slidejax.plan_batch` with the default body and default arguments, on two
goal distributions, against batch size, threads and root finder, beside a plain SciPy
planner of the same physics; first calls in fresh processes, with an empty and with a warm
on-disk cache.

Bodies: the paper's triangle and pentagon (`slidejax/examples/*.toml`: rho 200, mu 0.5,
g 9.8, the default friction rule). Goals (`tests/cases.py`): `benchmark`, distance 0.3-3 m in
any direction from the origin, rotation -3..3 rad; `broad`, random start poses in a 4 m x 4 m
square at any angle, slides 0.02-5 m log-uniform in length, turns -8..8 rad. Pose tolerance
1e-6 (the default). Setups:
- `default`: `plan_batch(body, goals, starts)`: Broyden from the model / a neighbour's
  Jacobian, rtol 2e-8 with the slide-to-rest step control and landing-weighted errors,
  warm-started waves, continuous batching, certified landings, threads = the CPU cores;
- `newton`: `method="newton"`, exact-Jacobian Newton, otherwise the defaults;
- with `--ablations`: `default, 1 thread` and `default, 1 core (pinned)` (the two-core
  speed-ups, back to back), `default, XLA's CPU options` (XLA's MLIR fusion emitters instead
  of slidejax's fast-compile options, `_aot.CPU_OPTIONS`) and `plain PID rtol 1e-7`.
Fresh processes (`fresh_process`): `import slidejax`, the body and one `plan_batch` of 1,000
goals of each distribution, end to end, with an empty cache folder and again with the folder
the first filled; and the trace, lower and compile (or load) seconds of each executable
(`slidejax._compiled._aot.TIMINGS`). For each run: plans/s, mean initial-value problems (IVPs) per plan
as `Plan.ode_solves` counts them, iterations, lane utilisation (useful / executed ODE steps),
converged share, the largest landing bound of the plans' own checks, and for 100 random
converged plans the landing error when re-simulated by an integrator independent of diffrax
(`tests/independent.py`: SciPy DOP853 at rtol 1e-11). SciPy baseline:
`scipy_baseline.plan_scipy` (solve_ivp RK45 rtol 1e-8 + terminal event + root hybr) on the
first goals, in the same run. Every result names its commit and the machine's load.

Writes benchmarks/results/batch_throughput.{json,md,png}.

    python benchmarks/batch_throughput.py [--sizes 1000 10000] [--bodies triangle pentagon] [--ablations]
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
from slidejax._compiled import _aot

sys.path.insert(0, str(Path(__file__).parent))
sys.path.insert(0, str(Path(__file__).parent.parent / "tests"))
from cases import make_goals as distribution  # noqa: E402
from independent import landing_errors, reference_body  # noqa: E402
from provenance import commit, uptime  # noqa: E402
from scipy_baseline import body_to_numpy, plan_scipy  # noqa: E402

EXAMPLES = Path(sj.__file__).parent / "examples"
CASES = Path(__file__).parent.parent / "tests"
OUT = Path(__file__).parent / "results"
ROUNDS = 2  # automatic guess rounds per plan (slidejax._plan._planner.ROUNDS)


KINDS = ("benchmark", "broad")


def make_goals(n, kind="benchmark", seed=0):
    """(goals, starts) of one distribution (`tests/cases.py`)."""
    return distribution(kind, n, np.random.default_rng(seed))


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


def run(body, goals, starts, setup, kind, **kw):
    stats = {}
    t, c = time.perf_counter(), cpu_seconds()
    out = sj.plan_batch(body, goals, starts, stats=stats, **kw)
    wall, cpu = time.perf_counter() - t, cpu_seconds() - c
    steps = np.asarray(out.steps)
    guess = np.mean(np.sum(steps[:, :ROUNDS] >= 0, axis=1))
    row = dict(
        setup=setup,
        goals=kind,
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


def independent_check(ref, out, goals, starts, k=100, seed=1):
    """(largest landing error, rows) of k random converged plans re-simulated independently."""
    conv = np.flatnonzero(np.asarray(out.converged))
    pick = np.random.default_rng(seed).choice(conv, size=min(k, conv.size), replace=False)
    err = landing_errors(ref, np.asarray(out.velocity)[pick], goals[pick], starts[pick])
    return float(np.max(err)), int(len(pick))


# One fresh process: import, body, one plan_batch of N goals of a distribution; prints the
# seconds since the interpreter started and the executables' trace / lower / compile seconds.
FRESH = """
import json, sys, time
t0 = time.perf_counter()
sys.path.insert(0, sys.argv[4])
import numpy as np
import slidejax as sj
from slidejax._compiled import _aot
from cases import make_goals
body = sj.load_body(sys.argv[1])
goals, starts = make_goals(sys.argv[2], int(sys.argv[3]), np.random.default_rng(7))
p = sj.plan_batch(body, goals, starts)
print(json.dumps(dict(total_s=time.perf_counter() - t0, converged=float(np.mean(p.converged)),
                      executables={k.split("-")[0]: v for k, v in _aot.TIMINGS.items()})))
"""


def fresh_process(name, kind, n=1000):
    """{"cold": ..., "cache_warm": ...}: a fresh process with an empty cache folder, then
    another with the folder the first filled (the user's default: on-disk executables)."""
    import tempfile

    out = {}
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, SLIDEJAX_CACHE_DIR=cache)
        env.pop("SLIDEJAX_NO_CACHE", None)
        for label in ("cold", "cache_warm"):
            args = [sys.executable, "-c", FRESH, str(EXAMPLES / f"{name}.toml"), kind, str(n), str(CASES)]
            t = time.perf_counter()
            done = subprocess.run(args, capture_output=True, text=True, check=True, env=env)
            out[label] = dict(json.loads(done.stdout.splitlines()[-1]), wall_s=time.perf_counter() - t)
    return out


def bench_body(name, sizes, n_scipy, log, others_max, ablations):
    body = sj.load_body(EXAMPLES / f"{name}.toml")
    ref = reference_body(body)
    rows, extra = [], {"friction": repr(body.friction), "fresh": {}, "independent": {}}
    for kind in KINDS:
        extra["fresh"][kind] = fresh_process(name, kind)
        cold, warm = (extra["fresh"][kind][k]["wall_s"] for k in ("cold", "cache_warm"))
        log(f"{name} {kind}: fresh process {cold:.1f} s, cache-warm {warm:.1f} s")
    for kind in KINDS:
        goals, starts = make_goals(max(sizes), kind)
        sj.plan_batch(body, goals[:600], starts[:600])  # this process compiles (waves start at 512 goals)
        for n in sizes:
            out, row = run(body, goals[:n], starts[:n], "default", kind)
            rows.append(dict(body=name, **row))
            log(
                f"  {kind} default N={n}: {row['plans_per_s']:.0f} plans/s, {row['ivps']:.2f} IVPs, "
                f"util {row['utilisation']:.2f}, converged {row['converged']:.4f}"
            )
            if n == max(sizes):
                worst, k = independent_check(ref, out, goals[:n], starts[:n])
                extra["independent"][kind] = dict(max_error=worst, k=k)
                log(f"  independent re-simulation of {k}: max error {worst:.2e}")
        sj.plan_batch(body, goals[:600], starts[:600], method="newton")
        for n in [s for s in sizes if 1000 <= s <= others_max]:
            _, row = run(body, goals[:n], starts[:n], "newton", kind, method="newton")
            rows.append(dict(body=name, **row))
            log(f"  {kind} newton N={n}: {row['plans_per_s']:.0f} plans/s, {row['ivps']:.2f} IVPs")
    if ablations:
        rows += ablation_rows(body, name, sizes, others_max, extra, log)
    bnp = body_to_numpy(body)
    goals, _ = make_goals(n_scipy, "benchmark")
    t, c = time.perf_counter(), cpu_seconds()
    res = [plan_scipy(bnp, g) for g in goals]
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


def ablation_rows(body, name, sizes, others_max, extra, log):
    """XLA's own CPU options, plain PID control, and one thread against all cores (benchmark goals)."""
    rows, n = [], max(sizes)
    goals, starts = make_goals(n)
    saved = dict(_aot.CPU_OPTIONS)
    _aot.CPU_OPTIONS.clear()
    try:
        sj.plan_batch(body, goals[:600], starts[:600])
        _, row = run(body, goals, starts, "default, XLA's CPU options", "benchmark")
    finally:
        _aot.CPU_OPTIONS.update(saved)
    rows.append(dict(body=name, **row))
    log(f"  XLA's CPU options N={n}: {row['plans_per_s']:.0f} plans/s")
    plain = sj.SolverSettings(rtol=1e-7, atol=1e-7, stop_approach=None)
    sj.plan_batch(body, goals[:600], starts[:600], settings=plain)
    _, row = run(body, goals, starts, "plain PID rtol 1e-7", "benchmark", settings=plain)
    rows.append(dict(body=name, **row))
    log(f"  plain PID rtol 1e-7 N={n}: {row['plans_per_s']:.0f} plans/s")
    extra["thread_pairs"] = {}
    sj.plan_batch(body, goals[:600], starts[:600], threads=1)
    for m in [s for s in sizes if 1000 <= s <= others_max]:
        # back to back, so that the machine's load drifts little between them
        _, one = run(body, goals[:m], starts[:m], "default, 1 thread", "benchmark", threads=1)
        _, both = run(body, goals[:m], starts[:m], "default", "benchmark")
        with one_cpu():
            _, pinned = run(body, goals[:m], starts[:m], "default, 1 core (pinned)", "benchmark", threads=1)
        rows += [dict(body=name, **one), dict(body=name, **pinned)]
        extra["thread_pairs"][str(m)] = dict(
            cores=both["plans_per_s"], one=one["plans_per_s"], pinned=pinned["plans_per_s"]
        )
    return rows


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
        f"Commit {result['commit']}; {result['machine']}; load average {result['load_before']:.1f} before, "
        f"{result['load_after']:.1f} after (`uptime`: {result['uptime']}). The 2 CPUs are shared with "
        "other jobs: wall-clock plans/s are pessimistic, plans per CPU-second the steadier figure. "
        "x SciPy: plans/s over the SciPy baseline's plans/s (one core) of the same run.",
        "",
        "| body | goals | setup | N | threads | plans/s | plans/CPU-s | IVPs/plan | iterations | guess IVPs "
        "| utilisation | converged | max own bound | x SciPy | load |",
        "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in result["rows"]:
        sp = result["bodies"][r["body"]]["scipy"]["plans_per_s"]
        lines.append(
            f"| {r['body']} | {r['goals']} | {r['setup']} | {r['n']} | {r['threads']} | "
            f"{r['plans_per_s']:.0f} | "
            f"{r['plans_per_cpu_s']:.0f} | {r['ivps']:.2f} | {r['iterations']:.2f} | {r['guess_ivps']:.2f} | "
            f"{100 * r['utilisation']:.0f} % | {100 * r['converged']:.2f} % | {r['max_residual']:.1e} | "
            f"{r['plans_per_s'] / sp:.0f}x | {r['load']:.1f} |"
        )
    lines += [
        "",
        "## Fresh processes: `import slidejax`, the body, one `plan_batch` of 1,000 goals",
        "",
        "End to end (interpreter start to result, as a script meets it), with an empty cache folder "
        "(cold) and again with the folder the first run filled (cache-warm); then per executable, "
        "cold: seconds tracing / lowering / compiling (run side by side on threads where independent).",
        "",
        "| body | goals | cold s | cache-warm s | executables, cold: trace / lower / compile s |",
        "|---|---|---:|---:|---|",
    ]
    for name, ex in result["bodies"].items():
        for kind, f in ex["fresh"].items():
            exe = ", ".join(
                f"{k} {t.get('trace_s', 0):.1f} / {t.get('lower_s', 0):.1f} / {t.get('compile_s', 0):.1f}"
                for k, t in f["cold"]["executables"].items()
            )
            lines.append(
                f"| {name} | {kind} | {f['cold']['wall_s']:.1f} | {f['cache_warm']['wall_s']:.1f} | {exe} |"
            )
    lines += [
        "",
        "| body | friction | independent re-sim max error (k), by goals | SciPy plans/s | SciPy IVPs "
        "| SciPy converged | cores over 1 thread / over 1 pinned core |",
        "|---|---|---|---:|---:|---:|---|",
    ]
    for name, ex in result["bodies"].items():
        sp = ex["scipy"]
        ind = ", ".join(f"{k} {v['max_error']:.1e} ({v['k']})" for k, v in ex["independent"].items())
        lines.append(
            f"| {name} | {ex['friction']} | {ind} | {sp['plans_per_s']:.2f} ({sp['n']} goals) | "
            f"{sp['ivps']:.1f} | {100 * sp['converged']:.0f} % | "
            f"{_thread_speedups(ex.get('thread_pairs', {}))} |"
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
            for kind in KINDS:
                rs = [
                    r
                    for r in result["rows"]
                    if r["body"] == name and r["setup"] == setup and r["goals"] == kind
                ]
                if rs:
                    ax.loglog(
                        [r["n"] for r in rs], [r["plans_per_s"] for r in rs], "o-", label=f"{setup}, {kind}"
                    )
        sp = result["bodies"][name]["scipy"]["plans_per_s"]
        ax.axhline(sp, color="k", ls=":", label="SciPy (1 core)")
        ax.axhline(800, color="r", ls="--", lw=0.8, label="target 800/s (broad)")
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
    parser.add_argument("--sizes", type=int, nargs="+", default=[100, 1000, 10000])
    parser.add_argument(
        "--ablations", action="store_true", help="the 1-thread, XLA-option and plain-PID rows"
    )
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
        commit=commit(),
        load_before=os.getloadavg()[0],
        uptime=uptime(),
        rows=[],
        bodies={},
    )
    for k, name in enumerate(args.bodies):
        # the one-thread and Newton rows up to N = --others-max (time on a shared machine)
        others_max = args.others_max
        rows, extra = bench_body(name, sorted(args.sizes), args.scipy_goals, log, others_max, args.ablations)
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
