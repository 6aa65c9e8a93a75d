"""Crash-safe, resumable, self-checking writer of batch results (CSV).

Every finished chunk goes to its own part file (tmp file + `os.replace`), and the parts
folder's record (`_manifest`: a manifest replaced atomically, and a journal a line per part,
so that saving a part costs the same whatever the parts before it) holds the inputs'
fingerprint and, per part, its range and SHA-256. `os.replace` protects against a kill, not
against a full disk, a lost write or a hand edit, so a resume trusts nothing it has not
checked: a part is reused only if its checksum matches the record (or, for a part that
landed just before the line that lists it, if every row parses), it has exactly one row per
goal of its range, and each row names its own goal bit for bit. A bad part is deleted and its
goals are planned again. `finish` checks every part once more, writes the final CSV in input
order in one atomic step, and only then removes the parts folder.

The goals come from a `GoalSource` (`_goal_files`) read part by part, so neither writing,
resuming nor finishing holds more than one part's goals and rows.
"""

from __future__ import annotations

import csv
import hashlib
import io
import os
import shutil
from pathlib import Path

import numpy as np

from .._status import PlanStatus
from ._atomic import atomic_write_pieces, atomic_write_text
from ._goal_files import ArrayGoals, Column, GoalSource
from ._manifest import PartsRecord

RESULT_COLUMNS = "X,Y,theta,vx,vy,w,stop_time,converged,iterations,ode_solves,residual,status".split(",")
_FLOATS = ("X", "Y", "theta", "vx", "vy", "w", "stop_time", "residual")
_INTS = ("iterations", "ode_solves")
_STATUS_NAMES = frozenset(s.name for s in PlanStatus)


def result_rows(goals, plan, prefix=None):
    """CSV rows (lists of strings) for goals (n, 3) and a batched `Plan` with leading axis n.

    Floats are written with `repr`, which round-trips exactly; `status` is the `PlanStatus`
    member name (CONVERGED, MAX_ITERATIONS, ...); `converged` is true/false. `prefix`: n
    lists of strings put in front of the rows (a shard's `row,shard,n_goals`).
    """
    v = np.asarray(plan.velocity)
    cols = [np.asarray(getattr(plan, k)) for k in ("stop_time", "converged", "iterations", "ode_solves")]
    residual, status = np.asarray(plan.residual), np.asarray(plan.status)
    rows = []
    for i in range(len(goals)):
        rows.append(
            ([] if prefix is None else list(prefix[i]))
            + [repr(float(x)) for x in goals[i]]
            + [repr(float(x)) for x in v[i]]
            + [repr(float(cols[0][i])), "true" if cols[1][i] else "false", str(int(cols[2][i]))]
            + [str(int(cols[3][i])), repr(float(residual[i])), PlanStatus(int(status[i])).name]
        )
    return rows


def parse_row(cells, columns) -> dict:
    """One CSV row as a dict of typed values; ValueError if any cell is malformed."""
    if len(cells) != len(columns):
        raise ValueError(f"expected {len(columns)} values, got {len(cells)}")
    row = {}
    for name, cell in zip(columns, cells):
        if name in _FLOATS:
            row[name] = float(cell)
        elif name in _INTS or name in ("row", "n_goals"):
            row[name] = int(cell)
        elif name == "converged":
            if cell not in ("true", "false"):
                raise ValueError(f"converged must be true or false, got {cell!r}")
            row[name] = cell == "true"
        elif name == "status":
            if cell not in _STATUS_NAMES:
                raise ValueError(f"unknown status {cell!r}")
            row[name] = cell
        else:
            row[name] = cell
    return row


def read_results(path):
    """Read a results CSV back as a dict of column name -> numpy array (status as names).

    Raises ValueError naming the file and line of the first malformed row.
    """
    with open(path, newline="") as f:
        reader = csv.reader(f)
        columns = next(reader, None)
        if columns is None:
            raise ValueError(f"{path}: empty file; expected the header {','.join(RESULT_COLUMNS)}")
        if not set(RESULT_COLUMNS) <= set(columns):
            raise ValueError(f"{path}, line 1: not a slidejax results file (header {','.join(columns)})")
        rows = []
        for cells in reader:
            try:
                rows.append(parse_row(cells, columns))
            except ValueError as e:
                raise ValueError(f"{path}, line {reader.line_num}: {e}") from None
    dtypes = {"status": str, "converged": bool, "shard": str}
    return {
        name: np.array(
            [r[name] for r in rows], dtype=dtypes.get(name, float if name in _FLOATS else np.int64)
        )
        for name in columns
    }


def csv_text(rows, columns=None) -> str:
    """Rows as CSV text, with a header line when `columns` is given."""
    lines = [] if columns is None else [",".join(columns)]
    return "\n".join(lines + [",".join(r) for r in rows]) + "\n"


def fingerprint(*parts) -> str:
    """A hash of everything that determines the results (goals, starts, body file, options).
    A `Column` of a goal source is hashed block by block, as the whole array would be."""
    h = hashlib.sha256()
    for p in parts:
        if isinstance(p, Column):
            for block in p.blocks():
                h.update(np.ascontiguousarray(block).tobytes())
        else:
            h.update(np.ascontiguousarray(p).tobytes() if isinstance(p, np.ndarray) else repr(p).encode())
        h.update(b"\0")
    return h.hexdigest()


def status_counts(path) -> dict[str, int]:
    """{status name: rows} of a results CSV, read row by row."""
    counts: dict[str, int] = {}
    with open(path, newline="") as f:
        reader = csv.reader(f)
        where = next(reader).index("status")
        for cells in reader:
            counts[cells[where]] = counts.get(cells[where], 0) + 1
    return counts


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


class _Spans:
    """Disjoint row ranges [a, b), filed under the blocks of `BLOCK` rows they touch, so that
    an overlap test costs the blocks a range covers, not the ranges so far."""

    BLOCK = 1024

    def __init__(self):
        self.at: dict[int, list[tuple[int, int]]] = {}

    def _blocks(self, a: int, b: int) -> range:
        return range(a // self.BLOCK, (b - 1) // self.BLOCK + 1)

    def overlaps(self, a: int, b: int) -> bool:
        return any(c < b and a < d for k in self._blocks(a, b) for c, d in self.at.get(k, ()))

    def add(self, a: int, b: int):
        for k in self._blocks(a, b):
            self.at.setdefault(k, []).append((a, b))


class ResultWriter:
    """Crash-safe, resumable writer of batch results to `out` (CSV with `columns`).

    Finished rows go to `<out>.parts/part_<start>_<stop>.csv` (positions in this run's list
    of goals, stop exclusive); `manifest.json` and `journal.jsonl` beside them record the
    fingerprint, the number of goals and each finished part's range and SHA-256
    (`_manifest`). See the module docstring for what a resume checks.

    **Arguments:**
    - `out`: final CSV path.
    - `goals`: (n, 3) goals of this run, in order (rows must name them), or a `GoalSource`
      (`_goal_files`), read a part at a time.
    - `fingerprint`: a string identifying the inputs (`fingerprint(...)`); a resume with
      other inputs is refused.
    - `resume`: continue from an existing parts folder. Without it, an existing parts folder
      is an error (so an interrupted run's results are never overwritten by accident).
    - `columns`: the CSV header (default `RESULT_COLUMNS`; shards add `row,shard` in front).
    """

    def __init__(self, out, goals, fingerprint: str, resume: bool = False, columns=tuple(RESULT_COLUMNS)):
        self.out = Path(out)
        self.parts = self.out.with_name(self.out.name + ".parts")
        self.source = goals if isinstance(goals, GoalSource) else ArrayGoals(goals)
        self.n_goals = self.source.n
        self.fingerprint = fingerprint
        self.columns = tuple(columns)
        self.done: dict[tuple[int, int], str] = {}  # (start, stop) -> sha256 of the part file
        self.spans = _Spans()
        self.rejected: list[tuple[str, str]] = []  # (part file name, why) found bad on resume
        self.resumed = False
        self.record = PartsRecord(self.parts)
        if not self.out.parent.is_dir():
            raise ValueError(f"{self.out}: the folder {self.out.parent} does not exist")
        if self.parts.exists():
            if not resume:
                raise ValueError(
                    f"{self.parts} holds results of an interrupted run; pass --resume to continue it "
                    "or delete that folder to start over"
                )
            self._load()
            self.resumed = True
        else:
            self._create()

    @property
    def manifest(self) -> Path:
        return self.record.manifest

    def _create(self):
        # Build the folder with its manifest under a tmp name, then rename: the parts folder
        # never exists without a manifest.
        tmp = self.parts.with_name(f".{self.parts.name}.{os.getpid()}.tmp")
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir()
        self.record.write_manifest(self.fingerprint, self.n_goals, {}, folder=tmp)
        os.replace(tmp, self.parts)

    def _load(self):
        try:
            info, listed = self.record.load()
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise ValueError(
                f"{self.manifest}: unreadable ({e}); delete {self.parts} to start over"
            ) from None
        if info.get("fingerprint") != self.fingerprint or info.get("n_goals") != self.n_goals:
            raise ValueError(
                f"{self.parts} was made with other inputs (goals, body or options); "
                "rerun with the same inputs, or delete that folder to start over"
            )
        candidates: dict[tuple[int, int], str | None] = dict(listed)
        for p in self.parts.glob("part_*_*.csv"):
            try:
                start, stop = (int(s) for s in p.stem.split("_")[1:])
            except ValueError:
                continue
            # A part file can land just before the line that lists it: check its rows.
            candidates.setdefault((start, stop), None)
        for (start, stop), digest in sorted(candidates.items()):
            why, data = self._check_part(start, stop, digest)
            if why is None:
                self.done[(start, stop)] = _sha256(data)
            else:
                self.rejected.append((self._part_name(start, stop), why))
                self._part_path(start, stop).unlink(missing_ok=True)
        self.done = self._without_overlaps(self.done)
        for a, b in self.done:
            self.spans.add(a, b)
        self.record.compact(self.fingerprint, self.n_goals, self.done)

    def _without_overlaps(self, done):
        kept, pos = {}, 0
        for (a, b), h in sorted(done.items()):
            if a >= pos:
                kept[(a, b)], pos = h, b
            else:
                self.rejected.append((self._part_name(a, b), "overlaps another part"))
                self._part_path(a, b).unlink(missing_ok=True)
        return kept

    def _check_part(self, start: int, stop: int, digest: str | None) -> tuple[str | None, bytes]:
        """(why the part file for goals start..stop cannot be reused, or None if it can; its bytes)."""
        if not 0 <= start < stop <= self.n_goals:
            return f"range {start}..{stop} outside 0..{self.n_goals}", b""
        path = self._part_path(start, stop)
        try:
            data = path.read_bytes()
        except OSError:
            return "missing", b""
        if digest is not None and _sha256(data) != digest:
            return "checksum mismatch", data
        try:
            text = data.decode()
            rows = [parse_row(cells, self.columns) for cells in csv.reader(io.StringIO(text))]
        except (UnicodeDecodeError, ValueError, csv.Error) as e:
            return f"does not parse ({e})", data
        if len(rows) != stop - start:
            return f"{len(rows)} rows instead of {stop - start}", data
        got = np.array([[r["X"], r["Y"], r["theta"]] for r in rows])
        if not np.array_equal(got, self.source.read(start, stop)[0]):
            return "rows name other goals", data
        return None, data

    @staticmethod
    def _part_name(start: int, stop: int) -> str:
        return f"part_{start:09d}_{stop:09d}.csv"

    def _part_path(self, start: int, stop: int) -> Path:
        return self.parts / self._part_name(start, stop)

    @property
    def n_done(self) -> int:
        return sum(stop - start for start, stop in self.done)

    def missing(self) -> list[tuple[int, int]]:
        """Ranges [start, stop) of goals not yet written, in order."""
        gaps, pos = [], 0
        for start, stop in sorted(self.done):
            if start > pos:
                gaps.append((pos, start))
            pos = max(pos, stop)
        if pos < self.n_goals:
            gaps.append((pos, self.n_goals))
        return gaps

    def write(self, start: int, rows):
        """Save the rows for goals start, start + 1, ... (one part file, then its journal line)."""
        stop = start + len(rows)
        if start < 0 or stop > self.n_goals or self.spans.overlaps(start, stop):
            raise ValueError(f"rows {start}..{stop} overlap finished rows or fall outside 0..{self.n_goals}")
        text = csv_text(rows)
        atomic_write_text(self._part_path(start, stop), text)
        digest = _sha256(text.encode())
        self.record.append(start, stop, digest)
        self.done[(start, stop)] = digest
        self.spans.add(start, stop)

    def finish(self) -> Path:
        """Check every part again, assemble `out` in input order atomically, then remove the parts."""
        if self.missing():
            raise ValueError(f"cannot finish: goals {self.missing()} have no results yet")
        self.record.close()
        atomic_write_pieces(self.out, self._checked_parts())
        shutil.rmtree(self.parts)
        return self.out

    def _checked_parts(self):
        """The header, then each part's text in input order, each checked as it is read."""
        yield ",".join(self.columns) + "\n"
        for (start, stop), digest in sorted(self.done.items()):
            why, data = self._check_part(start, stop, digest)
            if why is not None:
                raise ValueError(
                    f"{self._part_path(start, stop)}: {why} since it was written; "
                    "run the same command with --resume to plan those goals again"
                )
            yield data.decode()
