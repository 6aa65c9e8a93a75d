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

Goal files are read in `_goal_files.py` (`read_goals`, and range by range), the
resumable writer of batch results lives in `_writer.py`.
"""

from __future__ import annotations

import importlib.resources
import tomllib
from pathlib import Path

from .. import _friction
from .._body._body import Body
from ._goal_files import read_goals as read_goals  # noqa: F401  (public name, re-exported by the package)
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
