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
