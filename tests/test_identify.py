"""System identification: recover mu and density distributions from noise-free synthetic slides.

The observed slides are made with `simulate` on the true body and converted between the COM
frame and the as-given (vertex) frame here, in numpy, independently of `identify`'s code.
Every fit on the uneven rectangle shares one compiled evaluation (same body shape).
"""

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from conftest import MU, RECTANGLE, UNEVEN

import slidejax as sj

G = 9.81
K = 8


def _rot(t):
    return np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])


def _slides(body, velocities, starts):
    """Slides given in the as-given frame -> (COM-frame data, as-given-frame final poses)."""
    com = np.asarray(body.com)
    c0 = np.array([_rot(s[2]) @ com for s in starts])
    start_c = starts + np.c_[c0, np.zeros(len(starts))]
    v_c = velocities + np.c_[-velocities[:, 2] * c0[:, 1], velocities[:, 2] * c0[:, 0], np.zeros(len(starts))]
    run = jax.jit(jax.vmap(lambda v, s: sj.simulate(body, v, s).final_pose))
    final_c = np.asarray(run(jnp.asarray(v_c), jnp.asarray(start_c)))
    final_a = final_c - np.c_[np.array([_rot(p[2]) @ com for p in final_c]), np.zeros(len(starts))]
    return v_c, start_c, final_c, final_a


@pytest.fixture(scope="module")
def truth():
    # A coarse node cloud: the fit recovers the parameters of whatever model made the data,
    # and 64 nodes instead of 576 make each evaluation several times cheaper.
    return sj.Body.regions(UNEVEN, MU, G, friction=sj.GaussQuadrature(order=2, subdivisions=2))


@pytest.fixture(scope="module")
def data(truth):
    rng = np.random.default_rng(7)
    velocities = np.c_[rng.uniform(1.0, 3.0, K), rng.uniform(-1.0, 1.0, K), rng.uniform(-6.0, 6.0, K)]
    starts = np.c_[rng.uniform(-1, 1, K), rng.uniform(-1, 1, K), rng.uniform(-np.pi, np.pi, K)]
    v_c, start_c, final_c, final_a = _slides(truth, velocities, starts)
    return dict(v_a=velocities, s_a=starts, f_a=final_a, v_c=v_c, s_c=start_c, f_c=final_c)


def test_recovers_mu(truth, data):
    guess = truth.replace(mu=0.35)
    fit = sj.identify(guess, data["v_c"], data["f_c"], params=("mu",), steps=20, starts=data["s_c"])
    assert abs(float(fit.params["mu"]) - MU) / MU < 1e-4
    assert float(fit.body.mu) == pytest.approx(float(fit.params["mu"]), rel=1e-15)
    assert float(fit.final_loss) < 1e-8 * float(fit.loss[0])
    np.testing.assert_allclose(fit.final_poses, data["f_c"], atol=1e-6)
    assert np.all(np.asarray(fit.status) == sj.SimulationStatus.STOPPED)
    # densities were not fitted, so they stay as given
    np.testing.assert_array_equal(fit.body.region_density, guess.region_density)


def test_recovers_density_ratio_as_given_frame(truth, data):
    guess = truth.replace(region_density=jnp.array([150.0, 150.0]))
    fit = sj.identify(
        guess,
        data["v_a"],
        data["f_a"],
        params=("region_density",),
        steps=20,
        starts=data["s_a"],
        frame="as_given",
    )
    rho = np.asarray(fit.params["region_density"])
    assert abs(rho[1] / rho[0] - 2.0) / 2.0 < 1e-3
    # the scale is not identifiable and is reported at the starting body's total mass
    assert float(fit.body.mass) == pytest.approx(float(guess.mass), rel=1e-12)
    # the fitted COM is the true one (it moved from the middle of the rectangle)
    np.testing.assert_allclose(fit.body.com, truth.com, atol=1e-5)


def test_joint_mu_and_density_with_custom_optimizer(truth, data):
    guess = truth.replace(mu=0.6, region_density=jnp.array([200.0, 100.0]))
    fit = sj.identify(
        guess,
        data["v_c"],
        data["f_c"],
        params=("mu", "region_density"),
        optimizer=optax.sgd(1e-3),
        steps=3,
        starts=data["s_c"],
    )
    assert abs(float(fit.params["mu"]) - MU) / MU < 1e-4
    rho = np.asarray(fit.params["region_density"])
    assert abs(rho[1] / rho[0] - 2.0) / 2.0 < 1e-3
    assert fit.refine_iterations > 0


def test_optax_phase_alone_lowers_the_loss(truth, data):
    guess = truth.replace(mu=0.4)
    fit = sj.identify(guess, data["v_c"], data["f_c"], steps=6, starts=data["s_c"], refine=False)
    assert fit.refine_iterations == 0 and fit.loss.shape == (6,)
    assert float(fit.final_loss) < float(fit.loss[0])
    assert abs(float(fit.params["mu"]) - MU) < abs(0.4 - MU)


def test_density_function_parameters():
    # rho = 200 exp(p x / 0.2): the exponent's slope p sets the shape; the 200 cancels.
    def rho(x, y, p):
        return 200.0 * jnp.exp(p[0] * x / 0.2)

    coarse = sj.GaussQuadrature(order=2, subdivisions=2)
    truth = sj.Body.polygon(RECTANGLE, rho, MU, G, friction=coarse, density_params=jnp.array([0.8]))
    velocities = np.array([[2.0, 0.3, 5.0], [1.5, -0.5, -4.0], [2.5, 0.0, 2.0]])
    # The slides of the true body, predicted by identify itself (no steps: it only evaluates),
    # so that this test costs one compilation; its frame handling is checked above.
    args = dict(params=("density_params",), frame="as_given", steps=0)
    observed = sj.identify(truth, velocities, np.zeros((3, 3)), refine=False, **args).final_poses
    fit = sj.identify(truth.replace(density_params=jnp.array([0.0])), velocities, observed, **args)
    assert float(fit.params["density_params"][0]) == pytest.approx(0.8, abs=1e-4)


@pytest.mark.parametrize(
    "change, match",
    [
        (dict(final_poses=np.zeros((K - 1, 3))), "final_poses must have shape"),
        (dict(velocities=np.zeros((K, 2))), "velocities must have shape"),
        (dict(params=("mu", "inertia")), "params must be a non-empty subset"),
        (dict(params=()), "params must be a non-empty subset"),
        (dict(params=("mu", "mu")), "twice"),
        (dict(final_poses=np.full((K, 3), np.nan)), "finite"),
        (dict(starts=np.zeros((2, 3))), "starts must have shape"),
        (dict(frame="world"), "frame must be one of"),
        (dict(optimizer="adam"), "optax.GradientTransformation"),
        (dict(steps=-1), "steps"),
    ],
)
def test_bad_input(truth, change, match):
    args = dict(velocities=np.ones((K, 3)), final_poses=np.ones((K, 3)))
    args.update(change)
    with pytest.raises(ValueError, match=match):
        sj.identify(truth, **args)


def test_unidentifiable_requests_are_refused():
    one_region = sj.Body.polygon(RECTANGLE, 200.0, MU, G)
    with pytest.raises(ValueError, match="only the ratios"):
        sj.identify(one_region, np.ones((2, 3)), np.ones((2, 3)), params=("region_density",))
    with pytest.raises(ValueError, match="density_params"):
        sj.identify(one_region, np.ones((2, 3)), np.ones((2, 3)), params=("density_params",))


# ---------------------------------------------------------------- grids and trajectories
GRID_RHO = np.array([[120.0, 200.0, 160.0], [260.0, 180.0, 300.0], [140.0, 220.0, 240.0]])
# Five slides at 50 Hz, past every stop (the last samples are the rest pose): notebook 06's
# trials, so that its kernel finds the compiled evaluation in the tests' cache.
GRID_K = 5
TIMES = np.arange(0.0, 0.4, 0.02)


@pytest.fixture(scope="module")
def grid_truth():
    return sj.Body.grid((0.2, 0.2), 3, 3, GRID_RHO, MU, G, friction=sj.EdgeIntegrals(fallback_order=3))


@pytest.fixture(scope="module")
def grid_trials(grid_truth):
    rng = np.random.default_rng(1)
    velocities = np.c_[
        rng.uniform(0.5, 1.5, GRID_K), rng.uniform(-0.5, 0.5, GRID_K), rng.uniform(-12.0, 12.0, GRID_K)
    ]
    # Observations made with `simulate` directly, as-given frame converted here in numpy.
    com = np.asarray(grid_truth.com)
    trials = []
    for v in velocities:
        c0 = com  # start at the origin, angle 0: the COM sits at `com`
        traj = sj.simulate(grid_truth, v + [-v[2] * c0[1], v[2] * c0[0], 0.0], [*c0, 0.0], ts=TIMES)
        s = np.asarray(traj.states)
        poses = (
            s[:, :3]
            - np.c_[np.einsum("nij,j->ni", np.stack([_rot(a) for a in s[:, 2]]), com), np.zeros(len(s))]
        )
        trials.append((TIMES, poses))
    return velocities, trials


def test_grid_and_mu_from_trajectories(grid_truth, grid_trials):
    velocities, trials = grid_trials
    # The guess differs from the truth by up to +-20 % per cell and 10 % in mu.
    factors = np.exp(np.random.default_rng(2).uniform(-0.2, 0.2, 9))
    guess = grid_truth.replace(mu=0.45, region_density=jnp.asarray(GRID_RHO.reshape(-1) * factors))
    fit = sj.identify(
        guess,
        velocities,
        trials,
        params=("mu", "region_density"),
        steps=0,
        frame="as_given",
        mass=float(grid_truth.mass),
    )
    report = fit.identifiability
    assert report.identifiable and report.rank == 9 and np.isfinite(report.condition)
    np.testing.assert_allclose(fit.params["region_density"], GRID_RHO.reshape(-1), rtol=1e-6)
    assert float(fit.params["mu"]) == pytest.approx(MU, rel=1e-6)
    np.testing.assert_allclose(fit.poses, np.stack([p for _, p in trials]), atol=1e-7)
    np.testing.assert_allclose(fit.final_poses, np.stack([p[-1] for _, p in trials]), atol=1e-7)


def test_trajectories_determine_more_than_rest_poses(grid_truth, grid_trials):
    velocities, trials = grid_trials
    args = dict(params=("mu", "region_density"), steps=0, refine=False, frame="as_given")
    traj = sj.identify(grid_truth, velocities, trials, **args).identifiability
    rest = sj.identify(grid_truth, velocities, np.stack([p[-1] for _, p in trials]), **args).identifiability
    # The trajectories' residuals contain the rest poses' rows (every slide has stopped by
    # the last sample), so J_traj^T J_traj >= J_rest^T J_rest: no direction is less determined.
    assert traj.singular_values[-1] >= rest.singular_values[-1]
    assert traj.singular_values[-1] > 2 * rest.singular_values[-1]
    assert np.all(traj.standard_error < 1e-9)  # noise-free: the residual is ~0 at the truth


def test_pure_translations_determine_only_mu(grid_truth, grid_trials):
    # Sliding without spin, friction is mu m g against the motion whatever the density,
    # and the COM moves in a straight line: only mu is determined, no density ratio.
    velocities, trials = grid_trials
    velocities = velocities * [1.0, 1.0, 0.0]
    observed = [(t, p) for t, p in zip(TIMES[None].repeat(GRID_K, 0), _translations(grid_truth, velocities))]
    guess = grid_truth.replace(mu=0.45)
    fit = sj.identify(guess, velocities, observed, params=("mu", "region_density"), steps=0)
    report = fit.identifiability
    assert report.rank == 1 and report.undetermined.shape == (8, 9)
    assert report.determined[0] and not report.determined[1:].any()
    np.testing.assert_allclose(np.asarray(report.undetermined)[:, 0], 0.0, atol=1e-9)
    assert float(fit.params["mu"]) == pytest.approx(MU, rel=1e-6)
    assert np.all(np.isnan(fit.params["region_density"]))  # not an arbitrary answer
    assert "undetermined" in report.describe()


def _translations(body, velocities):
    """Closed form: the COM decelerates at mu g along a straight line, then rests."""
    out = []
    for v in velocities:
        speed = np.hypot(v[0], v[1])
        t = np.minimum(TIMES, speed / (MU * G))
        d = speed * t - 0.5 * MU * G * t**2
        out.append(np.c_[d * v[0] / speed, d * v[1] / speed, np.zeros_like(d)])
    return out


def test_bad_observations(truth):
    v = np.ones((2, 3))
    for obs, match in [
        ([(TIMES, np.zeros((len(TIMES), 3)))], "2 \\(times, poses\\) pairs"),
        ([(TIMES, np.zeros((3, 3)))] * 2, "observations\\[0\\]: times"),
        ([(TIMES[::-1], np.zeros((len(TIMES), 3)))] * 2, "non-decreasing"),
        ([(TIMES, np.full((len(TIMES), 3), np.nan))] * 2, "finite"),
    ]:
        with pytest.raises(ValueError, match=match):
            sj.identify(truth, v, obs)
    with pytest.raises(ValueError, match="once"):
        sj.identify(truth, v, np.zeros((2, 3)), final_poses=np.zeros((2, 3)))
    with pytest.raises(ValueError, match="mass must be"):
        sj.identify(truth, v, np.zeros((2, 3)), mass=-1.0)
