"""Files at the edge of the package: body files (TOML) and goal lists (CSV/.npy).

Body file (TOML), one of two shapes:

    vertices = [[0, 0], [0.2, 0], [0.2, 0.1], [0, 0.1]]   # as-given frame, m
    density = 200.0                                       # kg/m^2 (default 200)
    mu = 0.5                                              # required
    g = 9.81                                              # m/s^2 (default 9.81)
    com_height = 0.005                                    # m, COM above the table (default 0)

or, for piecewise-constant density, `[[regions]]` tables each with `vertices` and
`density` instead of the top-level pair. An optional `[friction]` table picks the model:
`model = "centred"` (the default: `slidejax.CentredRule`, keys are its arguments, e.g.
`along`, `radial`), `model = "gauss"` (keys `order`, `subdivisions`, `smoothing`) or
`model = "exact"` (keys `switch`, `fallback_order`). Unknown keys are errors.

The resumable writer of batch results lives in `_writer.py`.
"""

from __future__ import annotations

import csv
import importlib.resources
import tomllib
from pathlib import Path

import numpy as np

from .. import _friction
from .._body._body import Body
from ._writer import ResultWriter as ResultWriter  # noqa: F401  (public name, re-exported by the package)

_TOP_KEYS = ("name", "vertices", "density", "regions", "mu", "g", "friction", "com_height")
_REGION_KEYS = ("vertices", "density")
# model name -> (class name in slidejax._friction, allowed keys; None: the class's own arguments)
_FRICTION_MODELS = {
    "centred": ("CentredRule", None),
    "gauss": ("GaussQuadrature", ("model", "order", "subdivisions", "smoothing")),
    "exact": ("EdgeIntegrals", ("model", "switch", "fallback_order")),
}
_INT_KEYS = ("order", "subdivisions", "fallback_order")

GOAL_COLUMNS = ("X", "Y", "theta")
START_COLUMNS = ("X0", "Y0", "theta0")
EXAMPLE_BODIES = ("triangle", "rectangle", "pentagon", "uneven_rectangle")
EXAMPLE_GOALS = "goals.csv"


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
        raise ValueError('friction must be a table, e.g. [friction] with model = "centred"')
    model = table.get("model", "centred")
    if model not in _FRICTION_MODELS:
        names = ", ".join(f'"{m}"' for m in _FRICTION_MODELS)
        raise ValueError(f"friction.model must be one of {names}, got {model!r}")
    class_name, allowed = _FRICTION_MODELS[model]
    cls = getattr(_friction, class_name, None)
    if cls is None:
        raise ValueError(f'friction.model = "{model}" needs slidejax.{class_name}, missing in this version')
    if allowed is not None:
        _check_keys(table, allowed, f"[friction] (model = {model!r})")
    opts = {
        # A class's own arguments keep TOML's int/float distinction (orders are ints).
        k: _number(v, f"friction.{k}", k in _INT_KEYS or (allowed is None and isinstance(v, int)))
        for k, v in table.items()
        if k != "model"
    }
    try:
        return cls(**opts)
    except TypeError as e:
        # A key the class does not take: say which, and which ones it does take.
        raise ValueError(
            f"[friction] (model = {model!r}): {' '.join(str(e).split())}; its keys are the "
            f"arguments of slidejax.{class_name} (see help(slidejax.{class_name}))"
        ) from None


def _default_friction():
    """The TOML default, `model = "centred"`; the library's own default where CentredRule is absent."""
    return _friction.CentredRule() if hasattr(_friction, "CentredRule") else None


def body_from_dict(data: dict) -> Body:
    """Build a `Body` from the parsed contents of a body file (see the module docstring)."""
    _check_keys(data, _TOP_KEYS, "the body file")
    if "mu" not in data:
        raise ValueError("missing key 'mu' (the friction coefficient, e.g. mu = 0.5)")
    mu = _number(data["mu"], "mu")
    g = _number(data.get("g", 9.81), "g")
    friction = _friction_model(data["friction"]) if "friction" in data else _default_friction()
    height = _number(data.get("com_height", 0.0), "com_height")
    if ("vertices" in data) == ("regions" in data):
        raise ValueError("give either top-level 'vertices' (with 'density') or [[regions]] tables, not both")
    if "vertices" in data:
        density = _number(data.get("density", 200.0), "density")
        verts = _vertices(data["vertices"], "vertices")
        return Body.polygon(verts, density, mu, g, friction, com_height=height)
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
    return Body.regions(pieces, mu, g, friction, height)


def example_path(name: str) -> Path:
    """The packaged file of a built-in example: a body name (`EXAMPLE_BODIES`) or `EXAMPLE_GOALS`."""
    filename = name if name == EXAMPLE_GOALS else f"{name}.toml"
    return Path(str(importlib.resources.files("slidejax") / "examples" / filename))


def examples() -> dict:
    """Built-in examples: name -> packaged file (the four bodies of the paper, then the goals file)."""
    found = {name: example_path(name) for name in EXAMPLE_BODIES}
    found["goals"] = example_path(EXAMPLE_GOALS)
    return found


def resolve_body(spec) -> Path:
    """A body file path, or the packaged file of a built-in example named `spec`.

    An existing path wins over an example of the same name. Raises ValueError listing the
    example names when `spec` is neither.
    """
    path = Path(spec)
    if path.exists() or str(spec) not in EXAMPLE_BODIES:
        if not path.exists():
            raise ValueError(
                f"{spec}: no such file, and not a built-in example; examples: "
                f"{', '.join(EXAMPLE_BODIES)} (see slidejax examples)"
            )
        return path
    return example_path(str(spec))


def load_body(path) -> Body:
    """Read a TOML body file (or a built-in example by name, see `resolve_body`). Raises
    ValueError (message starts with the path) if malformed."""
    path = resolve_body(path)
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
