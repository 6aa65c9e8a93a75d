"""Body files, goal files and built-in examples (slidejax._cli._io); no solving here."""

import os

import numpy as np
import pytest
from conftest import PENTAGON, TRIANGLE, UNEVEN
from helpers import polygon_moments

import slidejax as sj
from slidejax import _friction
from slidejax._cli import _io

EXAMPLES = os.path.join(os.path.dirname(sj.__file__), "examples")


def write(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_example_bodies_match_the_paper():
    """The packaged body files are the paper's shapes: mass, COM and inertia from the
    vertices by Green's theorem (tests/helpers.py), independent of slidejax."""
    for name, verts in [("triangle", TRIANGLE), ("pentagon", PENTAGON)]:
        body = _io.load_body(os.path.join(EXAMPLES, f"{name}.toml"))
        m, com, inertia = polygon_moments(verts, 200.0)
        np.testing.assert_allclose([float(body.mass), float(body.inertia)], [m, inertia], rtol=1e-12)
        np.testing.assert_allclose(np.asarray(body.com), com, rtol=1e-12)
        assert float(body.mu) == 0.5 and float(body.g) == 9.8
    uneven = _io.load_body(os.path.join(EXAMPLES, "uneven_rectangle.toml"))
    parts = [polygon_moments(v, rho) for v, rho in UNEVEN]
    m = sum(p[0] for p in parts)
    com = sum(p[0] * p[1] for p in parts) / m
    inertia = sum(p[2] + p[0] * np.sum((p[1] - com) ** 2) for p in parts)  # parallel axes
    np.testing.assert_allclose([float(uneven.mass), float(uneven.inertia)], [m, inertia], rtol=1e-12)
    np.testing.assert_allclose(np.asarray(uneven.com), com, rtol=1e-12)


def test_body_file_defaults_and_friction(tmp_path):
    path = write(tmp_path, "b.toml", "vertices = [[0, 0], [1, 0], [0, 1]]\nmu = 0.3\n")
    body = _io.load_body(path)
    assert float(body.g) == 9.81 and float(body.mu) == 0.3
    np.testing.assert_allclose(float(body.mass), 200.0 * 0.5)  # default density 200
    centred = getattr(_friction, "CentredRule", None)
    # The TOML default is model = "centred" (until CentredRule exists: the library's default).
    default = sj.Body.polygon([(0, 0), (1, 0), (0, 1)]).friction if centred is None else centred()
    assert body.friction == default
    text = 'vertices = [[0, 0], [1, 0], [0, 1]]\nmu = 0.3\n[friction]\nmodel = "gauss"\norder = 2\n'
    text += "subdivisions = 3\n"
    body = _io.load_body(write(tmp_path, "g.toml", text))
    assert body.friction == sj.GaussQuadrature(order=2, subdivisions=3)
    text = 'vertices = [[0, 0], [1, 0], [0, 1]]\nmu = 0.3\n[friction]\nmodel = "exact"\nswitch = 10\n'
    assert _io.load_body(write(tmp_path, "e.toml", text)).friction == sj.EdgeIntegrals(switch=10.0)


@pytest.mark.parametrize(
    "text, words",
    [
        ("vertices = [[0, 0], [1, 0], [0, 1]]\nmu = 0.5\ncolour = 1\n", ["'colour'", "allowed", "vertices"]),
        ("vertices = [[0, 0], [1, 0], [0, 1]]\n", ["missing", "'mu'"]),
        ("vertices = [[0, 0], [1, 0], [0, 1]]\nmu = 0\n", ["mu", "> 0"]),
        ("vertices = [[0, 0], [1, 0], [0, 1]]\nmu = -1\n", ["mu", "> 0"]),
        ('vertices = [[0, 0], [1, 0], [0, 1]]\nmu = "a"\n', ["mu", "number"]),
        ("vertices = [[0, 0], [3, 1], [3, 0], [0, 2]]\nmu = 0.5\n", ["self-intersecting"]),
        ("vertices = [[0, 0], [1, 0]]\nmu = 0.5\n", ["at least 3"]),
        ("vertices = [0, 1, 2]\nmu = 0.5\n", ["[x, y] pairs"]),
        ("mu = 0.5\n", ["either", "vertices", "regions"]),
        ("mu = 0.5\n[[regions]]\nvertices = [[0, 0], [1, 0], [0, 1]]\nrho = 3\n", ["'rho'", "regions[0]"]),
        ("mu = 0.5\n[[regions]]\nvertices = [[0, 0], [1, 0], [0, 1]]\n", ["regions[0]", "'density'"]),
        (
            'vertices = [[0, 0], [1, 0], [0, 1]]\nmu = 0.5\n[friction]\nmodel = "fast"\n',
            ["friction.model", '"centred"', '"gauss"', '"exact"'],
        ),
        (
            'vertices = [[0, 0], [1, 0], [0, 1]]\nmu = 0.5\n[friction]\nmodel = "exact"\norder = 3\n',
            ["'order'", "switch", "fallback_order"],
        ),
        (
            'vertices = [[0, 0], [1, 0], [0, 1]]\nmu = 0.5\n[friction]\nmodel = "gauss"\norder = 2.5\n',
            ["integer"],
        ),
        ("vertices = [[0, 0], [1, 0], [0, 1]\nmu = 0.5\n", ["not valid TOML"]),
    ],
)
def test_body_file_errors(tmp_path, text, words):
    """Every malformed body file is a ValueError that names the file and what is wrong."""
    path = write(tmp_path, "bad.toml", text)
    with pytest.raises(ValueError) as info:
        _io.load_body(path)
    message = str(info.value)
    assert message.startswith(str(path))
    for word in words:
        assert word in message, (word, message)


def test_centred_friction_model(tmp_path):
    """model = "centred" passes its keys to slidejax.CentredRule; a key it does not take is a
    one-line ValueError naming the key."""
    base = 'vertices = [[0, 0], [1, 0], [0, 1]]\nmu = 0.3\n[friction]\nmodel = "centred"\n'
    centred = getattr(_friction, "CentredRule", None)
    if centred is None:  # before the centred rule lands, the model says what it needs
        with pytest.raises(ValueError, match="needs slidejax.CentredRule"):
            _io.load_body(write(tmp_path, "c.toml", base))
        return
    assert _io.load_body(write(tmp_path, "c.toml", base)).friction == centred()
    assert _io.load_body(write(tmp_path, "a.toml", base + "along = 8\n")).friction == centred(along=8)
    with pytest.raises(ValueError) as info:
        _io.load_body(write(tmp_path, "k.toml", base + "colour = 3\n"))
    message = str(info.value)
    assert "colour" in message and "CentredRule" in message and "\n" not in message


def test_examples_by_name(tmp_path, monkeypatch):
    """Built-in examples load by name from any folder; a path of the same name wins; an
    unknown name lists the names."""
    monkeypatch.chdir(tmp_path)
    found = _io.examples()
    assert list(found) == ["triangle", "rectangle", "pentagon", "uneven_rectangle", "goals"]
    assert all(path.is_file() for path in found.values())
    by_name = _io.load_body("triangle")
    by_path = _io.load_body(os.path.join(EXAMPLES, "triangle.toml"))
    np.testing.assert_array_equal(np.asarray(by_name.nodes), np.asarray(by_path.nodes))
    write(tmp_path, "pentagon", "vertices = [[0, 0], [1, 0], [0, 1]]\nmu = 0.3\n")
    np.testing.assert_allclose(float(_io.load_body("pentagon").mass), 100.0)  # the local file
    with pytest.raises(ValueError) as info:
        _io.load_body("hexagon")
    message = str(info.value)
    for name in ("hexagon", "no such file", "triangle", "rectangle", "pentagon", "uneven_rectangle"):
        assert name in message
    goals, _ = _io.read_goals(found["goals"])
    assert goals.shape[1] == 3


def test_regions_body_file(tmp_path):
    text = "mu = 0.5\ng = 9.8\n" + "".join(
        f"[[regions]]\nvertices = {[list(p) for p in v]}\ndensity = {rho}\n" for v, rho in UNEVEN
    )
    body = _io.load_body(write(tmp_path, "u.toml", text))
    reference = sj.Body.regions(UNEVEN, 0.5, 9.8)
    np.testing.assert_allclose(np.asarray(body.nodes), np.asarray(reference.nodes))
    np.testing.assert_allclose(np.asarray(body.node_mass), np.asarray(reference.node_mass))


def test_goal_csv(tmp_path):
    goals, starts = _io.read_goals(write(tmp_path, "g.csv", "X,Y,theta\n1,2,3\n\n4, 5 ,6\n"))
    np.testing.assert_array_equal(goals, [[1, 2, 3], [4, 5, 6]])
    assert starts is None
    text = "theta0,X,Y,theta,X0,Y0\n0.5,1,2,3,7,8\n"
    goals, starts = _io.read_goals(write(tmp_path, "s.csv", text))
    np.testing.assert_array_equal(goals, [[1, 2, 3]])
    np.testing.assert_array_equal(starts, [[7, 8, 0.5]])
    goals, starts = _io.read_goals(os.path.join(EXAMPLES, "goals.csv"))
    assert goals.shape[1] == 3 and len(goals) >= 3


@pytest.mark.parametrize(
    "text, words",
    [
        ("X,Y,theta\n1,2,3\n4,five,6\n", ["line 3", "column 2 (Y)", "'five'", "not a number"]),
        ("X,Y,theta\n1,2,3\n\n4,5\n", ["line 4", "expected 3"]),
        ("X,Y,theta\n1,2,nan\n", ["line 2", "column 3", "finite"]),
        ("X,Y\n1,2\n", ["header", "X,Y,theta"]),
        ("X,Y,theta,Z\n1,2,3,4\n", ["unknown column 'Z'"]),
        ("X,Y,theta,X0\n1,2,3,4\n", ["X0,Y0,theta0"]),
        ("X,Y,theta\n", ["no goals"]),
        ("", ["empty"]),
    ],
)
def test_goal_csv_errors(tmp_path, text, words):
    path = write(tmp_path, "bad.csv", text)
    with pytest.raises(ValueError) as info:
        _io.read_goals(path)
    for word in words:
        assert word in str(info.value), (word, str(info.value))


def test_goal_npy(tmp_path):
    arr = np.arange(12.0).reshape(4, 3)
    np.save(tmp_path / "g.npy", arr)
    goals, starts = _io.read_goals(tmp_path / "g.npy")
    np.testing.assert_array_equal(goals, arr)
    assert starts is None
    np.save(tmp_path / "bad.npy", np.zeros((4, 2)))
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        _io.read_goals(tmp_path / "bad.npy")
    with pytest.raises(ValueError, match="no such file"):
        _io.read_goals(tmp_path / "missing.csv")
