"""`slidejax.dask.plan_batch` on an embedded LocalCluster against the in-process default, in
the same run; the scheduler's overhead per shard, the best shard size, and the numbers of
the scaling model (docs/dask.md).

    python benchmarks/dask_scaling.py [--goals 20000] [--shards 1250,2500,5000,10000] [--repeats 1]

Body: the paper's triangle (`slidejax/examples/triangle.toml`); goals: the `benchmark`
distribution (`tests/cases.py`: 0.3-3 m in any direction, turns -3..3 rad), default
arguments. The baseline is `slidejax.plan_batch(body, goals)` in this process (threads =
the cores). The cluster is `--workers` (default: one per core) worker processes of one
thread each; every process is warmed before timing (the baseline by a first call, the
workers through the library's pinned warm-up), so both sides time planning, not compiling.
Each dask run is timed end to end (`plan_batch(..., client=...)`: scatter, shards, results
back, the Plan assembled). The scheduler's overhead per task is measured apart, with
trivial tasks that carry a shard's goals. Writes benchmarks/results/dask_scaling.{md,json}.
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
sys.path.insert(0, str(Path(__file__).parent.parent / "tests"))

OUT = Path(__file__).parent / "results"


def echo(goals):
    return goals.shape[0]


def task_overhead(client, shard: int, n_tasks: int = 400) -> float:
    """Seconds of wall time per trivial task that carries `shard` goals, all workers busy."""
    blocks = [np.random.default_rng(i).random((shard, 3)) for i in range(n_tasks)]
    t0 = time.perf_counter()
    futures = [client.submit(echo, b, pure=False) for b in blocks]
    client.gather(futures)
    return (time.perf_counter() - t0) / n_tasks


def busy_seconds(client, t0: float) -> float:
    """Worker seconds spent inside shard tasks that started after t0 (dask's task stream)."""
    total = 0.0
    for task in client.get_task_stream(start=t0):
        if str(task["key"]).startswith("slidejax-shard"):
            for part in task["startstops"]:
                if part["action"] == "compute" and part["start"] >= t0:
                    total += part["stop"] - part["start"]
    return total


def cpu_seconds() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def timed(fn):
    """(result, wall seconds, CPU seconds of this process)."""
    c0, t0 = cpu_seconds(), time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0, cpu_seconds() - c0


def main():
    import distributed
    from cases import make_goals
    from provenance import commit, uptime, write_results

    import slidejax as sj
    import slidejax._dask._cluster as _cluster
    import slidejax.dask as sjd

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--goals", type=int, default=20000)
    ap.add_argument("--shards", default="1250,2500,5000,10000")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--repeats", type=int, default=1)
    args = ap.parse_args()
    shard_sizes = [int(s) for s in args.shards.split(",")]
    body = sj.load_body(Path(sj.__file__).parent / "examples" / "triangle.toml")
    goals, _ = make_goals("benchmark", args.goals, np.random.default_rng(2026))
    load_before, up_before, at = os.getloadavg()[0], uptime(), commit()

    sj.plan_batch(body, goals[:2000])  # compile or load this process's executables
    cluster = _cluster.local_cluster(args.workers)
    client = distributed.Client(cluster)
    workers = len(client.scheduler_info()["workers"])
    sjd.plan_batch(body, goals[:2000], client=client, shard_size=1000)  # warm every worker
    overhead = {s: task_overhead(client, s) for s in (1250, 2500)}
    per_task = ", ".join(f"{v * 1e3:.1f} ms ({k} goals)" for k, v in overhead.items())
    print(f"scheduler overhead per task: {per_task}")
    client.get_task_stream()  # starts the scheduler's record of task timings

    rows = []
    for rep in range(args.repeats):
        for s in shard_sizes:
            # the in-process baseline right before each dask run: the shared machine's load drifts
            ref, base, base_cpu = timed(lambda: sj.plan_batch(body, goals))
            rows.append(
                dict(setup="in-process default", shard=None, seconds=base, cpu_s=base_cpu, repeat=rep)
            )
            print(
                f"in-process: {base:.2f} s ({args.goals / base:.0f} plans/s, {base_cpu:.1f} CPU s)",
                flush=True,
            )
            wall0 = time.time()
            w0 = sum(client.run(cpu_seconds).values())
            p, sec, own_cpu = timed(lambda: sjd.plan_batch(body, goals, client=client, shard_size=s))
            worker_cpu = sum(client.run(cpu_seconds).values()) - w0
            busy = busy_seconds(client, wall0)
            shards = -(-args.goals // s)
            same = np.array_equal(np.asarray(p.status), np.asarray(ref.status))
            land = float(np.max(np.asarray(p.residual)[np.asarray(p.converged)]))  # certified bound
            row = dict(setup="dask local", shard=s, seconds=sec, ratio=base / sec, busy_s=busy, shards=shards)
            row.update(
                repeat=rep, same_status=bool(same), max_landing=land, cpu_s=worker_cpu, client_cpu_s=own_cpu
            )
            row["converged"] = float(np.mean(np.asarray(p.converged)))
            row["per_shard_s"] = busy / shards
            row["overhead_per_shard_s"] = (sec * workers - busy) / shards
            rows.append(row)
            print(
                f"dask, shards of {s}: {sec:.2f} s = {base / sec:.2f}x in-process; {busy / shards:.3f} s "
                f"per shard on a worker, {(sec * workers - busy) / shards:.3f} s idle per shard; "
                f"{worker_cpu:.1f} worker CPU s, {own_cpu:.1f} client CPU s; same statuses {same}",
                flush=True,
            )
    client.close()
    cluster.close()
    info = dict(
        commit=at,
        uptime_before=up_before,
        uptime_after=uptime(),
        load_before=load_before,
        goals=args.goals,
        workers=workers,
        cores=os.cpu_count(),
        task_overhead_s=overhead,
        rows=rows,
    )
    write_results(OUT, "dask_scaling", info, report)


def report(info) -> str:
    lines = [
        "# slidejax.dask on an embedded LocalCluster, against the in-process default",
        "",
        f"Commit {info['commit']}; {info['cores']} CPUs, {info['workers']} worker processes of 1 thread; "
        f"{info['goals']:,} goals of the `benchmark` distribution on the triangle, default arguments. "
        f"`uptime` before: {info['uptime_before']}; after: {info['uptime_after']}. The machine is shared: "
        "compare the ratios, measured in the same run, rather than the seconds.",
        "",
        "Scheduler overhead per trivial task carrying a shard's goals (all workers busy): "
        + ", ".join(f"{v * 1e3:.1f} ms ({k} goals)" for k, v in info["task_overhead_s"].items())
        + ".",
        "",
        "| setup | shard | s | x in-process (run before) | CPU s | s per shard (worker) | idle s per shard | "
        "same statuses | converged | max landing error |",
        "|---|---:|---:|---:|---:|---:|---:|---|---:|---:|",
    ]
    for r in info["rows"]:
        if r["shard"] is None:
            lines.append(f"| {r['setup']} | | {r['seconds']:.2f} | 1.00 | {r['cpu_s']:.1f} | | | | | |")
            continue
        lines.append(
            f"| {r['setup']} | {r['shard']} | {r['seconds']:.2f} | {r['ratio']:.2f} | {r['cpu_s']:.1f} | "
            f"{r['per_shard_s']:.3f} | {r['overhead_per_shard_s']:.3f} | {r['same_status']} | "
            f"{100 * r['converged']:.2f} % | "
            f"{r['max_landing']:.1e} |"
        )
    lines += [
        "",
        "*x in-process*: against the in-process run just before it. *CPU s*: of this process "
        "(in-process) or of the workers (dask; the client and scheduler are in the JSON). "
        "*s per shard (worker)*: seconds a worker spent in one shard's task (dask's task stream). "
        "*idle s per shard*: (wall x workers - busy) / shards: scheduling, transfers, the warm-up "
        "check and the tail where one worker waits for the other's last shard.",
        "",
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    main()
