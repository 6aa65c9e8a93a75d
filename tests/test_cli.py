"""The `slidejax` command line: in-process (`main(argv)`) for speed, and real subprocesses
for the crash-and-resume test.

In-process runs set SLIDEJAX_NO_CACHE=1 so that the test process's JAX configuration is
left alone; the subprocesses share a persistent cache in a temporary folder.
"""

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest

import slidejax as sj
from slidejax._cli import _single as _cli_single
from slidejax._cli import _writer
from slidejax.cli import main

EXAMPLES = Path(sj.__file__).parent / "examples"
TRIANGLE = EXAMPLES / "triangle.toml"
PAPER_TRIANGLE = (2.9686, 3.9595, 1.7257)  # Li & Payandeh, Sec. V (g = 9.8)


@pytest.fixture(autouse=True)
def no_cache(monkeypatch):
    monkeypatch.setenv("SLIDEJAX_NO_CACHE", "1")


def run(argv, capsys):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def values(out, key):
    line = next(line for line in out.splitlines() if line.startswith(key))
    return [float(x) for x in line.split()[1:4]]


def assert_image(path):
    img = matplotlib.image.imread(path)
    assert path.stat().st_size > 5000 and float(np.var(img[..., :3])) > 1e-3


@pytest.mark.parametrize(
    "command", [[], ["reproduce"], ["plan"], ["simulate"], ["batch"], ["merge"], ["examples"]]
)
def test_help(command, capsys):
    with pytest.raises(SystemExit) as info:
        main(command + ["--help"])
    assert info.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: slidejax") and len(out) > 150


def bad_inputs(tmp):
    good = "vertices = [[0, 0], [0.2, 0], [0, 0.1]]\nmu = 0.5\n"
    files = {
        "key.toml": good + "colour = 2\n",
        "cross.toml": "vertices = [[0, 0], [0.3, 0.1], [0.3, 0], [0, 0.2]]\nmu = 0.5\n",
        "mu.toml": "vertices = [[0, 0], [0.2, 0], [0, 0.1]]\nmu = -0.5\n",
        "good.toml": good,
        "cell.csv": "X,Y,theta\n1,2,3\n1,2,x3\n",
        "goals.csv": "X,Y,theta\n1,2,3\n",
    }
    for name, text in files.items():
        (tmp / name).write_text(text)
    batch = ["batch", "--goals", tmp / "goals.csv", "--out", tmp / "out.csv", "--body"]
    good_body = ["batch", "--body", tmp / "good.toml", "--goals"]
    return [
        (batch + [tmp / "key.toml"], ["unknown key 'colour'", "allowed keys"]),
        (batch + [tmp / "cross.toml"], ["self-intersecting"]),
        (batch + [tmp / "mu.toml"], ["mu must be > 0"]),
        (batch + [tmp / "missing.toml"], ["missing.toml", "no such file"]),
        (good_body + [tmp / "cell.csv", "--out", tmp / "out.csv"], ["line 3", "column 3 (theta)", "'x3'"]),
        (good_body + [tmp / "nope.csv", "--out", tmp / "out.csv"], ["nope.csv", "no such file"]),
        (good_body + [tmp / "goals.csv", "--out", tmp / "no" / "o.csv"], ["does not exist"]),
        (
            good_body + [tmp / "goals.csv", "--out", tmp / "o.csv", "--chunk-size", 0],
            ["--chunk-size", ">= 1"],
        ),
        (["plan", "--body", tmp / "key.toml", "--goal", 1, 2, 3], ["unknown key 'colour'"]),
        (["plan", "--body", tmp / "good.toml", "--goal", 1, "nan", 3], ["--goal", "finite"]),
        (["simulate", "--body", tmp / "mu.toml", "--velocity", 1, 2, 3], ["mu must be > 0"]),
        (["plan", "--body", "hexagon", "--goal", 1, 2, 3], ["hexagon", "triangle", "uneven_rectangle"]),
        (good_body + [tmp / "goals.csv", "--out", tmp / "o.csv", "--shard", "3/3"], ["--shard", "K/P"]),
        (good_body + [tmp / "goals.csv", "--out", tmp / "o.csv", "--shard", "1/2"], ["only 1 goals"]),
        (["merge", "--out", tmp / "m.csv", tmp / "goals.csv"], ["not a shard file"]),
    ]


def test_bad_input_is_one_line_and_exit_code_2(tmp_path, capsys):
    (tmp_path / "out.csv").write_text("precious\n")
    for argv, words in bad_inputs(tmp_path):
        code, out, err = run(argv, capsys)
        assert code == 2, (argv, err)
        assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
        assert err.startswith(f"slidejax {argv[0]}: error: ")
        for word in words:
            assert word in err, (word, err)
    assert (tmp_path / "out.csv").read_text() == "precious\n"  # nothing already written is lost
    assert not list(tmp_path.glob("*.parts"))


def test_plan_then_simulate_lands_on_the_goal(tmp_path, capsys):
    """`plan` gives the paper's triangle answer; `simulate` of the printed velocity stops at
    the goal (two commands, one physics)."""
    code, out, err = run(
        ["plan", "--body", TRIANGLE, "--goal", 1.5, 2, 1, "--plot", tmp_path / "p.png"], capsys
    )
    assert code == 0, err
    v = values(out, "velocity")
    assert "converged   True" in out and "message     converged" in out
    assert np.all(np.abs(np.array(v) / PAPER_TRIANGLE - 1) <= 0.002)
    assert_image(tmp_path / "p.png")
    pictures = ["--plot", tmp_path / "s.png", "--animate", tmp_path / "s.gif"]
    code, out, err = run(["simulate", "--body", TRIANGLE, "--velocity", *map(repr, v), *pictures], capsys)
    assert code == 0, err
    np.testing.assert_allclose(values(out, "final_pose"), [1.5, 2.0, 1.0], atol=1e-6)
    assert_image(tmp_path / "s.png")
    assert (tmp_path / "s.gif").stat().st_size > 5000


def test_reproduce_command(tmp_path, capsys, monkeypatch):
    code, out, err = run(["reproduce", "--quick", "--out", tmp_path], capsys)
    assert code == 0, err
    assert (tmp_path / "reproduce.md").read_text() in out
    for name in ("triangle", "rectangle", "pentagon", "uneven_rectangle"):
        assert f"## {name}" in out
        assert_image(tmp_path / f"{name}.png")
    # Without matplotlib the table is still the job done (exit 0), the figures are skipped
    # with one line saying how to get them; an explicitly asked picture is an error.
    monkeypatch.setattr(_cli_single, "have_matplotlib", lambda: False)
    code, out, err = run(["reproduce", "--quick", "--out", tmp_path / "plain"], capsys)
    assert code == 0, err
    assert (tmp_path / "plain" / "reproduce.md").is_file() and not list((tmp_path / "plain").glob("*.png"))
    skipped = [line for line in out.splitlines() if "figures skipped" in line]
    assert len(skipped) == 1 and "pip install 'slidejax[plot]'" in skipped[0]
    for argv in (
        ["plan", "--body", "triangle", "--goal", 1.5, 2, 1, "--plot", tmp_path / "x.png"],
        ["simulate", "--body", "triangle", "--velocity", 1, 1, 1, "--animate", tmp_path / "x.gif"],
    ):
        code, out, err = run(argv, capsys)
        assert code == 2 and out == "" and len(err.strip().splitlines()) == 1
        assert "matplotlib is not installed" in err and "slidejax[plot]" in err


def test_examples_command(capsys):
    code, out, err = run(["examples"], capsys)
    assert code == 0, err
    listed = dict(line.split() for line in out.splitlines()[:5])
    assert list(listed) == ["triangle", "rectangle", "pentagon", "uneven_rectangle", "goals"]
    assert listed["goals"].endswith("goals.csv") and Path(listed["triangle"]) == TRIANGLE
    assert all(Path(path).is_file() for path in listed.values())


def test_shards_merged_equal_one_run(tmp_path, capsys):
    """3 shards of a goal file, merged, equal one unsharded run row for row; merge names a
    missing or doubled shard in one line (exit 2) and writes nothing then."""
    goals = [(1.5, 2.0, 1.0), (1.0, 0.5, -0.5), (0.8, -0.6, 0.3), (2.0, 0.0, 0.0), (-1.0, 1.2, 2.0)]
    goals += [(0.5, -1.5, -1.0), (-0.7, -0.9, 0.6)]
    (tmp_path / "g.csv").write_text("X,Y,theta\n" + "".join(f"{x},{y},{t}\n" for x, y, t in goals))
    base = ["batch", "--body", "triangle", "--goals", tmp_path / "g.csv", "--chunk-size", 2, "--no-progress"]
    code, out, err = run(base + ["--out", tmp_path / "all.csv"], capsys)
    assert code == 0, err
    shards = [tmp_path / f"s{k}.csv" for k in range(3)]
    for k, path in enumerate(shards):
        code, out, err = run(base + ["--out", path, "--shard", f"{k}/3"], capsys)
        assert code == 0, err
        np.testing.assert_array_equal(_writer.read_results(path)["row"], np.arange(k, len(goals), 3))
    code, out, err = run(["merge", "--out", tmp_path / "merged.csv", *shards[::-1]], capsys)
    assert code == 0, err
    got, want = _writer.read_results(tmp_path / "merged.csv"), _writer.read_results(tmp_path / "all.csv")
    assert list(got) == _writer.RESULT_COLUMNS
    for name in _writer.RESULT_COLUMNS:
        if got[name].dtype.kind == "f":
            np.testing.assert_allclose(got[name], want[name], rtol=1e-12, atol=1e-15, err_msg=name)
        else:
            np.testing.assert_array_equal(got[name], want[name], err_msg=name)
    assert np.all(want["converged"])
    for given, words in ((shards[:1] + shards[2:], ["shard 1/3 missing"]), (shards + shards[1:2], ["twice"])):
        code, out, err = run(["merge", "--out", tmp_path / "bad.csv", *given], capsys)
        assert code == 2 and len(err.strip().splitlines()) == 1, err
        assert all(word in err for word in words), err
    assert not (tmp_path / "bad.csv").exists()


# ---------------------------------------------------------------- real subprocesses
def command():
    script = Path(sys.executable).with_name("slidejax")
    return [str(script)] if script.exists() else [sys.executable, "-m", "slidejax.cli"]


def subprocess_env(cache):
    """A user's environment with the cache folder `cache`: without the test session's JAX
    cache (conftest.py), whose executables the library's own cache would not keep."""
    session = ("JAX_COMPILATION_CACHE_DIR", "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS")
    env = {k: v for k, v in os.environ.items() if k not in session}
    env["SLIDEJAX_CACHE_DIR"] = str(cache)
    env.pop("SLIDEJAX_NO_CACHE", None)
    return env


def test_batch_survives_kill_9_and_resumes(tmp_path, capsys):
    """kill -9 a real `slidejax batch` after two saved chunks, then truncate one of them (a
    lost write); `--resume` keeps the good saved rows (a marker put into them survives),
    plans the damaged part and the rest again, and the result equals a clean run's, every
    goal once and in input order."""
    rng = np.random.default_rng(1)
    n, chunk = 48, 4
    r, phi = rng.uniform(0.4, 2.0, n), rng.uniform(-np.pi, np.pi, n)
    goals = np.stack([r * np.cos(phi), r * np.sin(phi), rng.uniform(-1.5, 1.5, n)], axis=1)
    np.save(tmp_path / "goals.npy", goals)
    env = subprocess_env(tmp_path / "cache")
    base = command() + ["batch", "--body", str(TRIANGLE), "--goals", str(tmp_path / "goals.npy")]
    base += ["--chunk-size", str(chunk)]

    def batch(out, *extra):
        argv = base + ["--out", str(tmp_path / out), *extra]
        return subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    clean = batch("clean.csv")  # also fills the compilation cache for the runs below
    out, err = clean.communicate(timeout=400)
    assert clean.returncode == 0, err
    assert "goal/s" in err and "48/48" in err  # the progress bar

    victim = batch("plans.csv")
    parts = tmp_path / "plans.csv.parts"
    deadline = time.time() + 300
    while len(list(parts.glob("part_*.csv"))) < 2 and victim.poll() is None and time.time() < deadline:
        time.sleep(0.01)
    victim.send_signal(signal.SIGKILL)
    victim.communicate(timeout=60)
    saved = sorted(parts.glob("part_*.csv"))
    assert 2 <= len(saved) < n // chunk, "the kill should land between chunks"
    assert not (tmp_path / "plans.csv").exists()
    # Mark the saved rows (stop_time := -1) to see whether the resumed run redoes them, and
    # sign the marked files in the parts' journal as the writer would have.
    marked = []
    for p in saved:
        start = int(p.stem.split("_")[1])
        rows = [line.split(",") for line in p.read_text().splitlines()]
        for i, row in enumerate(rows):
            row[6] = "-1.0"
            marked.append(start + i)
        p.write_text("\n".join(",".join(row) for row in rows) + "\n")
    listed = [json.loads(line) for line in (parts / "journal.jsonl").read_text().splitlines()]
    for part in listed:
        data = (parts / f"part_{part['start']:09d}_{part['stop']:09d}.csv").read_bytes()
        part["sha256"] = hashlib.sha256(data).hexdigest()
    (parts / "journal.jsonl").write_text("".join(json.dumps(part) + "\n" for part in listed))
    damaged = saved[-1]  # truncated in the middle of a row, as a full disk leaves it
    damaged.write_text(damaged.read_text()[:-40])
    lost = list(range(int(damaged.stem.split("_")[1]), int(damaged.stem.split("_")[2])))
    marked = [i for i in marked if i not in lost]
    shutil.copytree(parts, tmp_path / "kept")
    code = subprocess.run(
        base + ["--out", str(tmp_path / "plans.csv")], env=env, capture_output=True, text=True
    )
    assert code.returncode == 2 and "--resume" in code.stderr  # refuses to overwrite silently
    assert sorted(p.name for p in parts.iterdir()) == sorted(p.name for p in (tmp_path / "kept").iterdir())

    resumed = batch("plans.csv", "--resume")
    out, err = resumed.communicate(timeout=400)
    assert resumed.returncode == 0, err
    assert f"resume: {damaged.name} " in err and "planning its goals again" in err
    assert f"resuming: {len(marked)} of {n} goals already done" in err
    assert not parts.exists()
    got, want = _writer.read_results(tmp_path / "plans.csv"), _writer.read_results(tmp_path / "clean.csv")
    np.testing.assert_array_equal(
        np.stack([got["X"], got["Y"], got["theta"]], 1), goals
    )  # each once, in order
    stop = got["stop_time"]
    assert np.all(stop[marked] == -1.0)  # saved rows were kept, not recomputed
    assert np.all(stop[np.setdiff1d(np.arange(n), marked)] > 0)
    # Kept rows are the saved bytes. Re-planned rows were warm-started from other neighbours
    # than in the clean run (plan_batch's waves), so they agree with it within the landing
    # tolerance, not bit for bit: both land within 1e-6, and |dv| <= |J^-1| 1e-6 << 1e-4.
    again = np.setdiff1d(np.arange(n), marked)
    for name in _writer.RESULT_COLUMNS:
        a, b = got[name][marked], want[name][marked]
        if name != "stop_time":
            np.testing.assert_array_equal(a, b, err_msg=name)
    for name in ("vx", "vy", "w"):
        np.testing.assert_allclose(got[name][again], want[name][again], rtol=0, atol=1e-4, err_msg=name)
    assert np.all(got["converged"]) and np.all(got["residual"] <= 1e-6)
