"""The SQP's active-set rules (services/optimizer/sqp/active_set.py): a bound crossed is fixed, a fixed one is
released by a multiplier of the wrong sign, and a penalty piece is modelled past its kink with a hair of
hysteresis."""

from __future__ import annotations

import numpy as np

from services.optimizer.sqp.active_set import SET_TOL, box_rule, row_rule, slack_rule


def act(*values: int) -> np.ndarray:
    return np.array(values, dtype=np.int8)


def test_a_free_variable_past_a_bound_is_fixed_there():
    value = np.array([-1.5, -1.0 - 0.5 * SET_TOL, 0.0, 1.0 + 0.5 * SET_TOL, 1.5])
    new = box_rule(value, -1.0, 1.0, act(0, 0, 0, 0, 0), np.zeros(5))
    np.testing.assert_array_equal(new, act(-1, 0, 0, 0, 1))  # within SET_TOL of a bound it is not crossed
    assert new.dtype == np.int8


def test_a_fixed_variable_is_kept_while_its_multiplier_holds_it_and_released_otherwise():
    value = np.array([-1.0, -1.0, 1.0, 1.0])  # at the bounds where it was fixed
    current = act(-1, -1, 1, 1)
    force = np.array([2.0, -2.0, -2.0, 2.0])  # the Lagrangian gradient: pushing back inside releases it
    np.testing.assert_array_equal(box_rule(value, -1.0, 1.0, current, force), act(-1, 0, 1, 0))


def test_the_slack_piece_is_modelled_past_the_corridor_and_held_a_hair_inside_it():
    lb, ub = np.full(4, -1.0), np.full(4, 1.0)
    at_bounds = np.array([-1.0, 1.0, 1.0 + 2 * SET_TOL, 1.0 - 0.5 * SET_TOL])
    np.testing.assert_array_equal(slack_rule(at_bounds, lb, ub, act(0, 0, 0, 0)), act(0, 0, 1, 0))
    # once modelled it stays until d is back inside by more than SET_TOL
    np.testing.assert_array_equal(slack_rule(at_bounds, lb, ub, act(-1, 1, 1, 1)), act(-1, 1, 1, 1))
    inside = np.array([-1.0 + 2 * SET_TOL, 1.0 - 2 * SET_TOL, 0.0, 0.0])
    np.testing.assert_array_equal(slack_rule(inside, lb, ub, act(-1, 1, 1, -1)), act(0, 0, 0, 0))


def test_a_curvature_row_s_piece_is_modelled_where_its_linearised_value_is_past_the_bound():
    upper = np.array([1e-3, -1e-3, 0.5 * SET_TOL, -0.5 * SET_TOL, 0.0])
    lower = np.array([0.0, 0.0, 0.0, 0.0, -1e-3])
    np.testing.assert_array_equal(row_rule(upper, lower, act(0, 0, 0, 0, 0)), act(1, 0, 0, 0, -1))
    np.testing.assert_array_equal(row_rule(upper, lower, act(0, 0, 1, 1, 0)), act(1, 0, 1, 1, -1))
