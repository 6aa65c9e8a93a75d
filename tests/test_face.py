"""The package face: every public name resolves, type checkers see exactly the names the lazy
loader serves (the same objects), and `import slidejax` stays light."""

import ast
import importlib
import pathlib
import subprocess
import sys

import slidejax


def _type_checking_imports() -> dict[str, str]:
    """name -> module (relative to the package) of the imports under `if TYPE_CHECKING:`."""
    tree = ast.parse(pathlib.Path(slidejax.__file__).read_text())
    (block,) = [
        n for n in tree.body if isinstance(n, ast.If) and getattr(n.test, "id", "") == "TYPE_CHECKING"
    ]
    out = {}
    for node in block.body:
        assert isinstance(node, ast.ImportFrom) and node.level == 1
        for alias in node.names:
            assert alias.asname == alias.name, f"{alias.name}: re-export as `X as X` for type checkers"
            out[alias.name] = node.module
    return out


def test_type_checkers_see_every_public_name_as_the_same_object():
    seen = _type_checking_imports()
    assert sorted(seen) == slidejax.__all__
    for name, module in seen.items():
        assert getattr(importlib.import_module(f"slidejax.{module}"), name) is getattr(slidejax, name), name


def test_import_stays_light():
    heavy = "{'equinox', 'diffrax', 'optimistix'}"
    code = f"import sys, slidejax, slidejax.cli; print(sorted({heavy} & set(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_the_package_ships_its_type_marker():
    assert (pathlib.Path(slidejax.__file__).parent / "py.typed").is_file()
