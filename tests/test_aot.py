"""Compiled executables kept on disk (slidejax._compiled._aot): keys and the in-process memo. The
cross-process path (save, load in a new process, call) is tested through the CLI by
.ci/smoke (a cold and a warm `slidejax plan`) and tests/test_cli.py (a killed batch resumed)."""

import pickle

import jax.numpy as jnp
import numpy as np
import pytest

import slidejax as sj
from slidejax._compiled import _aot


def test_key_covers_what_shapes_the_executable():
    tri = [(0, 0), (0.2, 0), (0, 0.1)]
    a, b = sj.Body.polygon(tri), sj.Body.polygon(tri, friction=sj.GaussQuadrature(order=2))
    heavy = sj.Body.polygon(tri, density=400.0)
    (la, _, ia), (_, _, ib), (lh, _, ih) = _aot.split(a), _aot.split(b), _aot.split(heavy)
    args = (la, np.zeros(3))
    base = _aot.key("plan", args, ("newton", ia))
    assert base == _aot.key("plan", args, ("newton", ia))  # stable
    assert base != _aot.key("plan", args, ("broyden", ia))  # settings
    assert base != _aot.key("simulate", args, ("newton", ia))  # function
    assert base != _aot.key("plan", (la, np.zeros(4)), ("newton", ia))  # shapes
    assert base != _aot.key("plan", (la, np.zeros(3, np.float32)), ("newton", ia))  # dtypes
    assert ia != ib  # the friction rule's parameters are part of the identity
    # an unpickled copy (a worker process's) has the identity of the original: equal, not the same objects
    assert _aot.split(pickle.loads(pickle.dumps(a)))[2] == ia
    assert ia == ih and base == _aot.key("plan", (lh, np.zeros(3)), ("newton", ih))  # data is not
    assert not all(np.array_equal(x, y) for x, y in zip(la, lh))


def test_memo_compiles_once_per_key(monkeypatch):
    monkeypatch.setattr(_aot, "_FOLDER", [None])
    made = []

    def make():
        made.append(1)
        return lambda x, y: {"s": jnp.sum(x) * y, "d": jnp.diff(x)}

    x = np.arange(4.0)
    first = _aot.compiled("test-sum", make, (x, np.float64(2.0)), ("s", "d"), ("memo",))
    again = _aot.compiled("test-sum", make, (x, np.float64(2.0)), ("s", "d"), ("memo",))
    out = again(x + 1.0, np.float64(3.0))
    assert first is again and len(made) == 1
    assert float(out["s"]) == pytest.approx(3.0 * np.sum(x + 1.0)) and np.all(np.asarray(out["d"]) == 1.0)
    _aot.compiled("test-sum", make, (np.arange(5.0), np.float64(2.0)), ("s", "d"), ("memo",))
    assert len(made) == 2  # another shape is another executable


def test_compile_options_key_the_executable_and_an_unknown_one_falls_back(monkeypatch):
    """The compile options are part of the key (an executable is never served under other
    options), and a jaxlib without an option compiles with XLA's defaults instead of failing."""
    monkeypatch.setattr(_aot, "_FOLDER", [None])
    x = np.linspace(0.0, 1.0, 5)
    fast = _aot.key("test-opts", (x,), (), _aot._options(True))
    assert fast != _aot.key("test-opts", (x,), (), _aot._options(False))
    monkeypatch.setattr(_aot, "CPU_OPTIONS", {"xla_cpu_no_such_option_in_any_jaxlib": True})

    def make():
        return lambda x: {"y": jnp.sin(x) * jnp.exp(x)}

    out = _aot.compiled("test-opts", make, (x,), ("y",))(x)
    np.testing.assert_allclose(np.asarray(out["y"]), np.sin(x) * np.exp(x), rtol=1e-15)


def test_source_hash_covers_every_module_of_the_package():
    """An edit anywhere in slidejax (the friction, say) must change every key, not only an edit
    of `_compiled/`: the hash is over all of the package's source files."""
    import hashlib
    from pathlib import Path

    root = Path(sj.__file__).parent
    files = sorted(root.rglob("*.py"))
    assert root / "_friction" / "_centred.py" in files
    h = hashlib.sha256()
    for path in files:
        h.update(path.relative_to(root).as_posix().encode() + b"\0" + path.read_bytes())
    assert _aot.source_hash() == h.hexdigest()
