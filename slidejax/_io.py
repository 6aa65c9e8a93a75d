"""Files at the edge of the package: body files (TOML), goal lists (CSV/.npy), and a
resumable, crash-safe writer for batch results.

Body file (TOML), one of two shapes:

    vertices = [[0, 0], [0.2, 0], [0.2, 0.1], [0, 0.1]]   # as-given frame, m
    density = 200.0                                       # kg/m^2 (default 200)
    mu = 0.5                                              # required
    g = 9.81                                              # m/s^2 (default 9.81)

or, for piecewise-constant density, `[[regions]]` tables each with `vertices` and
`density` instead of the top-level pair. An optional `[friction]` table picks the model:
`model = "gauss"` (keys `order`, `subdivisions`, `smoothing`) or `model = "exact"` (keys
`switch`, `fallback_order`). Unknown keys are errors.

Batch results are written chunk by chunk: every finished chunk goes to its own part file
(tmp file + `os.replace`, so a part file is either complete or absent), and a manifest
(also replaced atomically) records the inputs' fingerprint and the finished ranges. A run
killed at any moment resumes from what is on disk; the final file is assembled in input
order and moved into place atomically.
"""

from __future__ import annotations

import csv
import hashlib
import json
import os
import shutil
import tomllib
from pathlib import Path

import numpy as np

from ._body import Body
from ._friction import EdgeIntegrals, GaussQuadrature
from ._status import PlanStatus

_TOP_KEYS = ("name", "vertices", "density", "regions", "mu", "g", "friction")
_REGION_KEYS = ("vertices", "density")
_FRICTION_KEYS = {
    "gauss": ("model", "order", "subdivisions", "smoothing"),
    "exact": ("model", "switch", "fallback_order"),
}
_INT_KEYS = ("order", "subdivisions", "fallback_order")

GOAL_COLUMNS = ("X", "Y", "theta")
START_COLUMNS = ("X0", "Y0", "theta0")
RESULT_COLUMNS = "X,Y,theta,vx,vy,w,stop_time,converged,iterations,ode_solves,residual,status".split(",")


def _check_keys(table: dict, allowed, where: str):
    for key in table:
        if key not in allowed:
            raise ValueError(f"unknown key {key!r} in {where}; allowed keys: {', '.join(allowed)}")


def _number(value, where: str, integer: bool = False):
    # TOML booleans are Python bools, which are ints: refuse them explicitly.
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        kind = "an integer" if integer else "a number"
        raise ValueError(f"{where} must be {kind}, got {value!r}")
    if integer and not isinstance(value, int):
        raise ValueError(f"{where} must be an integer, got {value!r}")
    return value if integer else float(value)


def _vertices(value, where: str):
    if not isinstance(value, list) or not all(isinstance(p, list) and len(p) == 2 for p in value):
        raise ValueError(f"{where} must be a list of [x, y] pairs, e.g. [[0, 0], [0.2, 0], [0, 0.1]]")
    return [[_number(c, where) for c in p] for p in value]


def _friction_model(table):
    if not isinstance(table, dict):
        raise ValueError('friction must be a table, e.g. [friction] with model = "gauss"')
    model = table.get("model")
    if model not in _FRICTION_KEYS:
        raise ValueError(f'friction.model must be "gauss" or "exact", got {model!r}')
    _check_keys(table, _FRICTION_KEYS[model], f"[friction] (model = {model!r})")
    opts = {k: _number(v, f"friction.{k}", k in _INT_KEYS) for k, v in table.items() if k != "model"}
    return GaussQuadrature(**opts) if model == "gauss" else EdgeIntegrals(**opts)


def body_from_dict(data: dict) -> Body:
    """Build a `Body` from the parsed contents of a body file (see the module docstring)."""
    _check_keys(data, _TOP_KEYS, "the body file")
    if "mu" not in data:
        raise ValueError("missing key 'mu' (the friction coefficient, e.g. mu = 0.5)")
    mu = _number(data["mu"], "mu")
    g = _number(data.get("g", 9.81), "g")
    friction = _friction_model(data["friction"]) if "friction" in data else None
    if ("vertices" in data) == ("regions" in data):
        raise ValueError("give either top-level 'vertices' (with 'density') or [[regions]] tables, not both")
    if "vertices" in data:
        density = _number(data.get("density", 200.0), "density")
        return Body.polygon(_vertices(data["vertices"], "vertices"), density, mu, g, friction)
    if "density" in data:
        raise ValueError("top-level 'density' goes with top-level 'vertices'; give each region its own")
    regions = data["regions"]
    if not isinstance(regions, list) or not regions or not all(isinstance(r, dict) for r in regions):
        raise ValueError("regions must be [[regions]] tables, each with 'vertices' and 'density'")
    pieces = []
    for k, region in enumerate(regions):
        _check_keys(region, _REGION_KEYS, f"regions[{k}]")
        for key in _REGION_KEYS:
            if key not in region:
                raise ValueError(f"regions[{k}] is missing {key!r}")
        verts = _vertices(region["vertices"], f"regions[{k}].vertices")
        pieces.append((verts, _number(region["density"], f"regions[{k}].density")))
    return Body.regions(pieces, mu, g, friction)


def load_body(path) -> Body:
    """Read a TOML body file. Raises ValueError (message starts with the path) if malformed."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError:
        raise ValueError(f"{path}: no such file") from None
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{path}: not valid TOML: {e}") from None
    try:
        return body_from_dict(data)
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None


def read_goals(path):
    """Goals (N, 3) and starts (N, 3) or None from a CSV (header `X,Y,theta`, optional
    `X0,Y0,theta0`) or a .npy array of shape (N, 3). Raises ValueError saying where."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such file")
    if path.suffix == ".npy":
        try:
            arr = np.load(path, allow_pickle=False)
        except (ValueError, OSError) as e:
            raise ValueError(f"{path}: not a readable .npy array: {e}") from None
        if arr.ndim != 2 or arr.shape[1] != 3 or arr.shape[0] == 0 or arr.dtype.kind not in "iuf":
            raise ValueError(f"{path}: need a numeric (N, 3) array of goals, got {arr.dtype} {arr.shape}")
        arr = arr.astype(np.float64)
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{path}: row {int(np.argmin(np.isfinite(arr).all(axis=1)))} is not finite")
        return arr, None
    return _read_goal_csv(path)


def _read_goal_csv(path: Path):
    with open(path, newline="") as f:
        reader = csv.reader(f)
        header = next(reader, None)
        if header is None:
            raise ValueError(f"{path}: empty file; the first line must be the header X,Y,theta")
        names = [h.strip() for h in header]
        allowed = GOAL_COLUMNS + START_COLUMNS
        for name in names:
            if name not in allowed:
                raise ValueError(f"{path}, line 1: unknown column {name!r}; allowed: {', '.join(allowed)}")
        if len(set(names)) != len(names) or not set(GOAL_COLUMNS) <= set(names):
            raise ValueError(f"{path}, line 1: the header needs X,Y,theta once each (got {','.join(names)})")
        has_start = any(n in names for n in START_COLUMNS)
        if has_start and not set(START_COLUMNS) <= set(names):
            raise ValueError(f"{path}, line 1: give all of X0,Y0,theta0 or none of them")
        rows = []
        for cells in reader:
            if not any(c.strip() for c in cells):
                continue  # blank line
            line = reader.line_num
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
            rows.append(row)
    if not rows:
        raise ValueError(f"{path}: no goals below the header")
    table = np.asarray(rows, dtype=np.float64)
    goals = table[:, [names.index(n) for n in GOAL_COLUMNS]]
    starts = table[:, [names.index(n) for n in START_COLUMNS]] if has_start else None
    return goals, starts


def result_rows(goals, plan):
    """CSV rows (lists of strings) for goals (n, 3) and a batched `Plan` with leading axis n.

    Floats are written with `repr`, which round-trips exactly; `status` is the `PlanStatus`
    member name (CONVERGED, MAX_ITERATIONS, ...); `converged` is true/false.
    """
    v = np.asarray(plan.velocity)
    cols = [np.asarray(getattr(plan, k)) for k in ("stop_time", "converged", "iterations", "ode_solves")]
    residual, status = np.asarray(plan.residual), np.asarray(plan.status)
    rows = []
    for i in range(len(goals)):
        rows.append(
            [repr(float(x)) for x in goals[i]]
            + [repr(float(x)) for x in v[i]]
            + [repr(float(cols[0][i])), "true" if cols[1][i] else "false", str(int(cols[2][i]))]
            + [str(int(cols[3][i])), repr(float(residual[i])), PlanStatus(int(status[i])).name]
        )
    return rows


def _atomic_write_text(path: Path, text: str):
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "w", newline="") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _csv_text(rows, header=True) -> str:
    lines = [",".join(RESULT_COLUMNS)] if header else []
    return "\n".join(lines + [",".join(r) for r in rows]) + "\n"


def fingerprint(*parts) -> str:
    """A hash of everything that determines the results (goals, starts, body file, options)."""
    h = hashlib.sha256()
    for p in parts:
        h.update(np.ascontiguousarray(p).tobytes() if isinstance(p, np.ndarray) else repr(p).encode())
        h.update(b"\0")
    return h.hexdigest()


class ResultWriter:
    """Crash-safe, resumable writer of batch results to `out` (CSV, `RESULT_COLUMNS`).

    Finished rows go to `<out>.parts/part_<start>_<stop>.csv` (0-based goal indices, stop
    exclusive), each written to a tmp file and moved into place with `os.replace`, so a part
    file is complete or absent even after `kill -9`. `manifest.json` beside them holds the
    inputs' `fingerprint`, the number of goals and the finished ranges. `finish()` writes
    `out` in input order (atomically) and removes the parts folder.

    **Arguments:**
    - `out`: final CSV path.
    - `n_goals`: number of goals in the whole run.
    - `fingerprint`: a string identifying the inputs (`fingerprint(...)`); a resume with
      other inputs is refused.
    - `resume`: continue from an existing parts folder. Without it, an existing parts folder
      is an error (so an interrupted run's results are never overwritten by accident).
    """

    def __init__(self, out, n_goals: int, fingerprint: str, resume: bool = False):
        self.out = Path(out)
        self.parts = self.out.with_name(self.out.name + ".parts")
        self.n_goals = int(n_goals)
        self.fingerprint = fingerprint
        self.done: list[tuple[int, int]] = []
        self.resumed = False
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
        return self.parts / "manifest.json"

    def _manifest_text(self) -> str:
        return json.dumps(
            {"version": 1, "fingerprint": self.fingerprint, "n_goals": self.n_goals, "done": self.done},
            indent=1,
        )

    def _create(self):
        # Build the folder with its manifest under a tmp name, then rename: the parts folder
        # never exists without a manifest.
        tmp = self.parts.with_name(f".{self.parts.name}.{os.getpid()}.tmp")
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir()
        _atomic_write_text(tmp / "manifest.json", self._manifest_text())
        os.replace(tmp, self.parts)

    def _load(self):
        try:
            info = json.loads(self.manifest.read_text())
        except (OSError, ValueError) as e:
            raise ValueError(
                f"{self.manifest}: unreadable ({e}); delete {self.parts} to start over"
            ) from None
        if info.get("fingerprint") != self.fingerprint or info.get("n_goals") != self.n_goals:
            raise ValueError(
                f"{self.parts} was made with other inputs (goals, body or options); "
                "rerun with the same inputs, or delete that folder to start over"
            )
        found = set(tuple(r) for r in info.get("done", []))
        # A part file can land just before the manifest that lists it: count it as done.
        for p in self.parts.glob("part_*_*.csv"):
            start, stop = (int(s) for s in p.stem.split("_")[1:])
            if sum(1 for _ in open(p)) == stop - start:
                found.add((start, stop))
        self.done = sorted(r for r in found if (self.parts / self._part_name(*r)).is_file())

    @staticmethod
    def _part_name(start: int, stop: int) -> str:
        return f"part_{start:09d}_{stop:09d}.csv"

    @property
    def n_done(self) -> int:
        return sum(stop - start for start, stop in self.done)

    def missing(self) -> list[tuple[int, int]]:
        """Ranges [start, stop) of goals not yet written, in order."""
        gaps, pos = [], 0
        for start, stop in self.done:
            if start > pos:
                gaps.append((pos, start))
            pos = max(pos, stop)
        if pos < self.n_goals:
            gaps.append((pos, self.n_goals))
        return gaps

    def write(self, start: int, rows):
        """Save the rows for goals start, start + 1, ... (one part file, then the manifest)."""
        stop = start + len(rows)
        if start < 0 or stop > self.n_goals or any(a < stop and start < b for a, b in self.done):
            raise ValueError(f"rows {start}..{stop} overlap finished rows or fall outside 0..{self.n_goals}")
        _atomic_write_text(self.parts / self._part_name(start, stop), _csv_text(rows, header=False))
        self.done = sorted(self.done + [(start, stop)])
        _atomic_write_text(self.manifest, self._manifest_text())

    def finish(self) -> Path:
        """Assemble `out` in input order, atomically, and remove the parts folder."""
        if self.missing():
            raise ValueError(f"cannot finish: goals {self.missing()} have no results yet")
        text = [",".join(RESULT_COLUMNS) + "\n"]
        for start, stop in self.done:
            text.append((self.parts / self._part_name(start, stop)).read_text())
        _atomic_write_text(self.out, "".join(text))
        shutil.rmtree(self.parts)
        return self.out


def read_results(path):
    """Read a results CSV back as a dict of column name -> numpy array (status as names)."""
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        rows = list(reader)
    out = {}
    for name in RESULT_COLUMNS:
        vals = [r[name] for r in rows]
        if name == "status":
            out[name] = np.array(vals)
        elif name == "converged":
            out[name] = np.array([v == "true" for v in vals])
        elif name in ("iterations", "ode_solves"):
            out[name] = np.array([int(v) for v in vals])
        else:
            out[name] = np.array([float(v) for v in vals])
    return out
