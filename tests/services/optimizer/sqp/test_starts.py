"""The SQP's starts past the risk rows (services/optimizer/sqp/starts.py): a path that passes a risk row closely is
tried again from the row's other side (from both where it runs along it), only for the costliest rows, each start
driven through the model within the boxes."""

from __future__ import annotations

import numpy as np

from common.model import EgoFrenet
from services.optimizer.problem import rollout
from services.optimizer.sqp.starts import HOMOTOPIES, SIDE_GAP, other_sides

ROWS = slice(10, 20)  # the knots a risk row weighs on


def starts_for(stage, offsets: list[float], ego_d: float = 0.0):
    """The starts from the straight path at d = ego_d past risk rows `offsets` [m] from it on ROWS."""
    risk = np.full((len(offsets), stage.n), np.nan)
    for i, off in enumerate(offsets):
        risk[i, ROWS] = ego_d + off
    numbers = stage.numbers(EgoFrenet(0.0, ego_d, 0.0, 5.0), stage.corridor(-4.0, 4.0), risk_d=risk)
    x = stage.iterate(numbers, np.zeros(stage.n - 1))
    np.testing.assert_allclose(x.d, ego_d)
    return numbers, other_sides(stage.nlp, numbers.call, numbers.boxes, numbers.data, x)


def side_of(start, row_d: float) -> float:
    """The sign of the start's mean d − d̂ on the row's knots (the stages are knots 1..n−1)."""
    _, d, _ = start
    return float(np.sign(np.mean(d[ROWS.start - 1 : ROWS.stop - 1] - row_d)))


def test_a_path_along_a_row_is_tried_from_both_its_sides(stage):
    numbers, starts = starts_for(stage, [0.0])
    assert len(starts) == 2
    assert sorted(side_of(start, 0.0) for start in starts) == [-1.0, 1.0]
    for u, d, phi in starts:
        d_model, phi_model = rollout(numbers.call.d0, numbers.call.phi0, u, stage.ds, stage.nlp.ego.lr)
        np.testing.assert_allclose(d, d_model[1:], atol=1e-12)
        np.testing.assert_allclose(phi, phi_model[1:], atol=1e-12)
        assert (u >= numbers.boxes.u_lo).all() and (u <= numbers.boxes.u_hi).all()
        assert np.abs(d[ROWS.start - 1 : ROWS.stop - 1]).max() >= 0.5 * SIDE_GAP * stage.nlp.ego.width


def test_a_path_passing_close_by_one_side_is_tried_from_the_other(stage):
    near = SIDE_GAP * stage.nlp.ego.width
    _, starts = starts_for(stage, [0.7 * near], ego_d=0.5)  # the row 0.69 m to the path's left
    assert len(starts) == 1 and side_of(starts[0], 0.5 + 0.7 * near) == 1.0  # the start passes it on its left


def test_a_path_clear_of_every_row_has_no_other_start(stage):
    near = SIDE_GAP * stage.nlp.ego.width
    assert starts_for(stage, [1.01 * near, -1.5 * near])[1] == []
    assert starts_for(stage, [])[1] == []


def test_only_the_costliest_rows_get_starts_of_their_own(stage):
    near = SIDE_GAP * stage.nlp.ego.width
    offsets = [0.6 * near, -0.9 * near, 0.7 * near]  # each passed closely on one side; the nearest cost most
    _, starts = starts_for(stage, offsets)
    assert len(starts) == HOMOTOPIES == 2
    # past the two rows to its left, on their left: the farther one to its right gets none
    assert [side_of(start, 0.0) for start in starts] == [1.0, 1.0]
