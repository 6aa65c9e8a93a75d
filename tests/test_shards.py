"""Shards of a goal file and their merge (slidejax._cli._shards); no solving here."""

import numpy as np
import pytest
from test_writer import FakePlan

from slidejax._cli import _shards, _writer


def write_shards(tmp_path, n, p):
    """Shard CSVs for n goals in p shards, as `batch --shard K/P` writes them (fake plans)."""
    goals = np.random.default_rng(3).normal(size=(n, 3))
    plan = FakePlan(n)
    rows = _writer.result_rows(goals, plan)
    paths = []
    for k in range(p):
        index = _shards.shard_rows(n, k, p)
        prefix = [[str(i), f"{k}/{p}", str(n)] for i in index]
        text = _writer.csv_text([prefix[j] + rows[i] for j, i in enumerate(index)], _shards.SHARD_COLUMNS)
        paths.append(tmp_path / f"shard{k}.csv")
        paths[-1].write_text(text)
    return goals, plan, paths


def test_parse_and_rows():
    assert _shards.parse_shard("2/5") == (2, 5) and _shards.parse_shard(" 0 / 1 ") == (0, 1)
    for bad in ("5/5", "-1/3", "1", "a/b", "1/0"):
        with pytest.raises(ValueError, match="K/P"):
            _shards.parse_shard(bad)
    np.testing.assert_array_equal(_shards.shard_rows(10, 1, 3), [1, 4, 7])
    with pytest.raises(ValueError, match="only 2 goals"):
        _shards.shard_rows(2, 2, 4)


def test_merge_restores_input_order(tmp_path):
    goals, plan, paths = write_shards(tmp_path, 10, 3)
    assert _shards.merge(paths[::-1], tmp_path / "all.csv") == 10
    back = _writer.read_results(tmp_path / "all.csv")
    np.testing.assert_array_equal(np.stack([back["X"], back["Y"], back["theta"]], 1), goals)
    np.testing.assert_array_equal(back["stop_time"], plan.stop_time)
    assert list(back) == _writer.RESULT_COLUMNS


@pytest.mark.parametrize("case", ["missing", "twice", "truncated", "other_run"])
def test_merge_refuses_incomplete_sets(tmp_path, case):
    _, _, paths = write_shards(tmp_path, 10, 3)
    words = {
        "missing": ["shard 1/3 missing", "--shard 1/3"],
        "twice": ["shard 2/3 given twice"],
        "truncated": ["shard0.csv", "rows [9] are missing"],
        "other_run": ["shard 1/4 of 10 goals", "merge the shards of one run"],
    }[case]
    if case == "missing":
        paths = [paths[0], paths[2]]
    elif case == "twice":
        paths = paths + [paths[2]]
    elif case == "truncated":  # shard 0 lost its last row (rows 0, 3, 6, 9 of 10)
        lines = paths[0].read_text().splitlines()
        paths[0].write_text("\n".join(lines[:-1]) + "\n")
    else:
        (tmp_path / "other").mkdir()
        _, _, others = write_shards(tmp_path / "other", 10, 4)
        paths = [paths[0], others[1]]
    with pytest.raises(ValueError) as info:
        _shards.merge(paths, tmp_path / "all.csv")
    message = str(info.value)
    assert "\n" not in message and all(w in message for w in words), message
    assert not (tmp_path / "all.csv").exists()
