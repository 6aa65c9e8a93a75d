"""Files written whole or not at all: a synced tmp file, then `os.replace`."""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path


def atomic_write_pieces(path: Path, pieces: Iterable[str]):
    """Write the strings `pieces` one after the other to `path` through a synced tmp file and
    `os.replace` (never half written, and never all in memory at once)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "w", newline="") as f:
            for piece in pieces:
                f.write(piece)
            f.flush()
            os.fsync(f.fileno())
    except BaseException:  # a piece that could not be made: no half file left behind
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, path)


def atomic_write_text(path: Path, text: str):
    """Write `text` to `path` through a synced tmp file and `os.replace` (never half written)."""
    atomic_write_pieces(path, [text])
