"""The many-goal commands of `slidejax`: batch (resumable, shardable) and merge.

`batch` hands the goals to `plan_batch` range by range and saves each finished chunk
through `ResultWriter`, so that `--resume` continues after Ctrl-C, `kill -9`, a full disk
or a damaged part file. With `--shard K/P` it plans only rows K, K + P, ... (one task of a
job array) and writes a shard CSV that `merge` assembles with the other shards.
"""

from __future__ import annotations

import sys

import numpy as np

from ._single import InputError
from ._writer import result_rows


def _progress_bar(args, total, initial):
    if args.no_progress:
        return None
    from tqdm import tqdm

    # rate_noinv: always goals/s (tqdm would switch to s/goal below 1 goal/s).
    fmt = "{l_bar}{bar}| {n_fmt}/{total_fmt} [{elapsed}<{remaining}, {rate_noinv_fmt}]"
    return tqdm(total=total, initial=initial, unit="goal", desc="planning", file=sys.stderr, bar_format=fmt)


CALL_GOALS = 1024  # goals per plan_batch call (each `on_chunk` range is saved as one part file)


def cmd_batch(args):
    from ._goal_files import EveryPth, open_goals
    from ._io import load_body, resolve_body
    from ._shards import SHARD_COLUMNS, parse_shard, shard_rows
    from ._writer import RESULT_COLUMNS, ResultWriter, fingerprint, status_counts

    for name in ("chunk_size", "workers", "threads", "shard_size"):
        if getattr(args, name) is not None and getattr(args, name) < 1:
            raise InputError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    shard = None if args.shard is None else parse_shard(args.shard)
    body = load_body(args.body)
    # The goals are read range by range (`_goal_files`): a goal file of any length is held a
    # part at a time, here and in `--dask`'s client.
    source = open_goals(args.goals)
    n_all = source.n
    if shard is not None:
        shard_rows(n_all, *shard)  # checks that shard K of P has rows
        source = EveryPth(source, *shard)
    options = (args.method, args.formulation, args.max_iterations, shard)
    key = fingerprint(
        source.column("goals"), source.column("starts"), resolve_body(args.body).read_bytes(), *options
    )
    columns = RESULT_COLUMNS if shard is None else SHARD_COLUMNS
    writer = ResultWriter(args.out, source, key, resume=args.resume, columns=columns)
    for name, why in writer.rejected:
        print(f"resume: {name} {why}: planning its goals again", file=sys.stderr)
    if writer.resumed:
        print(f"resuming: {writer.n_done} of {source.n} goals already done", file=sys.stderr)
    tag = None if shard is None else f"{shard[0]}/{shard[1]}"

    def prefix(lo, hi):  # a shard's row, shard and n_goals columns
        if shard is None:
            return None
        return [[str(shard[0] + shard[1] * i), tag, str(n_all)] for i in range(lo, hi)]

    bar = _progress_bar(args, source.n, writer.n_done)
    failures = []
    try:
        if args.dask is not None:
            failures = _plan_on_dask(args, body, source, writer, prefix, bar)
        else:
            _plan_here(args, body, source, writer, prefix, bar)
    except KeyboardInterrupt:
        if bar is not None:
            bar.close()
        print(
            f"interrupted: {writer.n_done} of {source.n} goals saved in {writer.parts}; "
            "run the same command with --resume to continue",
            file=sys.stderr,
        )
        return 130
    if bar is not None:
        bar.close()
    if failures:
        for f in failures:
            print(f"dask: {f}", file=sys.stderr)
        print(
            f"{len(failures)} shard(s) failed; the other {writer.n_done} of {source.n} goals are saved in "
            f"{writer.parts}: run the same command with --resume to plan the failed rows again",
            file=sys.stderr,
        )
        return 1
    out = writer.finish()
    summary = ", ".join(f"{c} {n}" for n, c in sorted(status_counts(out).items()))
    what = "" if tag is None else f" (shard {tag} of {n_all} goals; slidejax merge assembles the shards)"
    print(f"wrote {source.n} plans to {out}{what} ({summary})")
    return 0


def _plan_here(args, body, source, writer, prefix, bar):
    """Plan the rows `writer` misses in this process, one `plan_batch` call per range."""
    import slidejax as sj

    # One plan_batch call per range of CALL_GOALS goals: its warm-start waves stay inside
    # the range, and a killed run loses at most the unsaved chunks of one range.
    step = CALL_GOALS
    calls = [(a, min(a + step, stop)) for lo, stop in writer.missing() for a in range(lo, stop, step)]
    for a, b in calls:
        goals, starts = source.read(a, b)

        def save(start, chunk, offset=a, goals=goals):
            n = len(np.asarray(chunk.velocity))
            lo = offset + start
            writer.write(lo, result_rows(goals[start : start + n], chunk, prefix(lo, lo + n)))
            if bar is not None:
                bar.update(n)

        sj.plan_batch(
            body,
            goals,
            starts,
            args.method,
            args.formulation,
            chunk_size=args.chunk_size,
            workers=args.workers,
            threads=args.threads,
            max_iterations=args.max_iterations,
            on_chunk=save,
        )


def _plan_on_dask(args, body, source, writer, prefix, bar):
    """Plan the rows `writer` misses on the Dask cluster `--dask` names, a part per shard;
    returns the shards that failed for good."""
    import slidejax._dask._cluster as _cluster
    import slidejax._dask._to_file as _to_file

    if args.workers != 1:
        raise InputError(
            "--workers plans in processes of this machine; with --dask the cluster's workers plan"
        )
    options = dict(method=args.method, formulation=args.formulation, chunk_size=args.chunk_size)
    options.update(threads=args.threads, max_iterations=args.max_iterations)
    shard_size = args.shard_size  # None: one shard per worker thread (`_api.SHARD_RANGE`)
    with _cluster.connect(args.dask) as client:
        on_rows = None if bar is None else bar.update
        return _to_file.plan_into(
            writer,
            body,
            source,
            None,
            options,
            client=client,
            shard_size=shard_size,
            prefix=prefix,
            on_rows=on_rows,
        )


def cmd_merge(args):
    from ._shards import merge

    n = merge(args.shards, args.out)
    print(f"wrote {n} plans to {args.out} ({len(args.shards)} shards merged in input order)")
    return 0
