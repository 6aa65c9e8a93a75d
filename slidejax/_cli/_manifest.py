"""The record of a parts folder: which parts are finished, with their SHA-256, in time linear
in the number of parts.

`manifest.json` (replaced atomically) holds the inputs' fingerprint, the number of goals and
the parts known when it was last written; `journal.jsonl` beside it gets one line per part
written since, appended and synced after the part file itself is in place, so the record
never names a part before the part is whole. A torn last line (a kill in the middle of an
append) is ignored: its part is then unlisted, and a resume checks such a part row by row
(`ResultWriter`). A resume folds the journal into the manifest (`compact`): the manifest
first, then the journal emptied, so a kill between the two only repeats lines.

Version 2 manifests (every part in `manifest.json`, no journal) load as they are.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from ._atomic import atomic_write_text

VERSION = 3
MANIFEST, JOURNAL = "manifest.json", "journal.jsonl"


class PartsRecord:
    """The manifest and journal of the parts folder `folder`."""

    def __init__(self, folder: Path):
        self.folder = folder
        self._journal = None  # the journal, open for appends

    @property
    def manifest(self) -> Path:
        return self.folder / MANIFEST

    @property
    def journal(self) -> Path:
        return self.folder / JOURNAL

    def write_manifest(self, fingerprint: str, n_goals: int, done: dict, folder: Path | None = None):
        """Replace the manifest (in `folder`, default the parts folder) with `done`'s parts."""
        parts = [{"start": a, "stop": b, "sha256": h} for (a, b), h in sorted(done.items())]
        info = {"version": VERSION, "fingerprint": fingerprint, "n_goals": n_goals, "parts": parts}
        atomic_write_text((folder or self.folder) / MANIFEST, json.dumps(info, indent=1))

    def load(self) -> tuple[dict, dict[tuple[int, int], str]]:
        """(the manifest's header, {(start, stop): sha256} of the manifest and the journal).
        Raises ValueError, OSError, KeyError or TypeError for an unreadable manifest."""
        info = json.loads(self.manifest.read_text())
        listed = {(int(p["start"]), int(p["stop"])): str(p["sha256"]) for p in info["parts"]}
        try:
            lines = self.journal.read_text().splitlines()
        except FileNotFoundError:
            lines = []
        for line in lines:
            try:
                p = json.loads(line)
                listed[(int(p["start"]), int(p["stop"]))] = str(p["sha256"])
            except (ValueError, KeyError, TypeError):
                continue  # a torn append: that part is checked row by row instead
        return info, listed

    def append(self, start: int, stop: int, digest: str):
        """Record a finished part: one line, synced (constant time, whatever the parts so far)."""
        if self._journal is None:
            self._journal = open(self.journal, "a")
        self._journal.write(json.dumps({"start": start, "stop": stop, "sha256": digest}) + "\n")
        self._journal.flush()
        os.fsync(self._journal.fileno())

    def compact(self, fingerprint: str, n_goals: int, done: dict):
        """Fold the journal into the manifest: the manifest with `done`, then an empty journal."""
        self.close()
        self.write_manifest(fingerprint, n_goals, done)
        self.journal.unlink(missing_ok=True)

    def close(self):
        if self._journal is not None:
            self._journal.close()
            self._journal = None
