"""Price-response models on hand-made stacks: the known stack is the market's own rule,
and the learned one converges to the true step function from points a bidder can see."""

from __future__ import annotations

import numpy as np
import pytest

from bidder.response import KnownStack, LearnedStack
from market_emulator.clearing import merit_order

CAP, FLOOR = 14_200.0, -1_000.0
# (MW, $/MWh), unsorted on purpose; two offers tied at $30.
STACK = np.array([(100.0, 60.0), (100.0, 10.0), (80.0, 30.0), (20.0, 30.0), (150.0, 95.0)])
MW, PRICE = STACK[:, 0], STACK[:, 1]


def true_price(x: np.ndarray) -> np.ndarray:
    return merit_order(PRICE, MW, np.maximum(x, 0.0), CAP, FLOOR).price_aud_per_mwh


def test_the_known_stack_is_the_markets_own_price() -> None:
    model = KnownStack(PRICE, MW)
    x = np.concatenate([np.linspace(0.5, 449.5, 900), [100.0, 200.0, 300.0, 450.0, 460.0]])
    got = model.prices(x, x + 1.0, CAP, FLOOR)
    np.testing.assert_array_equal(got, true_price(x))
    assert model.prices(np.array([0.0]), 1.0, CAP, FLOOR)[0] == FLOOR  # the battery serves all
    assert model.served_limit_mw() == 450.0
    sell, buy = model.breakpoints()
    np.testing.assert_allclose(buy, [100.0, 200.0, 300.0])
    # Selling down to a breakpoint keeps the higher step's price; one step below it, not.
    np.testing.assert_array_equal(model.prices(sell, sell + 50, CAP, FLOOR), [30.0, 60.0, 95.0])
    np.testing.assert_array_equal(model.prices(buy, buy - 50, CAP, FLOOR), [10.0, 30.0, 60.0])


def test_the_learned_stack_converges_to_the_true_step_function() -> None:
    rng = np.random.default_rng(0)
    model = LearnedStack()
    for x in rng.uniform(1.0, 449.0, 3000):  # what a bidder sees: served MW and the price
        model.observe(float(x), float(true_price(np.array([x]))[0]))
    ux, fit = model.curve()
    assert np.all(np.diff(fit) >= 0)
    # Away from the steps (further than the points' spacing) it is the true price, exactly.
    grid = np.linspace(2.0, 448.0, 2000)
    far = np.min(np.abs(grid[:, None] - np.array([100.0, 200.0, 300.0])), axis=1) > 2.0
    for demand in (grid - 1.0, grid + 1.0):  # both sides: a sale and a purchase
        np.testing.assert_array_equal(model.prices(grid, demand, CAP, FLOOR)[far],
                                      true_price(grid)[far])
    # It finds every step, within the spacing of the points around it.
    sell, buy = model.breakpoints()
    assert sell.size == buy.size == 3
    np.testing.assert_allclose(sell, [100.0, 200.0, 300.0], atol=2.0)
    assert np.all(buy < np.array([100.0, 200.0, 300.0])) and np.all(sell > buy)
    assert np.all(sell > np.array([100.0, 200.0, 300.0]) - 1e-9)


def test_between_points_it_never_counts_on_a_step_it_has_not_seen() -> None:
    model = LearnedStack()
    model.observe(150.0, 30.0)
    model.observe(250.0, 60.0)
    x = np.array([200.0])
    assert model.prices(x, 300.0, CAP, FLOOR)[0] == 30.0  # a sale: the lower neighbour
    assert model.prices(x, 100.0, CAP, FLOOR)[0] == 60.0  # a purchase: the upper one
    assert model.prices(np.array([400.0]), 300.0, CAP, FLOOR)[0] == 60.0  # beyond: flat


def test_noisy_points_give_a_monotone_curve_and_bad_ones_are_ignored() -> None:
    rng = np.random.default_rng(1)
    model = LearnedStack()
    for x in rng.uniform(1.0, 449.0, 2000):
        model.observe(float(x), float(true_price(np.array([x]))[0] + rng.normal(0, 3.0)))
    model.observe(float("nan"), 10.0)
    model.observe(100.0, float("inf"))
    assert model.n_points == 2000
    _, fit = model.curve()
    assert np.all(np.diff(fit) >= 0)
    mid = np.array([50.0, 150.0, 250.0, 375.0])
    np.testing.assert_allclose(model.prices(mid, mid + 1, CAP, FLOOR), true_price(mid), atol=2.0)


def test_a_frozen_model_learns_nothing_and_an_empty_one_expects_the_floor() -> None:
    model = LearnedStack()
    assert model.prices(np.array([100.0]), 150.0, CAP, FLOOR)[0] == FLOOR
    model.observe(100.0, 30.0)
    model.freeze()
    model.observe(300.0, 95.0)
    assert model.n_points == 1


@pytest.mark.parametrize("limit", [10, 100])
def test_the_oldest_points_go_first(limit: int) -> None:
    model = LearnedStack(max_points=limit)
    for i in range(limit + 5):
        model.observe(float(i), float(i))
    x, _ = model.points()
    assert x.size == limit and x[0] == 5.0
