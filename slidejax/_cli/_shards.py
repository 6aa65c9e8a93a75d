"""Sharded batches for job arrays: shard K of P plans rows K, K + P, K + 2P, ... of a goal
file, and `merge` puts the shards' CSVs back together in input order.

A shard's CSV has two columns in front of the usual ones: `row` (0-based position in the
goal file) and `shard` ("K/P"), plus `n_goals` (rows in the whole goal file), so that
`merge` needs nothing but the files: it checks that they agree on P and N, that no shard is
missing or given twice, and that every row 0..N-1 appears exactly once.
"""

from __future__ import annotations

import csv
import re
from pathlib import Path

import numpy as np

from ._atomic import atomic_write_text
from ._writer import RESULT_COLUMNS, parse_row

SHARD_COLUMNS = ("row", "shard", "n_goals", *RESULT_COLUMNS)


def parse_shard(text: str) -> tuple[int, int]:
    """Parse "K/P" into (K, P) with 0 <= K < P; ValueError saying how to write it otherwise."""
    m = re.fullmatch(r"\s*(\d+)\s*/\s*(\d+)\s*", str(text))
    if m is None or not 0 <= int(m[1]) < int(m[2]):
        raise ValueError(
            f"--shard must be K/P with 0 <= K < P (shard K of P, counted from 0, e.g. "
            f"$SLURM_ARRAY_TASK_ID/4), got {text!r}"
        )
    return int(m[1]), int(m[2])


def shard_rows(n_goals: int, k: int, p: int) -> np.ndarray:
    """Rows K, K + P, ... of a goal file of `n_goals` rows."""
    if k >= n_goals:
        raise ValueError(
            f"--shard {k}/{p}: the goal file has only {n_goals} goals; use at most {n_goals} shards"
        )
    return np.arange(k, n_goals, p)


def _read_shard(path: Path):
    """(K, P, N, {row: cells of RESULT_COLUMNS}) of one shard file; ValueError if malformed."""
    try:
        f = open(path, newline="")
    except FileNotFoundError:
        raise ValueError(f"{path}: no such file") from None
    with f:
        reader = csv.reader(f)
        header = next(reader, None)
        if header is None or tuple(header) != SHARD_COLUMNS:
            raise ValueError(
                f"{path}: not a shard file (its header must be {','.join(SHARD_COLUMNS)}; "
                "make shards with slidejax batch --shard K/P)"
            )
        ids, rows = set(), {}
        for cells in reader:
            where = f"{path}, line {reader.line_num}"
            try:
                parsed = parse_row(cells, SHARD_COLUMNS)
                ids.add((*parse_shard(parsed["shard"]), parsed["n_goals"]))
            except ValueError as e:
                raise ValueError(f"{where}: {' '.join(str(e).split())}") from None
            if parsed["row"] in rows:
                raise ValueError(f"{where}: row {parsed['row']} appears twice")
            rows[parsed["row"]] = cells[3:]
    if len(ids) != 1:
        what = "no rows" if not ids else f"rows of several shards ({sorted(ids)})"
        raise ValueError(f"{path}: {what}; give the CSVs written by slidejax batch --shard K/P")
    k, p, n = ids.pop()
    want = np.arange(k, n, p)
    got = np.array(sorted(rows))
    if len(got) != len(want) or np.any(got != want):
        lost = np.setdiff1d(want, got)[:5].tolist()
        raise ValueError(
            f"{path}: shard {k}/{p} should hold rows {k}, {k + p}, ... of {n} goals; rows {lost} are missing "
            "(an interrupted run? rerun it with --resume)"
        )
    return k, p, n, rows


def merge(paths, out) -> int:
    """Assemble shard CSVs into one results CSV at `out`, in input order, atomically.

    **Returns:** the number of rows written. Raises ValueError, in one line, naming a missing
    or duplicated shard or a file that disagrees with the others.
    """
    if not paths:
        raise ValueError("give the shard CSVs to merge, e.g. slidejax merge --out plans.csv shard-*.csv")
    out = Path(out)
    if not out.parent.is_dir():
        raise ValueError(f"{out}: the folder {out.parent} does not exist")
    shards, first = {}, None
    for path in map(Path, paths):
        k, p, n, rows = _read_shard(path)
        if first is None:
            first = (p, n, path)
        elif (p, n) != first[:2]:
            raise ValueError(
                f"{path} is shard {k}/{p} of {n} goals but {first[2]} is of {first[0]} shards of "
                f"{first[1]} goals; merge the shards of one run"
            )
        if k in shards:
            raise ValueError(f"shard {k}/{p} given twice: {shards[k][0]} and {path}")
        shards[k] = (path, rows)
    assert first is not None  # paths is not empty
    p, n, _ = first
    lost = [k for k in range(min(p, n)) if k not in shards]
    if lost:
        names = ", ".join(f"{k}/{p}" for k in lost)
        raise ValueError(
            f"shard {names} missing ({len(shards)} of {min(p, n)} given); run slidejax batch --shard "
            f"{lost[0]}/{p} for it, then merge again"
        )
    lines = [",".join(RESULT_COLUMNS)]
    for row in range(n):
        lines.append(",".join(shards[row % p][1][row]))
    atomic_write_text(out, "\n".join(lines) + "\n")
    return n
