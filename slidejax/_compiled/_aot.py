"""Compiled executables kept on disk, so that a warm `slidejax plan` / `simulate` neither
traces nor compiles.

JAX's persistent compilation cache skips XLA's compilation but not the tracing in front of
it, and tracing diffrax + optimistix is most of a CLI run (about 4 s of 6). Here the whole
function is compiled ahead of time (`jit(...).lower(...).compile()`) and the executable
itself is serialised (`jax.experimental.serialize_executable`); a later run loads it and
calls it directly.

The file is keyed by everything that shapes the executable: the function's name and
settings, the tree structure of its arguments including the body's static fields (friction
strategy and its parameters), their shapes and dtypes, the versions of slidejax (a hash of
its source files), jax and jaxlib, and the machine (platform, CPU). A key that does not
match is never loaded. Executables with host callbacks or unknown custom calls are not
written: they cannot be loaded in another process. equinox's runtime checks compile to host
callbacks unless they give NaN, which is why the package face sets `EQX_ON_ERROR=nan` unless
the user chose a mode; with checks that raise, executables are compiled in each process.

By default the files are kept in the `aot` folder of the user's cache (`_cache.folder`:
`$SLIDEJAX_CACHE_DIR`, `$XDG_CACHE_HOME/slidejax` or `~/.cache/slidejax`), found at the first
compilation, never at import; `use_folder` chooses another or none. A file is loaded (it is
a pickle) only when `_cache` trusts it and its folder, and written through `_cache` too.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import hashlib
import os
import platform
import re
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import cast

import equinox as eqx
import jax
import numpy as np

import slidejax._compiled._cache as _cache

# Custom calls a fresh process can run once `_prepare_load` has registered them.
_LOADABLE_CALLS = re.compile(r"lapack_\w+")
# The first byte of a file: whether its executable calls LAPACK. Registering LAPACK imports
# SciPy (0.7 s), which a file without it skips (slidejax's own solves are `_linalg`'s).
_USES_LAPACK, _NO_LAPACK = b"L", b"-"
# Fast compilation (`compiled(..., fast_compile=True)`): XLA's classic CPU fusion emitters
# compile faster for slightly slower code (measured in the docs' design notes). Empty: XLA's defaults.
CPU_OPTIONS = {"xla_cpu_use_fusion_emitters": False}
DEFAULT = object()  # `use_folder`'s default: the user's cache, as the environment says
_FOLDER: list = [DEFAULT]  # where executables are kept (`use_folder`)
_MEMO: dict = {}  # key -> executable, for repeated calls in one process
_LOCKS: dict = {}  # key -> lock: two threads asking for one executable compile it once
_GUARD = threading.Lock()
# key -> seconds spent tracing, lowering and compiling it in this process (or loading it)
TIMINGS: dict = {}


def use_folder(folder=DEFAULT) -> None:
    """Keep compiled executables in `folder`: a path, None for this process's memory only,
    or `DEFAULT` (what `use_folder()` restores): the `aot` folder of the user's cache,
    looked up in the environment at each compilation (`_cache.folder`)."""
    if folder is None or folder is DEFAULT:
        _FOLDER[0] = folder
    else:  # a path (the sentinel's `object` default leaves pyright the type to be told)
        _FOLDER[0] = Path(cast("str | os.PathLike[str]", folder))


def folder() -> Path | None:
    """The folder where executables are kept now (None: only in memory); not created here."""
    if _FOLDER[0] is DEFAULT:
        root = _cache.folder()
        return None if root is None else root / "aot"
    return _FOLDER[0]


def split(body):
    """(array leaves as numpy, rebuild(leaves) -> body, identity of the body: `describe`).

    The static part (friction strategy, Python scalars) is baked into a compiled function,
    so its identity goes into the executable's key.
    """
    dyn, static = eqx.partition(body, eqx.is_array)
    leaves, tree = jax.tree.flatten(dyn)

    def rebuild(new_leaves):
        return eqx.combine(jax.tree.unflatten(tree, new_leaves), static)

    return [np.asarray(x) for x in leaves], rebuild, describe(body)


def describe(x) -> str:
    """A description of `x` (a body) that is the same for equal copies: its arrays by shape
    and dtype, everything else by value.

    equinox's repr leaves out a field only when it *is* the default object, so an unpickled
    copy of `CentredRule()` (a Dask or process worker's) would print its fields and miss the
    executables its host keeps. Here every field of a dataclass (equinox Module) is written
    out, static fields included. Functions keep their repr, address included: two closures
    of one name must never share an executable.
    """
    if isinstance(x, (jax.Array, np.ndarray)):
        return f"array{np.shape(x)}:{x.dtype}"
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        fields = ", ".join(f"{f.name}={describe(getattr(x, f.name, None))}" for f in dataclasses.fields(x))
        return f"{type(x).__module__}.{type(x).__qualname__}({fields})"
    if isinstance(x, (tuple, list)):
        return f"{type(x).__name__}({', '.join(describe(v) for v in x)})"
    if isinstance(x, dict):
        return f"dict({', '.join(f'{k!r}: {describe(v)}' for k, v in x.items())})"
    return repr(x)


@functools.cache
def source_hash() -> str:
    """A hash of slidejax's source files: any edit of the package makes new keys."""
    root = Path(__file__).parent.parent  # the package, not only this sub-package
    h = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        h.update(path.relative_to(root).as_posix().encode() + b"\0" + path.read_bytes())
    return h.hexdigest()


@functools.cache
def _machine() -> str:
    device = jax.devices()[0]
    flags = ""
    if device.platform == "cpu":
        try:
            text = Path("/proc/cpuinfo").read_text()
            flags = next((line for line in text.splitlines() if line.startswith("flags")), "")
        except OSError:
            flags = platform.processor()
    kind = f"{device.platform} {device.client.platform_version} {device.device_kind}"
    return f"{platform.machine()} {kind} {flags}"


def key(name: str, args, settings, options=None) -> str:
    """The file key of function `name` for example `args`, hashable `settings` and XLA
    compile `options` (a dict, None for none)."""
    import jaxlib.version

    leaves, tree = jax.tree.flatten(args)
    shapes = [(np.shape(x), str(np.asarray(x).dtype)) for x in leaves]
    versions = (jax.__version__, jaxlib.version.__version__)
    parts = (name, repr(settings), str(tree), shapes, *versions, source_hash())
    # equinox's error mode decides whether runtime checks raise or give NaN: part of the code
    parts += (repr(sorted((options or {}).items())), check_mode())
    h = hashlib.sha256(repr(parts).encode() + b"\0" + _machine().encode())
    return f"{name}-{h.hexdigest()[:40]}"


def check_mode() -> str:
    """The mode equinox's runtime checks are traced in (its `EQX_ON_ERROR`, see the package face)."""
    return os.environ.get("EQX_ON_ERROR", "raise")


def _options(fast_compile: bool) -> dict:
    """The XLA compile options of an executable: `CPU_OPTIONS` for fast compilation on CPU."""
    return dict(CPU_OPTIONS) if fast_compile and jax.devices()[0].platform == "cpu" else {}


def _compile(lowered, options: dict):
    """`lowered.compile()` with `options` (skipped by a jaxlib that lacks them)."""
    if not options:
        return lowered.compile()
    try:
        return lowered.compile(compiler_options=options)
    except jax.errors.JaxRuntimeError as err:
        if "compile option" not in str(err):
            raise
        return lowered.compile()


def _prepare_load() -> bool:
    """Register the LAPACK kernels a loaded executable may call (tracing a linear solve does
    this as a side effect, which a loaded executable skips). False if this jax has no hook."""
    try:
        from jax._src.lax import linalg

        linalg.initialize_lapack()
        return True
    except (ImportError, AttributeError):
        return False


def _checked(loaded, path: Path, fresh, name_key: str):
    """`loaded`, falling back to a fresh compilation (and dropping the file) if its first
    call fails: a file from elsewhere must never cost the run."""

    def run(*args):
        if _MEMO.get(name_key) is not run:
            return _MEMO[name_key](*args)
        try:
            return jax.block_until_ready(loaded(*args))
        except jax.errors.JaxRuntimeError:
            with contextlib.suppress(OSError):
                path.unlink(missing_ok=True)
            _MEMO[name_key] = fresh()[1]
            return _MEMO[name_key](*args)

    return run


def _custom_calls(lowered) -> set[str]:
    return set(re.findall(r"stablehlo\.custom_call @([\w.]+)", lowered.as_text()))


def _serialisable(calls: set[str]) -> bool:
    return all(_LOADABLE_CALLS.fullmatch(c) for c in calls)


def compiled(
    name: str, make: Callable, args: tuple, out_keys: tuple, settings=(), fast_compile: bool = True
) -> Callable:
    """`fn` compiled for `args`, loaded from the folder (`folder`) when compiled there before.

    **Arguments:**
    - `name`, `settings`: what the function is and the hashable options baked into it.
    - `make() -> fn`, called only when `fn` must be compiled; `fn(*args) -> dict`: a
      function of arrays (lists of arrays allowed) returning a dict with the keys `out_keys`.
    - `args`: example arguments (numpy arrays), with the shapes and dtypes of later calls.
    - `fast_compile`: compile with `CPU_OPTIONS` (on CPU), for code whose compilation
      outweighs its run time; False for hot code that they slow down (forward-mode Jacobians).

    **Returns:** a callable taking arguments like `args` and returning the dict.
    """

    options = _options(fast_compile)
    name_key = key(name, args, settings, options)
    if name_key in _MEMO:
        return _MEMO[name_key]
    with _GUARD:
        lock = _LOCKS.setdefault(name_key, threading.Lock())
    with lock:
        if name_key not in _MEMO:
            _MEMO[name_key] = _load_or_compile(name_key, make, args, out_keys, options)
    return _MEMO[name_key]


def _load_or_compile(name_key, make, args, out_keys, options):
    """The executable of `compiled`: loaded from the folder, else compiled (and written)."""
    from jax.experimental import serialize_executable as se

    in_tree = jax.tree.structure((args, {}))
    out_tree = jax.tree.structure({k: 0 for k in out_keys})
    where = folder()
    path = None if where is None else where / f"{name_key}{_cache.SUFFIX}"

    def fresh():
        t0 = time.perf_counter()
        traced = jax.jit(make()).trace(*args)
        t1 = time.perf_counter()
        lowered = traced.lower()
        t2 = time.perf_counter()
        executable = _compile(lowered, options)
        TIMINGS[name_key] = dict(trace_s=t1 - t0, lower_s=t2 - t1, compile_s=time.perf_counter() - t2)
        return lowered, executable

    # `read_trusted` vouches for the file before pickle sees it; None: missing or not trusted.
    t_load = time.perf_counter()
    blob = _cache.read_trusted(path) if path is not None else None
    # its first byte says whether it calls LAPACK, whose kernels must be registered first
    if blob is not None and blob[:1] == _USES_LAPACK and not _prepare_load():
        blob = None
    if blob is not None:
        assert path is not None  # `blob` was read from it
        try:
            loaded = se.deserialize_and_load(blob[1:], in_tree, out_tree)
        except Exception:  # a foreign file (another jaxlib) costs a compilation, never the run
            loaded = None
        if loaded is not None:
            TIMINGS[name_key] = dict(load_s=time.perf_counter() - t_load)
            _MEMO[name_key] = _checked(loaded, path, fresh, name_key)
            return _MEMO[name_key]
        with contextlib.suppress(OSError):
            path.unlink(missing_ok=True)
    lowered, executable = fresh()
    _MEMO[name_key] = executable
    # An executable that jax's persistent cache handed back does not serialise completely.
    # a flag jax adds to its Config as a property at import, unknown to pyright
    cache_on = bool(jax.config.jax_compilation_cache_dir)  # pyright: ignore[reportAttributeAccessIssue]
    calls = _custom_calls(lowered)
    lapack = any(c.startswith("lapack_") for c in calls)
    if path is not None and not cache_on and _serialisable(calls) and (not lapack or _prepare_load()):
        try:
            blob, _, _ = se.serialize(executable)
        except (ValueError, NotImplementedError):
            return executable  # not serialisable here: the next run compiles it again
        flag = _USES_LAPACK if lapack else _NO_LAPACK
        _cache.write_atomic(path, flag + blob)  # an unwritable cache only costs the next run a compilation
    return executable
