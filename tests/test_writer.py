"""The crash-safe, self-checking result writer (slidejax._cli._writer); no solving here."""

import hashlib
import json

import numpy as np
import pytest

import slidejax as sj
from slidejax._cli import _writer


class FakePlan:
    """The fields of a batched Plan that the writer reads, as numpy arrays."""

    def __init__(self, n, offset=0):
        i = np.arange(n) + offset
        self.velocity = np.stack([i * 1.0, i * 0.5, -i / 3.0], axis=1)
        self.stop_time = i * 0.1
        self.converged = i % 2 == 0
        self.iterations = i % 5
        self.ode_solves = 3 * i
        self.residual = i * 1e-9
        self.status = np.where(i % 2 == 0, int(sj.PlanStatus.CONVERGED), int(sj.PlanStatus.SINGULAR))


def goals_for(n, seed=0):
    return np.random.default_rng(seed).normal(size=(n, 3))


def test_result_writer_round_trip_and_resume(tmp_path):
    """Rows written chunk by chunk, out of order and across a 'crash', come back exactly
    once, in input order, with floats round-tripping bit for bit."""
    n = 7
    goals, plan = goals_for(n), FakePlan(7)
    out = tmp_path / "plans.csv"
    writer = _writer.ResultWriter(out, goals, "key")
    rows = _writer.result_rows(goals, plan)
    writer.write(0, rows[0:3])
    assert writer.missing() == [(3, 7)]
    del writer  # "crash": no finish
    with pytest.raises(ValueError, match="--resume"):
        _writer.ResultWriter(out, goals, "key")
    with pytest.raises(ValueError, match="other inputs"):
        _writer.ResultWriter(out, goals, "other key", resume=True)
    writer = _writer.ResultWriter(out, goals, "key", resume=True)
    assert writer.resumed and writer.n_done == 3 and writer.missing() == [(3, 7)] and not writer.rejected
    with pytest.raises(ValueError, match="overlap"):
        writer.write(2, rows[2:4])
    writer.write(5, rows[5:7])
    # A part file that landed just before its manifest update still counts as done.
    writer._part_path(3, 5).write_text(_writer.csv_text(rows[3:5]))
    writer = _writer.ResultWriter(out, goals, "key", resume=True)
    assert writer.missing() == [] and not writer.rejected
    writer.finish()
    assert not writer.parts.exists()
    back = _writer.read_results(out)
    np.testing.assert_array_equal(np.stack([back["X"], back["Y"], back["theta"]], 1), goals)
    np.testing.assert_array_equal(np.stack([back["vx"], back["vy"], back["w"]], 1), plan.velocity)
    np.testing.assert_array_equal(back["residual"], plan.residual)
    np.testing.assert_array_equal(back["converged"], plan.converged)
    np.testing.assert_array_equal(back["ode_solves"], plan.ode_solves)
    assert list(back["status"][:2]) == ["CONVERGED", "SINGULAR"]
    assert out.read_text().splitlines()[0] == ",".join(_writer.RESULT_COLUMNS)


def test_manifest_holds_a_checksum_per_part(tmp_path):
    """Each write appends its part's range and checksum to the journal; a resume folds the
    journal into the manifest."""
    goals = goals_for(4)
    writer = _writer.ResultWriter(tmp_path / "p.csv", goals, "k")
    rows = _writer.result_rows(goals, FakePlan(4))
    for start in range(4):
        writer.write(start, rows[start : start + 1])
        lines = (writer.parts / "journal.jsonl").read_text().splitlines()
        listed = [(p["start"], p["stop"]) for p in map(json.loads, lines)]
        assert listed == [(i, i + 1) for i in range(start + 1)]
    _writer.ResultWriter(tmp_path / "p.csv", goals, "k", resume=True)
    info = json.loads(writer.manifest.read_text())
    assert info["version"] == 3 and not (writer.parts / "journal.jsonl").exists()
    assert [(p["start"], p["stop"]) for p in info["parts"]] == [(i, i + 1) for i in range(4)]
    for part in info["parts"]:
        data = writer._part_path(part["start"], part["stop"]).read_bytes()
        assert part["sha256"] == hashlib.sha256(data).hexdigest()
    assert not [p for p in writer.parts.iterdir() if p.name.endswith(".tmp")]  # no leftovers
    with pytest.raises(ValueError, match="does not exist"):
        _writer.ResultWriter(tmp_path / "nowhere" / "p.csv", goals, "k")


def damage(path, how):
    text = path.read_text()
    if how == "truncated":  # a lost write: the file ends in the middle of its last row
        path.write_text(text[: len(text) // 2])
    elif how == "garbled":  # one digit of a stop time changed: it parses, only the checksum sees it
        lines = text.splitlines()
        cells = lines[0].split(",")
        cells[6] = cells[6][:-1] + ("7" if cells[6][-1] != "7" else "3")
        path.write_text("\n".join([",".join(cells)] + lines[1:]) + "\n")
    elif how == "deleted":
        path.unlink()
    elif how == "empty":  # a full disk
        path.write_text("")


@pytest.mark.parametrize("how", ["truncated", "garbled", "deleted", "empty"])
def test_resume_replans_a_damaged_part(tmp_path, how):
    """A damaged part is found, reported, deleted and planned again; the finished CSV then
    holds every goal once, in order, with the rows of the good parts untouched."""
    n = 9
    goals, plan = goals_for(n, 1), FakePlan(n)
    rows = _writer.result_rows(goals, plan)
    out = tmp_path / "plans.csv"
    writer = _writer.ResultWriter(out, goals, "key")
    for start in (0, 3, 6):
        writer.write(start, rows[start : start + 3])
    damage(writer._part_path(3, 6), how)
    with pytest.raises(ValueError, match="--resume"):
        writer.finish()  # the final CSV is never written from a bad part
    assert not out.exists() and writer.parts.is_dir()
    writer = _writer.ResultWriter(out, goals, "key", resume=True)
    assert [name for name, _ in writer.rejected] == [writer._part_name(3, 6)]
    if how == "garbled":
        assert writer.rejected[0][1] == "checksum mismatch"
    assert writer.missing() == [(3, 6)] and writer.n_done == 6
    writer.write(3, rows[3:6])
    writer.finish()
    back = _writer.read_results(out)
    np.testing.assert_array_equal(np.stack([back["X"], back["Y"], back["theta"]], 1), goals)
    np.testing.assert_array_equal(back["stop_time"], plan.stop_time)
    assert len(out.read_text().splitlines()) == n + 1


def test_unlisted_part_must_parse_and_name_its_goals(tmp_path):
    """A part missing from the manifest has no checksum: it is reused only if every row
    parses and names the goal of its position."""
    goals = goals_for(4, 2)
    rows = _writer.result_rows(goals, FakePlan(4))
    writer = _writer.ResultWriter(tmp_path / "p.csv", goals, "key")
    writer._part_path(0, 2).write_text(_writer.csv_text(rows[2:4]))  # rows of other goals
    bad = [r[:-1] + ["MAYBE"] for r in rows[2:4]]
    writer._part_path(2, 4).write_text(_writer.csv_text(bad))  # unknown status
    writer = _writer.ResultWriter(tmp_path / "p.csv", goals, "key", resume=True)
    why = dict(writer.rejected)
    assert why[writer._part_name(0, 2)] == "rows name other goals"
    assert "unknown status 'MAYBE'" in why[writer._part_name(2, 4)]
    assert writer.missing() == [(0, 4)] and not list(writer.parts.glob("part_*"))


def test_read_results_names_the_bad_line(tmp_path):
    goals = goals_for(2)
    text = _writer.csv_text(_writer.result_rows(goals, FakePlan(2)), _writer.RESULT_COLUMNS)
    path = tmp_path / "r.csv"
    path.write_text(text.replace("true", "yes", 1))
    with pytest.raises(ValueError, match=r"line 2: converged must be true or false"):
        _writer.read_results(path)
