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


def _progress_bar(args, total, initial):
    if args.no_progress:
        return None
    from tqdm import tqdm

    # rate_noinv: always goals/s (tqdm would switch to s/goal below 1 goal/s).
    fmt = "{l_bar}{bar}| {n_fmt}/{total_fmt} [{elapsed}<{remaining}, {rate_noinv_fmt}]"
    return tqdm(total=total, initial=initial, unit="goal", desc="planning", file=sys.stderr, bar_format=fmt)


CALL_GOALS = 1024  # goals per plan_batch call (each `on_chunk` range is saved as one part file)


def cmd_batch(args):
    import slidejax as sj

    from ._io import load_body, read_goals, resolve_body
    from ._shards import SHARD_COLUMNS, parse_shard, shard_rows
    from ._writer import RESULT_COLUMNS, ResultWriter, fingerprint, read_results, result_rows

    for name in ("chunk_size", "workers", "threads"):
        if getattr(args, name) is not None and getattr(args, name) < 1:
            raise InputError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    shard = None if args.shard is None else parse_shard(args.shard)
    body = load_body(args.body)
    goals, starts = read_goals(args.goals)
    n_all = len(goals)
    rows = np.arange(n_all) if shard is None else shard_rows(n_all, *shard)
    goals, starts = goals[rows], None if starts is None else starts[rows]
    options = (args.method, args.formulation, args.max_iterations, shard)
    key = fingerprint(goals, starts, resolve_body(args.body).read_bytes(), *options)
    columns = RESULT_COLUMNS if shard is None else SHARD_COLUMNS
    writer = ResultWriter(args.out, goals, key, resume=args.resume, columns=columns)
    for name, why in writer.rejected:
        print(f"resume: {name} {why}: planning its goals again", file=sys.stderr)
    if writer.resumed:
        print(f"resuming: {writer.n_done} of {len(goals)} goals already done", file=sys.stderr)
    tag = None if shard is None else f"{shard[0]}/{shard[1]}"
    bar = _progress_bar(args, len(goals), writer.n_done)
    try:
        # One plan_batch call per range of CALL_GOALS goals: its warm-start waves stay inside
        # the range, and a killed run loses at most the unsaved chunks of one range.
        step = CALL_GOALS
        calls = [(a, min(a + step, stop)) for lo, stop in writer.missing() for a in range(lo, stop, step)]
        for a, b in calls:

            def save(start, chunk, offset=a):
                n = len(np.asarray(chunk.velocity))
                lo = offset + start
                prefix = None if tag is None else [[str(r), tag, str(n_all)] for r in rows[lo : lo + n]]
                writer.write(lo, result_rows(goals[lo : lo + n], chunk, prefix))
                if bar is not None:
                    bar.update(n)

            sj.plan_batch(
                body,
                goals[a:b],
                None if starts is None else starts[a:b],
                args.method,
                args.formulation,
                chunk_size=args.chunk_size,
                workers=args.workers,
                threads=args.threads,
                max_iterations=args.max_iterations,
                on_chunk=save,
            )
    except KeyboardInterrupt:
        if bar is not None:
            bar.close()
        print(
            f"interrupted: {writer.n_done} of {len(goals)} goals saved in {writer.parts}; "
            "run the same command with --resume to continue",
            file=sys.stderr,
        )
        return 130
    if bar is not None:
        bar.close()
    out = writer.finish()
    names, counts = np.unique(read_results(out)["status"], return_counts=True)
    summary = ", ".join(f"{c} {n}" for n, c in zip(names, counts))
    what = "" if tag is None else f" (shard {tag} of {n_all} goals; slidejax merge assembles the shards)"
    print(f"wrote {len(goals)} plans to {out}{what} ({summary})")
    return 0


def cmd_merge(args):
    from ._shards import merge

    n = merge(args.shards, args.out)
    print(f"wrote {n} plans to {args.out} ({len(args.shards)} shards merged in input order)")
    return 0
