"""The lanes' entry order (`_cost.py`): fit, prediction and order, against constructed data."""

import numpy as np
import pytest

from slidejax._batch import _entry_order as _cost


@pytest.fixture(scope="module")
def goals():
    rng = np.random.default_rng(3)
    r, phi = rng.uniform(0.3, 3.0, 400), rng.uniform(-np.pi, np.pi, 400)
    return np.stack([r * np.cos(phi), r * np.sin(phi), rng.uniform(-3, 3, 400)], axis=1)


def test_fit_recovers_a_cost_built_from_the_features(goals):
    coef = np.arange(1.0, 13.0) / 4.0
    steps = _cost.features(goals) @ coef
    np.testing.assert_allclose(_cost.fit(goals, steps), coef, rtol=1e-9, atol=1e-9)


def test_fit_skips_non_finite_rows_and_declines_too_few(goals):
    steps = 20.0 + 3.0 * np.abs(goals[:, 2])
    steps[::7] = np.nan
    model = _cost.fit(goals, steps)
    ok = np.isfinite(steps)
    np.testing.assert_allclose(_cost.features(goals[ok]) @ model, steps[ok], atol=1e-9)
    assert _cost.fit(goals[:20], steps[:20]) is None  # 12 features need 48 rows


def test_entry_order_is_descending_prediction_and_stable(goals):
    order = _cost.entry_order(goals)
    turn = np.abs(goals[order, 2])
    assert np.all(np.diff(turn) <= 0) and sorted(order) == list(range(len(goals)))
    model = np.zeros(12)
    model[5] = 1.0  # predicted cost: slide length
    order = _cost.entry_order(goals, model)
    assert np.all(np.diff(np.hypot(goals[order, 0], goals[order, 1])) <= 0)
    tie = np.zeros((5, 3))
    np.testing.assert_array_equal(_cost.entry_order(tie, model), np.arange(5))


def test_steps_per_simulation_skips_the_guess_rounds():
    steps = np.array([[40, 30, 20, 22, -1], [-1, -1, 10, 12, 14], [50, 30, -1, -1, -1]])
    np.testing.assert_allclose(_cost.steps_per_simulation(steps, 2), [21.0, 12.0, 40.0])
