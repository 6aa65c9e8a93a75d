"""Goal lists read range by range: a `GoalSource` hands out rows start..stop-1 (the goals,
and the starts or None) without holding the others, so that a batch of any length keeps a
few ranges in memory.

- `NpyGoals`: a .npy array (N, 3), through a read-only memory map.
- `CsvGoals`: a CSV with header `X,Y,theta` (optionally `X0,Y0,theta0`). Opening it checks
  every row once, with the same messages as `read_goals`, and keeps the byte offset of every
  `BLOCK`-th row, so that a range is read by seeking to the block before it.
- `ArrayGoals`: arrays already in memory; `EveryPth`: rows K, K + P, ... of another
  source (a `--shard K/P`).

`column` streams one column group (goals or starts) block by block for `_writer.fingerprint`,
which hashes it as it would hash the whole array.
"""

from __future__ import annotations

import abc
import csv
from collections.abc import Iterator
from pathlib import Path

import numpy as np

GOAL_COLUMNS = ("X", "Y", "theta")
START_COLUMNS = ("X0", "Y0", "theta0")
BLOCK = 4096  # rows between the byte offsets a CSV source keeps (and rows a column block streams)


class GoalSource(abc.ABC):
    """Rows of a goal list: `n` of them, with starts when `has_starts`."""

    n: int
    has_starts: bool

    @abc.abstractmethod
    def read(self, start: int, stop: int) -> tuple[np.ndarray, np.ndarray | None]:
        """(goals (stop - start, 3), starts of the same shape or None), float64, in row order."""

    def column(self, which: str, zeros: bool = False) -> Column | None:
        """The goals or the starts ("goals" / "starts") streamed by blocks; for a source
        without starts: None, or zeros when `zeros` (as `plan_batch` fills them in)."""
        if which == "starts" and not self.has_starts and not zeros:
            return None
        return Column(self, 0 if which == "goals" else 1)


class Column:
    """One column group of a source, as blocks of (rows, 3) float64 (for fingerprints)."""

    def __init__(self, source: GoalSource, index: int):
        self.source, self.index = source, index

    def blocks(self) -> Iterator[np.ndarray]:
        for a in range(0, self.source.n, BLOCK):
            b = min(a + BLOCK, self.source.n)
            block = self.source.read(a, b)[self.index]
            yield np.zeros((b - a, 3)) if block is None else block


class ArrayGoals(GoalSource):
    """Goals (N, 3) and starts (N, 3) or None already in memory."""

    def __init__(self, goals, starts=None):
        self.goals = np.asarray(goals, dtype=np.float64).reshape(-1, 3)
        self.starts = None if starts is None else np.asarray(starts, dtype=np.float64).reshape(-1, 3)
        self.n, self.has_starts = len(self.goals), starts is not None

    def read(self, start, stop):
        return self.goals[start:stop], None if self.starts is None else self.starts[start:stop]


class EveryPth(GoalSource):
    """Rows K, K + P, K + 2P, ... of `source` (rows of shard K of P)."""

    def __init__(self, source: GoalSource, k: int, p: int):
        self.source, self.k, self.p = source, k, p
        self.n, self.has_starts = len(range(k, source.n, p)), source.has_starts

    def read(self, start, stop):
        if stop <= start:
            return np.zeros((0, 3)), np.zeros((0, 3)) if self.has_starts else None
        lo, hi = self.k + self.p * start, self.k + self.p * (stop - 1) + 1
        step = self.p * max(1, BLOCK // self.p)  # a multiple of P: each piece starts on a kept row
        pieces = [self.source.read(a, min(a + step, hi)) for a in range(lo, hi, step)]
        goals = np.concatenate([g[:: self.p] for g, _ in pieces])
        starts = [s[:: self.p] for _, s in pieces if s is not None]
        return goals, np.concatenate(starts) if self.has_starts else None


class NpyGoals(GoalSource):
    """A numeric .npy array (N, 3) of goals, through a read-only memory map."""

    def __init__(self, path: Path):
        try:
            self.array = np.load(path, mmap_mode="r", allow_pickle=False)
        except (ValueError, OSError) as e:
            raise ValueError(f"{path}: not a readable .npy array: {e}") from None
        arr = self.array
        if arr.ndim != 2 or arr.shape[1] != 3 or arr.shape[0] == 0 or arr.dtype.kind not in "iuf":
            raise ValueError(f"{path}: need a numeric (N, 3) array of goals, got {arr.dtype} {arr.shape}")
        self.n, self.has_starts = int(arr.shape[0]), False
        for a in range(0, self.n, BLOCK):
            block = self.read(a, min(a + BLOCK, self.n))[0]
            finite = np.isfinite(block).all(axis=1)
            if not finite.all():
                raise ValueError(f"{path}: row {a + int(np.argmin(finite))} is not finite")

    def read(self, start, stop):
        return np.array(self.array[start:stop], dtype=np.float64), None


class CsvGoals(GoalSource):
    """A goal CSV, checked row by row once; a range is read from the offset of its block."""

    def __init__(self, path: Path):
        self.path, self.offsets = path, []  # byte offset of rows 0, BLOCK, 2 BLOCK, ...
        with open(path, "rb") as f:
            lines = _Lines(f, path)
            header = next(csv.reader(lines), None)
            if header is None:
                raise ValueError(f"{path}: empty file; the first line must be the header X,Y,theta")
            self.names = _check_header(path, [h.strip() for h in header])
            self.has_starts = START_COLUMNS[0] in self.names
            self.n = 0
            for offset, _ in _rows(path, lines, self.names):
                if self.n % BLOCK == 0:
                    self.offsets.append((offset, lines.number - 1))
                self.n += 1
        if self.n == 0:
            raise ValueError(f"{path}: no goals below the header")
        self.goal_index = [self.names.index(c) for c in GOAL_COLUMNS]
        self.start_index = [self.names.index(c) for c in START_COLUMNS] if self.has_starts else None

    def read(self, start, stop):
        if stop <= start:
            return np.zeros((0, 3)), None if self.start_index is None else np.zeros((0, 3))
        offset, before = self.offsets[start // BLOCK]
        rows = []
        with open(self.path, "rb") as f:
            f.seek(offset)
            lines = _Lines(f, self.path, offset, before)
            skip = start % BLOCK
            for _, row in _rows(self.path, lines, self.names):
                if skip:
                    skip -= 1
                    continue
                rows.append(row)
                if len(rows) == stop - start:
                    break
        table = np.array(rows, dtype=np.float64).reshape(-1, len(self.names))
        return table[:, self.goal_index], None if self.start_index is None else table[:, self.start_index]


class _Lines:
    """The decoded lines of a binary file, with the byte offset and number of the last one."""

    def __init__(self, f, path, offset: int = 0, number: int = 0):
        self.f, self.path, self.next_offset, self.number = f, path, offset, number
        self.offset = offset

    def __iter__(self):
        return self

    def __next__(self) -> str:
        raw = self.f.readline()
        if not raw:
            raise StopIteration
        self.offset, self.number = self.next_offset, self.number + 1
        self.next_offset += len(raw)
        try:
            return raw.decode()
        except UnicodeDecodeError:
            raise ValueError(f"{self.path}, line {self.number}: not UTF-8 text") from None


def _check_header(path, names: list[str]) -> list[str]:
    allowed = GOAL_COLUMNS + START_COLUMNS
    for name in names:
        if name not in allowed:
            raise ValueError(f"{path}, line 1: unknown column {name!r}; allowed: {', '.join(allowed)}")
    if len(set(names)) != len(names) or not set(GOAL_COLUMNS) <= set(names):
        raise ValueError(f"{path}, line 1: the header needs X,Y,theta once each (got {','.join(names)})")
    if any(n in names for n in START_COLUMNS) and not set(START_COLUMNS) <= set(names):
        raise ValueError(f"{path}, line 1: give all of X0,Y0,theta0 or none of them")
    return names


def _rows(path, lines: _Lines, names) -> Iterator[tuple[int, list[float]]]:
    """(byte offset, values) of each data row from `lines` on; ValueError naming the line and
    column of the first bad cell. Blank lines are skipped."""
    for cells in csv.reader(lines):
        if not any(c.strip() for c in cells):
            continue  # blank line
        line = lines.number
        if len(cells) != len(names):
            raise ValueError(f"{path}, line {line}: expected {len(names)} values, got {len(cells)}")
        row = []
        for col, (name, cell) in enumerate(zip(names, cells), start=1):
            try:
                x = float(cell)
            except ValueError:
                raise ValueError(
                    f"{path}, line {line}, column {col} ({name}): {cell.strip()!r} is not a number"
                ) from None
            if not np.isfinite(x):
                raise ValueError(f"{path}, line {line}, column {col} ({name}): {x} is not finite")
            row.append(x)
        yield lines.offset, row


def open_goals(path) -> GoalSource:
    """The goal file at `path` (.npy, or CSV otherwise) as a `GoalSource`, checked; ValueError
    saying where it is malformed."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such file")
    return NpyGoals(path) if path.suffix == ".npy" else CsvGoals(path)


def read_goals(path):
    """Goals (N, 3) and starts (N, 3) or None from a CSV (header `X,Y,theta`, optional
    `X0,Y0,theta0`) or a .npy array of shape (N, 3). Raises ValueError saying where."""
    source = open_goals(path)
    return source.read(0, source.n)
