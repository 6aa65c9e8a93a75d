"""Latency of the command line, cold and warm: `slidejax plan`, `simulate` and `batch`.

    python benchmarks/cli_latency.py [--batch-goals 1000] [--repeats 3]

Each command runs as a fresh process with its own cache folder: once cold (empty cache),
then `--repeats` times warm. Wall and CPU (user + sys of the child) seconds are recorded,
with the load average beside them: on a shared machine wall time follows the load, CPU
time much less. Targets (issue 10): warm `plan` < 3 s, warm `batch` of 1000 goals < 8 s.
Writes benchmarks/results/cli_latency.{md,json}.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from provenance import commit, uptime  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "benchmarks" / "results"


def timed(argv, env) -> dict:
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(argv, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)} failed ({proc.returncode}):\n{proc.stderr[-2000:]}")
    return {"wall_s": wall, "cpu_s": cpu, "load": os.getloadavg()[0]}


def measure(commands, repeats: int, work: Path) -> dict:
    out = {}
    for name, argv in commands.items():
        env = dict(os.environ, PYTHONPATH=str(ROOT), SLIDEJAX_CACHE_DIR=str(work / f"cache-{name}"))
        for key in ("SLIDEJAX_NO_CACHE", "EQX_ON_ERROR"):
            env.pop(key, None)
        runs = [timed(argv(work), env) for _ in range(repeats + 1)]
        out[name] = {"cold": runs[0], "warm": runs[1:]}
        warm = min(runs[1:], key=lambda r: r["wall_s"])
        print(
            f"{name}: cold {runs[0]['wall_s']:.1f} s, warm best "
            f"{warm['wall_s']:.2f} s wall / {warm['cpu_s']:.2f} s CPU (load {warm['load']:.1f})",
            flush=True,
        )
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch-goals", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="slidejax-cli-latency-"))
    rng = np.random.default_rng(0)
    n = args.batch_goals
    r, phi = rng.uniform(0.3, 3.0, n), rng.uniform(-np.pi, np.pi, n)
    np.save(work / "goals.npy", np.stack([r * np.cos(phi), r * np.sin(phi), rng.uniform(-3, 3, n)], axis=1))
    cli = [sys.executable, "-m", "slidejax.cli"]

    def batch(w):
        (w / "plans.csv").unlink(missing_ok=True)
        return cli + [
            "batch",
            "--body",
            "triangle",
            "--goals",
            str(w / "goals.npy"),
            "--out",
            str(w / "plans.csv"),
            "--no-progress",
        ]

    commands = {
        "plan": lambda w: cli + ["plan", "--body", "triangle", "--goal", "1.5", "2", "1"],
        "simulate": lambda w: cli + ["simulate", "--body", "triangle", "--velocity", "2.97", "3.96", "1.72"],
        f"batch {n}": batch,
    }
    try:
        results = measure(commands, args.repeats, work)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    meta = {"cpus": os.cpu_count(), "python": sys.version.split()[0], "repeats": args.repeats}
    meta.update(commit=commit(), uptime=uptime())
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "cli_latency.json").write_text(json.dumps({"meta": meta, "results": results}, indent=1))
    lines = [
        "# CLI latency",
        "",
        f"{meta['cpus']} CPUs; warm = best of "
        f"{args.repeats} runs, each a fresh process. CPU = user + sys of that process. "
        f"Commit {meta['commit']}; `uptime` at the end: {meta['uptime']}.",
        "",
        "| command | cold wall (s) | warm wall (s) | warm CPU (s) | load (1 min) |",
        "|---|---:|---:|---:|---:|",
    ]
    for name, r in results.items():
        w = min(r["warm"], key=lambda x: x["wall_s"])
        lines.append(
            f"| {name} | {r['cold']['wall_s']:.1f} | {w['wall_s']:.2f} | {w['cpu_s']:.2f} | {w['load']:.1f} |"
        )
    (RESULTS / "cli_latency.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
