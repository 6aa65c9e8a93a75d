"""Where compiled code may be kept on disk, and whether a file there may be trusted.

A serialised executable is loaded through pickle, so a file of the cache is code that
slidejax runs. The cache is therefore private: its folders are created 0700 and its files
0600, and nothing is read from a folder or a file that another user owns or can write
(slidejax compiles instead and says why, once). A file is written to a temporary name and
renamed into place, with a header that carries its length and SHA-256, so that processes
sharing the folder never see a partial or damaged file: such a file reads as missing.

The folder (`folder`) is `$SLIDEJAX_CACHE_DIR`, else `$XDG_CACHE_HOME/slidejax`, else
`~/.cache/slidejax`; `SLIDEJAX_NO_CACHE=1` turns the cache off. Nothing is created before
something is written. After each write the folder's entries (`*.bin`) are kept under
`$SLIDEJAX_CACHE_MAX_MB` megabytes (default 2048), least recently used first out.

Trust of a folder: the folder itself (symbolic links resolved) must be a directory owned by
the current user and writable by no one else; each of its ancestors must be owned by the
user or root, and writable by no one else unless sticky (as /tmp is), since whoever can
rename an ancestor can swap the folder for their own.
"""

from __future__ import annotations

import errno
import hashlib
import os
import secrets
import stat
import struct
import sys
import time
import warnings
from pathlib import Path

SUFFIX = ".bin"  # the cache's entries; the size bound deletes nothing else
DEFAULT_MAX_MB = 2048
# magic, format version, payload length, SHA-256 of the payload
_HEADER = struct.Struct("<16sIQ32s")
_MAGIC = b"slidejax cache\0\0"
_FORMAT = 1
_TOUCH_AFTER_S = 3600.0  # a read marks an entry used at most hourly: LRU needs no finer clock
_STALE_TMP_S = 3600.0  # a temporary file this old belongs to a writer that died
_WARNED: set = set()  # paths already warned about in this process


def folder() -> Path | None:
    """The cache folder the environment asks for, None when `SLIDEJAX_NO_CACHE` is set (to
    anything but "" or "0"). Read afresh at each call; nothing is created."""
    if os.environ.get("SLIDEJAX_NO_CACHE", "") not in ("", "0"):
        return None
    explicit = os.environ.get("SLIDEJAX_CACHE_DIR", "")
    if explicit:
        return Path(explicit).expanduser().absolute()
    xdg = os.environ.get("XDG_CACHE_HOME", "")
    if os.path.isabs(xdg):  # the XDG spec: a relative value is invalid and ignored
        return Path(xdg) / "slidejax"
    try:
        return Path.home() / ".cache" / "slidejax"
    except RuntimeError:  # no home directory: no cache, never a failed run
        return None


def max_bytes() -> int:
    """The size bound of a cache folder: `$SLIDEJAX_CACHE_MAX_MB` megabytes, default 2048."""
    text = os.environ.get("SLIDEJAX_CACHE_MAX_MB", "")
    if not text:
        return DEFAULT_MAX_MB << 20
    try:
        mb = float(text)
    except ValueError:
        mb = -1.0
    if not mb >= 0:
        raise ValueError(f"SLIDEJAX_CACHE_MAX_MB must be a size in megabytes such as 2048, not {text!r}")
    return int(mb * (1 << 20))


def _warn_once(path, problem: str, fix: str) -> None:
    if str(path) in _WARNED:
        return
    _WARNED.add(str(path))
    message = f"slidejax: not using compiled code in {path}: {problem} ({fix}); compiling instead"
    warnings.warn(message, RuntimeWarning, stacklevel=_outside_level())


def _outside_level() -> int:
    """The `stacklevel` of the first caller outside slidejax: the user's line, not ours."""
    package, frame, level = os.path.dirname(__file__) + os.sep, sys._getframe(2), 2  # _warn_once's caller
    while frame.f_back is not None and frame.f_code.co_filename.startswith(package):
        frame, level = frame.f_back, level + 1
    return level


def _make_private(path: Path) -> None:
    """Create `path` and its missing ancestors, each 0700 (the umask cannot open them up)."""
    missing = []
    while not path.exists() and path != path.parent:
        missing.append(path)
        path = path.parent
    for p in reversed(missing):
        try:
            os.mkdir(p, 0o700)
            os.chmod(p, 0o700)  # whatever the umask or a default ACL made of mkdir's mode
        except FileExistsError:
            pass  # another process made it; it is checked like any other folder


def _folder_problem(real: Path) -> tuple[str, str] | None:
    """(what is wrong, how to fix it) with the resolved folder `real`, None if trusted."""
    uid = os.geteuid()
    st = os.stat(real)
    if not stat.S_ISDIR(st.st_mode):
        return "it is not a folder", "set SLIDEJAX_CACHE_DIR to a folder of yours"
    if st.st_uid != uid:
        return f"it belongs to uid {st.st_uid}, not to you", "set SLIDEJAX_CACHE_DIR to a folder of yours"
    if st.st_mode & 0o022:
        return "the folder is writable by group or others", f"chmod 700 {real}"
    for parent in real.parents:
        st = os.stat(parent)
        if st.st_uid not in (0, uid):
            return f"its parent {parent} belongs to uid {st.st_uid}", "set SLIDEJAX_CACHE_DIR elsewhere"
        if st.st_mode & 0o022 and not st.st_mode & stat.S_ISVTX:
            return f"its parent {parent} is writable by group or others", f"chmod go-w {parent}"
    return None


def trusted_folder(path, create: bool = False) -> bool:
    """Whether compiled code may be kept in and loaded from folder `path`.

    **Arguments:**
    - `path`: the folder.
    - `create`: create it (and its missing ancestors) 0700 when missing.

    **Returns:** True for a folder owned by the user that no one else can write, nor swap
    (see the module's docstring). An untrusted folder is reported once per process by a
    `RuntimeWarning` that says how to fix it; a missing or uncreatable one silently.
    """
    path = Path(path)
    try:
        if create:
            _make_private(path)
        real = path.resolve(strict=True)
        problem = _folder_problem(real)
    except (OSError, RuntimeError):  # missing, unreadable or a loop: nothing to use
        return False
    if problem is not None:
        _warn_once(path, *problem)
        return False
    return True


def _file_problem(st: os.stat_result) -> str | None:
    if not stat.S_ISREG(st.st_mode):
        return "the entry is not a regular file"
    if st.st_uid != os.geteuid():
        return f"the file belongs to uid {st.st_uid}, not to you"
    if st.st_mode & 0o022:
        return "the file is writable by group or others"
    return None


def _payload(head: bytes, payload: bytes) -> bytes | None:
    """`payload`, None unless the file's header `head` vouches for all of it."""
    if len(head) < _HEADER.size:
        return None
    magic, version, length, digest = _HEADER.unpack(head)
    if magic != _MAGIC or version != _FORMAT or length != len(payload):
        return None
    return payload if hashlib.sha256(payload).digest() == digest else None


def read_trusted(path) -> bytes | None:
    """The payload that `write_atomic` stored at `path`, or None: if it is missing, in an
    untrusted folder, not a regular file (a symbolic link is not followed), owned by another
    user, writable by group or others (warned once), or incomplete or damaged (silently).
    A successful read marks the entry as used for the size bound."""
    path = Path(path)
    if not trusted_folder(path.parent):
        return None
    flags = os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(path, flags)
    except OSError as err:
        if err.errno == errno.ELOOP:
            _warn_once(path, "the entry is a symbolic link", f"rm {path}")
        return None
    with os.fdopen(fd, "rb") as f:
        st = os.fstat(fd)
        problem = _file_problem(st)
        if problem is not None:
            _warn_once(path, problem, f"rm {path}")
            return None
        try:
            payload = _payload(f.read(_HEADER.size), f.read())
        except OSError:
            return None
        if payload is not None and time.time() - st.st_mtime > _TOUCH_AFTER_S:
            try:
                os.utime(fd if os.utime in os.supports_fd else path)
            except OSError:
                pass  # an entry that cannot be marked is only evicted sooner
    return payload


def write_atomic(path, payload: bytes) -> bool:
    """Store `payload` at `path` (0600, in a folder created 0700), all at once for readers.

    Two processes writing the same entry end with one of the two complete files. Then keeps
    the folder under `max_bytes`. Errors are swallowed: an unwritable cache costs a later
    process a compilation, never this run.

    **Returns:** whether the file was written.
    """
    path = Path(path)
    if not trusted_folder(path.parent, create=True):
        return False
    header = _HEADER.pack(_MAGIC, _FORMAT, len(payload), hashlib.sha256(payload).digest())
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    flags = os.O_CREAT | os.O_EXCL | os.O_WRONLY | os.O_NOFOLLOW | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(tmp, flags, 0o600)
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(header)
                f.write(payload)
                f.flush()
                os.fsync(f.fileno())  # the data before the name, or a crash could leave a torn file
            os.replace(tmp, path)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
    except OSError:
        return False
    _bound(path.parent, keep=path)
    return True


def _bound(where: Path, keep: Path) -> None:
    """Delete the least recently used entries of `where` (never `keep`) once they exceed
    `max_bytes`, down to 80 % of it, and temporary files that dead writers left."""
    limit, now = max_bytes(), time.time()
    entries, total = [], 0
    try:
        with os.scandir(where) as it:
            for e in it:
                st = e.stat(follow_symlinks=False)
                if not stat.S_ISREG(st.st_mode):
                    continue
                if e.name.startswith(".") and e.name.endswith(".tmp"):
                    if now - st.st_mtime > _STALE_TMP_S:
                        _unlink(e.path)
                elif e.name.endswith(SUFFIX):
                    entries.append((st.st_mtime, st.st_size, e.path))
                    total += st.st_size
    except OSError:
        return
    if total <= limit:
        return
    for _, size, name in sorted(entries):
        if total <= 0.8 * limit:
            break
        if name != str(keep):
            _unlink(name)
            total -= size


def _unlink(name: str) -> None:
    try:
        os.unlink(name)
    except OSError:
        pass  # another process evicted it first
