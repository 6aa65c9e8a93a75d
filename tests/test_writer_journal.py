"""The parts folder's record (slidejax._cli._manifest): a journal line per part, folded into
the manifest on resume; a torn line, a part without its line, and version 2 manifests;
no solving here."""

import json

import numpy as np
import pytest
from test_writer import FakePlan, goals_for

from slidejax._cli import _writer


def rows_for(goals):
    return _writer.result_rows(goals, FakePlan(len(goals)))


def test_torn_line_and_unlisted_part_resume(tmp_path):
    """A kill in the middle of a journal append leaves a torn last line, and a kill between a
    part and its line leaves an unlisted part: the first is ignored, the second is checked
    row by row and kept; the finished CSV holds every goal once, in order."""
    goals = goals_for(9, 4)
    rows = rows_for(goals)
    out = tmp_path / "p.csv"
    writer = _writer.ResultWriter(out, goals, "key")
    writer.write(0, rows[0:3])
    writer.write(3, rows[3:6])
    writer._part_path(6, 9).write_text(_writer.csv_text(rows[6:9]))  # its line never written
    with open(writer.parts / "journal.jsonl", "a") as f:
        f.write('{"start": 6, "stop": 9, "sha')  # torn
    writer = _writer.ResultWriter(out, goals, "key", resume=True)
    assert writer.missing() == [] and not writer.rejected
    back = _writer.read_results(writer.finish())
    np.testing.assert_array_equal(np.stack([back["X"], back["Y"], back["theta"]], 1), goals)
    np.testing.assert_array_equal(back["stop_time"], FakePlan(9).stop_time)


def test_version_2_manifest_and_repeated_lines_load(tmp_path):
    """A parts folder written before the journal (every part in manifest.json, version 2)
    resumes as it is; lines that repeat the manifest's parts (a kill between the manifest's
    rewrite and the journal's removal) change nothing; a checksum in either is checked."""
    goals = goals_for(6, 5)
    rows = rows_for(goals)
    out = tmp_path / "p.csv"
    writer = _writer.ResultWriter(out, goals, "key")
    for start in (0, 2, 4):
        writer.write(start, rows[start : start + 2])
    journal = writer.parts / "journal.jsonl"
    parts = [json.loads(line) for line in journal.read_text().splitlines()]
    info = {"version": 2, "fingerprint": "key", "n_goals": 6, "parts": parts}
    writer.manifest.write_text(json.dumps(info, indent=1))
    journal.unlink()
    writer = _writer.ResultWriter(out, goals, "key", resume=True)
    assert writer.missing() == [] and not writer.rejected
    assert json.loads(writer.manifest.read_text())["version"] == 3
    bad = dict(parts[1], sha256="0" * 64)  # a repeated line whose checksum disagrees
    journal.write_text("".join(json.dumps(p) + "\n" for p in [parts[0], bad]))
    writer = _writer.ResultWriter(out, goals, "key", resume=True)
    assert writer.rejected == [(writer._part_name(2, 4), "checksum mismatch")]
    assert writer.missing() == [(2, 4)]


def test_a_write_costs_the_same_whatever_the_parts_before(tmp_path):
    """100 parts: the manifest is never rewritten while writing, the journal grows by one
    line a part, and overlaps are still refused across the overlap index's blocks."""
    n = 3000
    goals = goals_for(n, 6)
    rows = rows_for(goals)
    writer = _writer.ResultWriter(tmp_path / "p.csv", goals, "key")
    manifest = writer.manifest.read_bytes()
    sizes = []
    for start in range(0, 1000, 10):
        writer.write(start, rows[start : start + 10])
        sizes.append((writer.parts / "journal.jsonl").stat().st_size)
    assert writer.manifest.read_bytes() == manifest
    steps = np.diff(sizes)
    assert steps.min() >= 40 and steps.max() <= steps.min() + 8  # one line of the same length a part
    writer = _writer.ResultWriter(tmp_path / "q.csv", goals, "key")
    writer.write(1500, rows[1500:2600])  # spans the index's blocks 1 and 2
    for a, b in ((1020, 1501), (2599, 2700), (1000, 3000), (1600, 1700)):
        with pytest.raises(ValueError, match="overlap"):
            writer.write(a, rows[a:b])
    writer.write(1000, rows[1000:1500])
    writer.write(2600, rows[2600:3000])
    assert writer.missing() == [(0, 1000)]
