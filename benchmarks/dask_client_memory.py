"""The file form's client memory for goal files that differ 10x in length: the peak of this
process's heap (tracemalloc) and of its resident memory while `slidejax.dask`'s file form
plans a .npy goal file into a results CSV.

    python benchmarks/dask_client_memory.py [--goals 20000,200000] [--shard 1000] [--forms file,memory]

Only the client is measured, so the workers run a stub in place of `plan_batch` (made-up
columns that name their goals, progress reported half-way as the real task does): the
client's path is the real one (`_to_file.plan_into` and `ResultWriter`: the goal file's
fingerprint streamed, each shard's goals read when it is submitted, each result written as
a part and dropped, the parts assembled into the CSV). The workers' warm-up, which would
plan, is skipped. For contrast, the same run with the goals held in memory (`ArrayGoals`,
as the file form was before: the whole goal array, plus the client's log of its last 1,000
messages, which the runner now switches off) shows what holding N costs.
Writes benchmarks/results/dask_client_memory.{md,json}.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))

OUT = Path(__file__).parent / "results"


def stub(body, goals, starts, options, fields, report):
    """What a worker returns in place of planning: columns that name the goals."""
    from types import SimpleNamespace

    import slidejax._dask._progress as _progress

    n = len(goals)
    on_chunk = _progress.reporter(report, n)
    if on_chunk is not None:
        on_chunk(0, SimpleNamespace(status=np.zeros(n // 2)))
    zeros, counts = np.zeros(n), np.ones(n, int)
    return dict(velocity=goals.copy(), stop_time=zeros + 1, converged=zeros == 0, residual=zeros) | dict(
        iterations=counts, ode_solves=counts, status=counts
    )


def peak_rss_reset():
    """Reset the kernel's peak resident size of this process (Linux: /proc/self/clear_refs)."""
    try:
        Path("/proc/self/clear_refs").write_text("5")
    except OSError:
        pass


def peak_rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def run(client, body, path: Path, out: Path, shard: int, in_memory: bool) -> dict:
    import slidejax._cli._writer as _writer
    import slidejax._dask._to_file as _to_file
    from slidejax._cli._goal_files import ArrayGoals, open_goals

    goals_seen = []
    peak_rss_reset()
    rss0 = peak_rss_mb()
    tracemalloc.start()
    t0 = time.perf_counter()
    source = open_goals(path)
    if in_memory:
        source = ArrayGoals(source.read(0, source.n)[0])
    key = _writer.fingerprint(source.column("goals"), source.column("starts", zeros=True), "bench")
    writer = _writer.ResultWriter(out, source, key)
    failures = _to_file.plan_into(
        writer, body, source, None, {}, client=client, shard_size=shard, task=stub, on_rows=goals_seen.append
    )
    assert not failures
    writer.finish()
    seconds = time.perf_counter() - t0
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    rss = peak_rss_mb()
    table_rows = sum(1 for _ in open(out)) - 1
    assert table_rows == source.n and sum(goals_seen) == source.n
    return dict(
        goals=source.n,
        shard=shard,
        in_memory=in_memory,
        heap_peak_mb=peak / 2**20,
        rss_peak_mb=rss,
        rss_start_mb=rss0,
        seconds=seconds,
    )


def main():
    import distributed
    from provenance import commit, uptime, write_results

    import slidejax as sj
    import slidejax._dask._api as _api
    import slidejax._dask._cluster as _cluster

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--goals", default="20000,200000")
    ap.add_argument("--shard", type=int, default=1000)
    ap.add_argument("--forms", default="file,memory", help="file: goals read from the file; memory: held")
    args = ap.parse_args()
    sizes = [int(s) for s in args.goals.split(",")]
    body = sj.load_body(Path(sj.__file__).parent / "examples" / "triangle.toml")
    _api.warm_workers = lambda *a, **k: None  # the stub needs no compiled code on the workers
    up_before, at = uptime(), commit()
    cluster = _cluster.local_cluster(2)
    client = distributed.Client(cluster)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for in_memory in [form == "memory" for form in args.forms.split(",")]:
            for n in sizes:
                path = Path(tmp) / f"goals{n}.npy"
                np.save(path, np.random.default_rng(n).normal(size=(n, 3)))
                row = run(client, body, path, Path(tmp) / f"plans{n}-{in_memory}.csv", args.shard, in_memory)
                rows.append(row)
                print(row, flush=True)
    client.close()
    cluster.close()
    info = dict(commit=at, uptime_before=up_before, uptime_after=uptime(), cores=os.cpu_count(), rows=rows)
    write_results(OUT, "dask_client_memory", info, report)


def report(info) -> str:
    lines = [
        "# The Dask file form's client memory against the number of goals",
        "",
        f"Commit {info['commit']}; {info['cores']} CPUs, an embedded cluster of 2 workers running a stub "
        "in place of `plan_batch` (only the client is measured). `uptime` before: "
        f"{info['uptime_before']}; after: {info['uptime_after']}.",
        "",
        "| goals | shard | goals held | heap peak (MB, tracemalloc) | resident peak (MB) | "
        "resident at start (MB) | s |",
        "|---:|---:|---|---:|---:|---:|---:|",
    ]
    for r in info["rows"]:
        held = "the whole array (`ArrayGoals`)" if r["in_memory"] else "a shard at a time (goal file)"
        sizes = f"{r['heap_peak_mb']:.2f} | {r['rss_peak_mb']:.0f} | {r['rss_start_mb']:.0f}"
        lines.append(f"| {r['goals']:,} | {r['shard']:,} | {held} | {sizes} | {r['seconds']:.1f} |")
    lines += [
        "",
        "*heap peak*: the most memory Python and numpy had allocated at once during the run "
        "(tracemalloc, started with the run: the goal file's checks and fingerprint, the shards, "
        "the parts, the final CSV). *resident peak*: the process's VmHWM, reset before each run; "
        "it includes the interpreter, numpy, JAX and distributed (the start column), and the "
        "pages of the memory-mapped goal file that were read. The seconds are tracemalloc's, "
        "several times an untraced run's.",
        "",
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    main()
