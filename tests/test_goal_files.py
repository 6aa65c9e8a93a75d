"""Goal files read range by range (slidejax._cli._goal_files) against reading them whole;
no solving here."""

import numpy as np
import pytest

from slidejax._cli import _goal_files, _writer


@pytest.fixture
def small_blocks(monkeypatch):
    monkeypatch.setattr(_goal_files, "BLOCK", 7)  # many blocks in a short file


def test_csv_ranges_equal_the_whole_file(tmp_path, small_blocks):
    """Columns in any order, blank lines, CRLF endings: every range (across the offsets'
    blocks), every shard K/P, and the streamed fingerprint equal the file read whole."""
    rng = np.random.default_rng(7)
    goals, starts = rng.normal(size=(50, 3)), rng.normal(size=(50, 3))
    lines = ["X0,X,Y0,theta,Y,theta0"]
    for i in range(50):
        if i % 9 == 0:
            lines.append("")
        row = (starts[i, 0], goals[i, 0], starts[i, 1], goals[i, 2], goals[i, 1], starts[i, 2])
        lines.append(",".join(repr(float(v)) for v in row))
    path = tmp_path / "g.csv"
    path.write_bytes("\r\n".join(lines).encode() + b"\r\n")
    source = _goal_files.open_goals(path)
    assert source.n == 50 and source.has_starts
    for a, b in [(0, 50), (3, 4), (6, 8), (7, 14), (13, 50), (49, 50), (5, 5)]:
        g, s = source.read(a, b)
        np.testing.assert_array_equal(g, goals[a:b])
        np.testing.assert_array_equal(s, starts[a:b])
    for k, p in [(0, 3), (2, 3), (1, 50), (4, 6), (0, 1)]:
        shard = _goal_files.EveryPth(source, k, p)
        g, s = shard.read(0, shard.n)
        np.testing.assert_array_equal(g, goals[k::p])
        np.testing.assert_array_equal(s, starts[k::p])
        np.testing.assert_array_equal(shard.read(1, shard.n)[0], goals[k::p][1:])
    whole = _goal_files.read_goals(path)
    assert _writer.fingerprint(
        source.column("goals"), source.column("starts"), "body"
    ) == _writer.fingerprint(*whole, "body")


def test_npy_ranges_and_errors(tmp_path, small_blocks):
    goals = np.random.default_rng(8).normal(size=(30, 3))
    np.save(tmp_path / "g.npy", np.asfortranarray(goals.astype(np.float32)))
    source = _goal_files.open_goals(tmp_path / "g.npy")
    np.testing.assert_array_equal(source.read(3, 20)[0], goals.astype(np.float32)[3:20].astype(float))
    assert source.column("starts") is None
    zeros = _writer.fingerprint(np.zeros((30, 3)))
    assert _writer.fingerprint(source.column("starts", zeros=True)) == zeros
    goals[17, 1] = np.inf
    np.save(tmp_path / "bad.npy", goals)
    with pytest.raises(ValueError, match="row 17 is not finite"):
        _goal_files.open_goals(tmp_path / "bad.npy")
    (tmp_path / "bad.csv").write_text("X,Y,theta\n" + "1,2,3\n" * 9 + "1,2,nan\n")
    with pytest.raises(ValueError, match=r"line 11, column 3 \(theta\): nan is not finite"):
        _goal_files.open_goals(tmp_path / "bad.csv")
