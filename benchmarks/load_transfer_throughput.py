"""Throughput of `slidejax.plan_batch` with load transfer (`com_height`) against the planar model.

Bodies: the paper's triangle and pentagon (`slidejax/examples/*.toml`: rho 200, mu 0.5,
g 9.8, the default friction rule), at COM heights 0 (the planar model), 5 and 10 mm. Goals
(`tests/cases.py`): `benchmark` and `broad`, as in `batch_throughput.py`; default arguments.
Each (body, goals, height) is warmed up by one `plan_batch` of 600 goals in this process
(compiling), then timed on N goals (default 2,000): wall-clock plans/s and plans per
CPU-second of this process (the machine is shared: the CPU figure is the steady one), and
each height's ratio to h = 0 of the same body and goals, measured in the same run. The
issue's target: with com_height, within 30 % of the planar throughput (ratio >= 0.77).
Executables are compiled in the process (`SLIDEJAX_NO_CACHE`), none loaded from disk.

Writes <out>/load_transfer_throughput.{json,md} (default benchmarks/results).

    python benchmarks/load_transfer_throughput.py [--n 2000] [--bodies triangle pentagon]
        [--goals benchmark broad] [--heights 0 5 10] [--repeats 1] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time
from pathlib import Path

# Compile in this process, never load from the on-disk executable cache: its keys hash
# slidejax/_compiled's sources only (`_aot.source_hash`), so an executable built from other
# friction code would be loaded as if it were this one's.
os.environ["SLIDEJAX_NO_CACHE"] = "1"

import jax  # noqa: E402
import numpy as np  # noqa: E402

import slidejax as sj  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
sys.path.insert(0, str(Path(__file__).parent.parent / "tests"))
from cases import make_goals  # noqa: E402
from provenance import commit, uptime  # noqa: E402

EXAMPLES = Path(sj.__file__).parent / "examples"
KINDS = ("benchmark", "broad")


def cpu_seconds() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF)
    return own.ru_utime + own.ru_stime


def timed(body, goals, starts) -> dict:
    t, c = time.perf_counter(), cpu_seconds()
    out = sj.plan_batch(body, goals, starts)
    wall, cpu = time.perf_counter() - t, cpu_seconds() - c
    status = np.asarray(out.status)
    return dict(
        wall_s=wall,
        cpu_s=cpu,
        plans_per_s=len(goals) / wall,
        plans_per_cpu_s=len(goals) / cpu,
        converged=float(np.mean(np.asarray(out.converged))),
        ivps=float(np.mean(out.ode_solves)),
        statuses={int(s): int(np.sum(status == s)) for s in np.unique(status)},
        load=os.getloadavg()[0],
    )


def measure(names, kinds, heights_mm, n, repeats, log) -> list[dict]:
    rows = []
    for name in names:
        planar = sj.load_body(EXAMPLES / f"{name}.toml")
        for kind in kinds:
            goals, starts = make_goals(kind, n, np.random.default_rng(0))
            for h_mm in heights_mm:
                body = planar.replace(com_height=1e-3 * h_mm) if h_mm else planar
                sj.plan_batch(body, goals[:600], starts[:600])  # compiles (waves start at 512 goals)
                best = None
                for _ in range(repeats):  # the best of the repeats: the least disturbed by the machine
                    row = timed(body, goals, starts)
                    if best is None or row["cpu_s"] < best["cpu_s"]:
                        best = row
                assert best is not None
                rows.append(dict(body=name, goals=kind, com_height_mm=h_mm, n=n, **best))
                log(
                    f"{name} {kind} h={h_mm:g} mm: {best['plans_per_s']:.0f} plans/s, "
                    f"{best['plans_per_cpu_s']:.0f} plans/CPU-s, converged {best['converged']:.4f}"
                )
    for row in rows:
        base = next(
            r for r in rows if (r["body"], r["goals"], r["com_height_mm"]) == (row["body"], row["goals"], 0)
        )
        row["ratio_wall"] = row["plans_per_s"] / base["plans_per_s"]
        row["ratio_cpu"] = row["plans_per_cpu_s"] / base["plans_per_cpu_s"]
    return rows


def markdown(result: dict) -> str:
    lines = [
        "# plan_batch throughput with load transfer (`com_height`)",
        "",
        f"Commit {result['commit']}; jax {result['jax']} on {result['platform']}, {os.cpu_count()} CPUs; "
        f"`uptime` before: `{result['uptime']}`; after: `{result['uptime_end']}`.",
        "",
        f"Run: `{result['command']}`. Default `plan_batch` arguments; each row after a warm-up "
        "`plan_batch` of 600 goals (compiling) in the same process. The machine is shared: plans per "
        "CPU-second are the steady figure. Ratio: this height's throughput over h = 0 (the planar "
        "model) of the same body and goals, in this run; the issue's target is >= 0.77 (within 30 %).",
        "",
        "| body | goals | COM height (mm) | N | plans/s | plans/CPU-s | ratio (CPU) | ratio (wall) "
        "| IVPs/plan | converged | load |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in result["rows"]:
        lines.append(
            f"| {r['body']} | {r['goals']} | {r['com_height_mm']:g} | {r['n']} | {r['plans_per_s']:.0f} "
            f"| {r['plans_per_cpu_s']:.0f} | {r['ratio_cpu']:.2f} | {r['ratio_wall']:.2f} | {r['ivps']:.2f} "
            f"| {100 * r['converged']:.2f} % | {r['load']:.1f} |"
        )
    return "\n".join(lines) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2000)
    ap.add_argument("--bodies", nargs="+", default=["triangle", "pentagon"])
    ap.add_argument("--goals", nargs="+", default=list(KINDS), choices=KINDS)
    ap.add_argument("--heights", nargs="+", type=float, default=[0.0, 5.0, 10.0], help="mm; 0 first")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--out", default=str(Path(__file__).parent / "results"))
    a = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    start = time.perf_counter()

    def log(msg):
        print(f"[{time.perf_counter() - start:6.0f} s] {msg}", flush=True)

    result = dict(
        commit=commit(),
        uptime=uptime(),
        jax=jax.__version__,
        platform=jax.default_backend(),
        command=" ".join([f"python {Path(__file__).name}", *(sys.argv[1:] if argv is None else argv)]),
    )
    result["rows"] = measure(a.bodies, a.goals, [0.0, *[h for h in a.heights if h]], a.n, a.repeats, log)
    result["uptime_end"] = uptime()
    result["total_s"] = time.perf_counter() - start
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "load_transfer_throughput.json").write_text(json.dumps(result, indent=1))
    (out / "load_transfer_throughput.md").write_text(markdown(result))
    log(f"wrote {out / 'load_transfer_throughput.md'}")


if __name__ == "__main__":
    main()
