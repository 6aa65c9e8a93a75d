"""The on-disk cache of compiled code (`_compiled._cache`, and its use by `_compiled._aot`): where
it lives, that it is private, that nothing untrusted or damaged is loaded, that concurrent
writers leave one valid file, and its size bound. The keys themselves are tested in
tests/test_aot.py, a warm CLI run in tests/test_cli.py::test_warm_plan_loads_the_compiled_planner.
"""

import os
import stat
import subprocess
import sys
import time
import warnings

import jax
import numpy as np
import pytest
from jax._src import compilation_cache

from slidejax._compiled import _aot, _cache
from slidejax.cli import configure_cache

X = np.arange(3.0)


@pytest.fixture(autouse=True)
def user_process(monkeypatch, tmp_path):
    """A process as a user meets it: the default folder, in a home of its own, nothing
    memoised or warned about yet, and no JAX persistent cache (conftest's stops `_aot` writing)."""
    for name in ("SLIDEJAX_NO_CACHE", "SLIDEJAX_CACHE_DIR", "XDG_CACHE_HOME", "SLIDEJAX_CACHE_MAX_MB"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    monkeypatch.setattr(_aot, "_MEMO", {})
    monkeypatch.setattr(_aot, "_FOLDER", [_aot.DEFAULT])
    monkeypatch.setattr(_cache, "_WARNED", set())
    saved = jax.config.jax_compilation_cache_dir
    jax.config.update("jax_compilation_cache_dir", None)
    compilation_cache.reset_cache()
    yield
    jax.config.update("jax_compilation_cache_dir", saved)
    compilation_cache.reset_cache()


def double(made: list):
    """`x -> 2 x` through `_aot.compiled` in a fresh process (the memo emptied); `made` counts
    compilations, so that a call that leaves it unchanged loaded the file."""
    _aot._MEMO.clear()

    def make():
        made.append(1)
        return lambda x: {"y": x * 2}

    out = _aot.compiled("test-cache", make, (X,), ("y",))(X + 1.0)
    np.testing.assert_array_equal(np.asarray(out["y"]), 2 * (X + 1.0))


def entry(folder):
    (path,) = (folder / "aot").glob("test-cache-*.bin")
    return path


def slidejax_warnings(record):
    return [str(w.message) for w in record if str(w.message).startswith("slidejax:")]


def test_default_folder_follows_the_environment(monkeypatch, tmp_path):
    home = tmp_path / "home"
    assert _cache.folder() == home / ".cache" / "slidejax"
    assert _aot.folder() == home / ".cache" / "slidejax" / "aot"
    monkeypatch.setenv("XDG_CACHE_HOME", "relative/cache")  # invalid for the XDG spec: ignored
    assert _cache.folder() == home / ".cache" / "slidejax"
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert _cache.folder() == tmp_path / "xdg" / "slidejax"
    monkeypatch.setenv("SLIDEJAX_CACHE_DIR", str(tmp_path / "mine"))
    assert _aot.folder() == tmp_path / "mine" / "aot"
    monkeypatch.setenv("SLIDEJAX_NO_CACHE", "0")
    assert _cache.folder() == tmp_path / "mine"
    monkeypatch.setenv("SLIDEJAX_NO_CACHE", "1")
    assert _cache.folder() is None and _aot.folder() is None
    _aot.use_folder(tmp_path / "chosen")
    assert _aot.folder() == tmp_path / "chosen"
    _aot.use_folder(None)
    assert _aot.folder() is None
    monkeypatch.delenv("SLIDEJAX_NO_CACHE")
    _aot.use_folder()  # back to the default
    assert _aot.folder() == tmp_path / "mine" / "aot"
    assert sorted(os.listdir(tmp_path)) == []  # looking the folder up creates nothing


def test_no_cache_writes_nothing(monkeypatch, tmp_path):
    monkeypatch.setenv("SLIDEJAX_NO_CACHE", "1")
    made = []
    double(made)
    double(made)
    assert len(made) == 2 and not (tmp_path / "home").exists()


def test_import_writes_nothing(tmp_path):
    env = {k: v for k, v in os.environ.items() if not k.startswith(("SLIDEJAX_", "XDG_"))}
    env["HOME"] = str(tmp_path / "home")
    code = "import slidejax, slidejax.cli, slidejax._compiled._aot; print(slidejax._compiled._aot.folder())"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == str(tmp_path / "home" / ".cache" / "slidejax" / "aot")
    assert not (tmp_path / "home").exists()


def test_folders_are_created_private_files_too_and_a_new_process_loads(monkeypatch, tmp_path):
    monkeypatch.setenv("SLIDEJAX_CACHE_DIR", str(tmp_path / "a" / "b"))
    made, umask = [], os.umask(0)  # an open umask must not open the cache up
    try:
        double(made)
    finally:
        os.umask(umask)
    for folder in (tmp_path / "a", tmp_path / "a" / "b", tmp_path / "a" / "b" / "aot"):
        assert stat.S_IMODE(folder.stat().st_mode) == 0o700, folder
    path = entry(tmp_path / "a" / "b")
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert sorted(p.name for p in path.parent.iterdir()) == [path.name]  # no temporary file left
    double(made)
    assert len(made) == 1  # loaded


@pytest.mark.parametrize("where", ["folder", "parent"])
def test_a_file_in_a_folder_others_can_write_is_not_loaded(where, monkeypatch, tmp_path):
    """A valid entry planted in a group-writable folder (or one whose parent others can
    write, so they could swap the folder) is not loaded, nor written; said once, not twice."""
    root = tmp_path / "shared" / "cache"
    monkeypatch.setenv("SLIDEJAX_CACHE_DIR", str(root))
    made = []
    double(made)
    path = entry(root)
    before = path.stat().st_mtime_ns
    opened = {"folder": (root / "aot", 0o770), "parent": (tmp_path / "shared", 0o777)}[where]
    os.chmod(*opened)
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        double(made)
        double(made)
    assert len(made) == 3  # compiled each time
    (message,) = slidejax_warnings(record)
    assert "writable by group or others" in message and "compiling instead" in message
    assert ("chmod 700" if where == "folder" else "chmod go-w") in message
    assert path.stat().st_mtime_ns == before  # nothing written there either


def test_a_sticky_parent_is_trusted_as_tmp_is(monkeypatch, tmp_path):
    os.chmod(tmp_path, 0o1777)
    monkeypatch.setenv("SLIDEJAX_CACHE_DIR", str(tmp_path / "cache"))
    made = []
    double(made)
    double(made)
    assert len(made) == 1


def test_a_folder_of_another_user_is_not_used(monkeypatch, tmp_path):
    monkeypatch.setenv("SLIDEJAX_CACHE_DIR", str(tmp_path / "cache"))
    made = []
    double(made)
    uid = os.geteuid()
    monkeypatch.setattr(os, "geteuid", lambda: uid + 12345)  # the same files, seen by another user
    with pytest.warns(RuntimeWarning, match=f"belongs to uid {uid}, not to you"):
        double(made)
    assert len(made) == 2


def plant(path, how: str):
    """Make the valid entry `path` untrusted in the way `how`."""
    if how == "group-writable":
        os.chmod(path, 0o660)
    elif how == "another user's":
        if os.geteuid() != 0:
            pytest.skip("giving a file to another user needs root")
        os.chown(path, 12345, -1)
    else:  # a symbolic link to a valid entry elsewhere
        target = path.with_name("elsewhere")
        os.replace(path, target)
        os.symlink(target, path)


@pytest.mark.parametrize(
    "how, says",
    [
        ("group-writable", "the file is writable by group or others"),
        ("another user's", "the file belongs to uid 12345"),
        ("symlink", "the entry is a symbolic link"),
    ],
)
def test_an_untrusted_file_is_not_loaded_and_is_replaced(how, says, monkeypatch, tmp_path):
    monkeypatch.setenv("SLIDEJAX_CACHE_DIR", str(tmp_path / "cache"))
    made = []
    double(made)
    path = entry(tmp_path / "cache")
    good = path.read_bytes()
    plant(path, how)
    with pytest.warns(RuntimeWarning, match=says):
        double(made)
    assert len(made) == 2
    st = os.lstat(path)  # replaced by an entry of ours
    assert stat.S_ISREG(st.st_mode) and st.st_uid == os.geteuid() and stat.S_IMODE(st.st_mode) == 0o600
    if how == "symlink":
        assert path.with_name("elsewhere").read_bytes() == good  # the link's target untouched
    double(made)
    assert len(made) == 2  # and loaded the next time


@pytest.mark.parametrize("damage", ["truncated", "flipped", "old format"])
def test_a_damaged_file_is_compiled_again_and_replaced(damage, monkeypatch, tmp_path):
    monkeypatch.setenv("SLIDEJAX_CACHE_DIR", str(tmp_path / "cache"))
    made = []
    double(made)
    path = entry(tmp_path / "cache")
    data = bytearray(path.read_bytes())
    if damage == "truncated":  # a writer killed mid-file by a copy that bypassed the rename
        data = data[: len(data) // 2]
    elif damage == "flipped":
        data[-10] ^= 0xFF
    else:  # the bare payload, as slidejax wrote it before the header
        data = data[_cache._HEADER.size :]
    path.write_bytes(bytes(data))
    assert _cache.read_trusted(path) is None
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        double(made)
    assert len(made) == 2 and not slidejax_warnings(record)  # damage is silent
    assert _cache.read_trusted(path) is not None
    double(made)
    assert len(made) == 2


@pytest.mark.parametrize("change", ["slidejax source", "jax version", "machine"])
def test_an_entry_of_another_version_or_machine_is_never_loaded(change, monkeypatch, tmp_path):
    monkeypatch.setenv("SLIDEJAX_CACHE_DIR", str(tmp_path / "cache"))
    made = []
    double(made)
    if change == "slidejax source":
        monkeypatch.setattr(_aot, "source_hash", lambda: "an edited package")
    elif change == "jax version":
        monkeypatch.setattr(jax, "__version__", "0.0.1")
    else:
        monkeypatch.setattr(_aot, "_machine", lambda: "another CPU")
    double(made)
    assert len(made) == 2 and len(list((tmp_path / "cache" / "aot").glob("test-cache-*.bin"))) == 2


WRITER = """
import importlib.util, sys
spec = importlib.util.spec_from_file_location("cache", sys.argv[1])
cache = importlib.util.module_from_spec(spec)
spec.loader.exec_module(cache)
payload = bytes([int(sys.argv[3])]) * (1 << 20)
for _ in range(20):
    assert cache.write_atomic(sys.argv[2], payload)
"""


def test_concurrent_writers_leave_one_valid_file_and_readers_never_see_a_partial_one(tmp_path):
    path = tmp_path / "cache" / "entry.bin"
    argv = [sys.executable, "-c", WRITER, _cache.__file__, str(path)]
    writers = [subprocess.Popen(argv + [str(i)]) for i in (1, 2, 3)]
    seen = set()
    while any(w.poll() is None for w in writers):
        payload = _cache.read_trusted(path)
        if payload is not None:
            assert payload in {bytes([i]) * (1 << 20) for i in (1, 2, 3)}
            seen.add(payload[0])
    assert all(w.wait() == 0 for w in writers)
    assert _cache.read_trusted(path) in {bytes([i]) * (1 << 20) for i in (1, 2, 3)}
    assert os.listdir(path.parent) == ["entry.bin"]  # no temporary file left behind
    assert seen  # the reader did read while they wrote


def test_the_size_bound_evicts_the_least_recently_used_entries(monkeypatch, tmp_path):
    folder, kb = tmp_path / "cache", 1 << 10
    now = time.time()
    for i, name in enumerate("abc"):
        assert _cache.write_atomic(folder / f"{name}.bin", bytes(300 * kb))
        os.utime(folder / f"{name}.bin", (now - 3600 * (4 - i),) * 2)  # a, b, c: 4, 3, 2 hours old
    (folder / "notes.txt").write_bytes(bytes(2048 * kb))  # not an entry: never deleted
    (folder / ".d.bin.1.ab.tmp").write_bytes(b"a writer at work")
    (folder / ".d.bin.2.cd.tmp").write_bytes(b"a writer that died")
    os.utime(folder / ".d.bin.2.cd.tmp", (now - 7200,) * 2)
    assert _cache.read_trusted(folder / "a.bin") is not None  # a is used: now the newest
    monkeypatch.setenv("SLIDEJAX_CACHE_MAX_MB", "1")
    assert _cache.write_atomic(folder / "d.bin", bytes(300 * kb))  # 1.2 MB > 1 MB: down to 0.8 MB
    assert sorted(os.listdir(folder)) == [".d.bin.1.ab.tmp", "a.bin", "d.bin", "notes.txt"]
    monkeypatch.setenv("SLIDEJAX_CACHE_MAX_MB", "lots")
    with pytest.raises(ValueError, match="SLIDEJAX_CACHE_MAX_MB must be a size in megabytes"):
        _cache.max_bytes()


@pytest.mark.parametrize("command", ["plan", "batch"])
def test_the_cli_uses_no_untrusted_cache(command, monkeypatch, tmp_path):
    """The CLI's executables (`plan`) and JAX's persistent cache (`batch`, which JAX loads
    executables from as well) are used only in a trusted folder."""
    monkeypatch.setenv("EQX_ON_ERROR", "nan")  # configure_cache leaves a user's choice alone
    root = tmp_path / "cache"
    monkeypatch.setenv("SLIDEJAX_CACHE_DIR", str(root))
    sub = root / ("aot" if command == "plan" else "jax")
    sub.mkdir(parents=True)
    os.chmod(sub, 0o777)
    with pytest.warns(RuntimeWarning, match="writable by group or others"):
        assert configure_cache(command, aot=command == "plan") is None
    assert _aot.folder() is None and jax.config.jax_compilation_cache_dir is None
    if command == "plan":
        os.chmod(sub, 0o700)
        assert configure_cache(command) == str(root) and _aot.folder() == sub
