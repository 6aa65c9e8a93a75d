"""Pictures (slidejax.plot): drawn geometry is where it should be, files are real images.

Trajectories and plans here are built by hand (a known rigid motion), so these tests need no
simulation; tests/test_cli.py draws real ones through the command line. slidejax.plot never
touches pyplot: it renders with the Agg canvas whatever the backend.
"""

import matplotlib.image
import numpy as np
import pytest
from conftest import RECTANGLE, UNEVEN
from matplotlib.figure import Figure

import slidejax as sj
from slidejax import plot

FIELDS = ("final_pose", "final_velocity", "stop_time", "status", "steps", "ts", "states")


@pytest.fixture(scope="module")
def body():
    return sj.Body.regions(UNEVEN, 0.5, 9.8)


def fake_trajectory(n=50, stop=1.0, inf_tail=0):
    """A slide decelerating uniformly along a line while turning; after the stop the state is
    held, and the last `inf_tail` rows are inf (as a solver may leave them)."""
    ts = np.linspace(0.0, 1.5 * stop, n)
    s = np.clip(ts, 0.0, stop)
    frac = 2 * s / stop - (s / stop) ** 2  # distance ~ 1 - (1 - t)^2: uniform deceleration
    states = np.stack([1.5 * frac, 2.0 * frac, frac, 0 * s, 0 * s, 0 * s], axis=1)
    if inf_tail:
        states[-inf_tail:] = np.inf
    return sj.Trajectory(
        final_pose=states[-1 - inf_tail, :3],
        final_velocity=np.zeros(3),
        stop_time=np.asarray(stop),
        status=np.asarray(0),
        steps=np.asarray(10),
        ts=ts,
        states=states,
    )


def fake_plan():
    history = np.full(41, np.nan)
    history[:5] = [1e6, 1e4, 1e2, 1.0, 1e-6]
    return sj.Plan(
        velocity=np.array([3.0, 4.0, 1.7]),
        stop_time=np.asarray(1.0),
        converged=np.asarray(True),
        iterations=np.asarray(4),
        ode_solves=np.asarray(23),
        residual=np.asarray(1e-12),
        status=np.asarray(0),
        final_pose=np.array([1.5, 2.0, 1.0]),
        history=history,
        iterates=np.zeros((41, 3)),
    )


def assert_image(path, min_bytes=5000):
    """A real picture: big enough, and not one flat colour."""
    assert path.stat().st_size > min_bytes
    img = matplotlib.image.imread(path)
    assert img.ndim == 3 and img.shape[0] > 100 and img.shape[1] > 100
    assert float(np.var(img[..., :3])) > 1e-3


def test_draw_body_places_outlines_at_the_pose(body):
    """The drawn outlines are the body-frame regions rotated by theta and moved to (X, Y);
    the first region of the uneven rectangle is its left half, whose centroid lies at
    (-4/60, 0) m in the body frame (COM at x = 7/60 m)."""
    fig = Figure()
    ax = fig.add_subplot()
    pose = (1.0, -2.0, np.pi / 2)
    plot.draw_body(ax, body, pose)
    assert len(ax.patches) == 2
    left = ax.patches[0].get_xy()[:-1]  # matplotlib closes the polygon
    np.testing.assert_allclose(left.mean(axis=0), [1.0, -2.0 - 4.0 / 60.0], atol=1e-12)
    com = ax.lines[0].get_xydata()
    np.testing.assert_allclose(com, [[1.0, -2.0]])


def test_draw_trajectory_and_history(body):
    traj = fake_trajectory()
    fig = Figure()
    ax = fig.add_subplot()
    plot.draw_trajectory(ax, body, traj, snapshots=5)
    path = ax.lines[0].get_xydata()
    np.testing.assert_allclose(path[-1], [1.5, 2.0])  # ends at the rest pose
    assert len(ax.patches) == 5 * 2  # 5 snapshots x 2 regions
    ax2 = fig.add_subplot()
    plot.draw_residual_history(ax2, fake_plan())
    np.testing.assert_allclose(ax2.lines[0].get_ydata(), [1e6, 1e4, 1e2, 1.0, 1e-6])
    no_samples = sj.Trajectory(*[getattr(traj, f) for f in FIELDS[:5]])
    with pytest.raises(ValueError, match="ts="):
        plot.draw_trajectory(ax, body, no_samples)


def test_rows_that_are_not_finite_are_skipped(body):
    traj = fake_trajectory(inf_tail=5)
    fig = Figure()
    ax = fig.add_subplot()
    plot.draw_trajectory(ax, body, traj, snapshots=3)
    assert np.all(np.isfinite(ax.lines[0].get_xydata()))


def test_files(tmp_path, body):
    traj = fake_trajectory()
    plot.save_simulation(body, traj, tmp_path / "sim.png")
    assert_image(tmp_path / "sim.png")
    plot.save_plan(body, fake_plan(), traj, tmp_path / "plan.png", goal=(1.5, 2.0, 1.0))
    assert_image(tmp_path / "plan.png")
    plot.save_animation(body, traj, tmp_path / "slide.gif", frames=12)
    from PIL import Image

    with Image.open(tmp_path / "slide.gif") as gif:
        assert gif.n_frames >= 10
        first = np.asarray(gif.convert("RGB"))
        gif.seek(gif.n_frames - 1)
        last = np.asarray(gif.convert("RGB"))
    assert np.any(first != last)  # the body moves
    rect = sj.Body.polygon(RECTANGLE, 200.0, 0.5, 9.8)
    pair = (traj, fake_trajectory(stop=0.5))
    batch = sj.Trajectory(*[np.stack([np.asarray(getattr(t, f)) for t in pair]) for f in FIELDS])
    plot.save_iterations(rect, batch, 2, (1.5, 2.0, 1.0), tmp_path / "it.png", title="t", landing=(1, 1, 1))
    assert_image(tmp_path / "it.png")
