"""Body.grid: cells of constant density, mass properties against closed forms, traceable densities."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import L_SHAPE, MU
from helpers import polygon_moments

import slidejax as sj
from slidejax._body._grid import grid_cells

RHO = np.array([[100.0, 150.0, 200.0], [250.0, 300.0, 350.0], [400.0, 450.0, 500.0]])


def _cell_sum(cells):
    """Mass, COM and inertia about the COM of constant-density pieces, from closed forms."""
    parts = [polygon_moments(v, rho) for v, rho in cells]
    m = sum(p[0] for p in parts)
    com = sum(p[0] * p[1] for p in parts) / m
    inertia = sum(p[2] + p[0] * np.sum((p[1] - com) ** 2) for p in parts)
    return m, com, inertia


@pytest.fixture(scope="module")
def body():
    return sj.Body.grid((0.3, 0.15), 3, 3, RHO, MU, 9.8)


def test_rectangle_grid_mass_properties(body):
    w, h = 0.1, 0.05
    cells = [
        ([(j * w, i * h), ((j + 1) * w, i * h), ((j + 1) * w, (i + 1) * h), (j * w, (i + 1) * h)], RHO[i, j])
        for i in range(3)
        for j in range(3)
    ]
    m, com, inertia = _cell_sum(cells)
    assert float(body.mass) == pytest.approx(m, rel=1e-12)
    np.testing.assert_allclose(body.com, com, rtol=1e-12)
    assert float(body.inertia) == pytest.approx(inertia, rel=1e-12)
    np.testing.assert_array_equal(body.region_density, RHO.reshape(-1))  # row by row, row 0 at the bottom


def test_densities_are_traceable(body):
    def mass_of(rho):
        return body.replace(region_density=rho).mass

    rho = jnp.asarray(RHO.reshape(-1))
    # d mass / d rho_k is cell k's area (all cells 0.1 x 0.05)
    np.testing.assert_allclose(jax.jit(jax.grad(mass_of))(rho), np.full(9, 0.005), rtol=1e-12)
    moved = jax.jit(lambda r: body.replace(region_density=r).com)(rho[::-1])
    assert float(moved[1]) < float(body.com[1])  # heavier bottom row now: COM moves down


def test_non_convex_outline_cells():
    cells, index = grid_cells(L_SHAPE, 4, 4)
    total = sum(
        abs(0.5 * np.sum(c[:, 0] * np.roll(c[:, 1], -1) - np.roll(c[:, 0], -1) * c[:, 1])) for c in cells
    )
    assert total == pytest.approx(0.2 * 0.05 + 0.05 * 0.15, rel=1e-12)
    rho = np.arange(1.0, 17.0).reshape(4, 4) * 20.0
    b = sj.Body.grid(L_SHAPE, 4, 4, rho)
    m, com, inertia = _cell_sum([(c, rho[i, j]) for c, (i, j) in zip(cells, index)])
    assert float(b.mass) == pytest.approx(m, rel=1e-12)
    np.testing.assert_allclose(b.com, com, rtol=1e-12)
    assert float(b.inertia) == pytest.approx(inertia, rel=1e-12)
    assert len(b.region_density) == len(cells) < 16  # cells outside the L are dropped


@pytest.mark.parametrize(
    "args, match",
    [
        (((0.2, 0.1), 0, 3), "nx must be an integer"),
        (((0.2, 0.1), 3, 2.5), "ny must be an integer"),
        (((0.2, -0.1), 3, 3), "finite and > 0"),
        (((0.2, 0.1), 3, 3, np.ones((2, 3))), r"\(ny, nx\) = \(3, 3\)"),
        (((0.2, 0.1), 2, 2, -np.ones((2, 2))), "density must be > 0"),
        (("square", 2, 2), "grid outline"),
    ],
)
def test_bad_grid(args, match):
    with pytest.raises(ValueError, match=match):
        sj.Body.grid(*args)
