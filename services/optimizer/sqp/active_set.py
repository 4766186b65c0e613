"""The SQP's active set: per stage k, which bound or penalty piece a QP models (−1 at the lower one, 0 none,
+1 at the upper one), and the rules that update it from a QP's solution."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from common.model import Array

SET_TOL = 1e-10
"""[m, rad] a bound counts as crossed beyond this."""

BOX_U, BOX_PHI, SLACK_PIECE, CURVATURE_PIECE = range(4)
"""The active set's rows: the box on u_k, the box on φ_{k+1}, the corridor's slack piece on d_{k+1} and the
curvature rows' penalty piece of knot k+1."""

ActiveSet = NDArray[np.int8]
"""Per stage −1 (at the lower bound), 0 (free) or +1 (at the upper bound)."""


def box_rule(value: Array, lo: Array | float, hi: Array | float, current: ActiveSet, force: Array) -> ActiveSet:
    """Primal-dual active-set update (−1 lower, 0 free, +1 upper): a free variable past a bound
    is fixed there; a fixed one is released when its multiplier (the Lagrangian gradient
    `force`) has the wrong sign."""
    new = (value > hi + SET_TOL).view(np.int8) - (value < lo - SET_TOL).view(np.int8)
    keep = ((current < 0) & (force >= 0.0)) | ((current > 0) & (force <= 0.0))
    return np.where(keep, current, new)


def row_rule(upper: Array, lower: Array, current: ActiveSet) -> ActiveSet:
    """The curvature rows' penalty pieces, modelled where a row's linearised value after the step is past its
    bound (`upper` > 0, `lower` < 0; held a hair inside), as the slack pieces are."""
    up = (upper > np.where(current > 0, -SET_TOL, SET_TOL)).view(np.int8)
    return up - (lower < np.where(current < 0, SET_TOL, -SET_TOL)).view(np.int8)


def slack_rule(value: Array, lb: Array, ub: Array, current: ActiveSet) -> ActiveSet:
    """The slack piece is modelled where d is past the corridor bound (held a hair inside it)."""
    hi = (value > ub + np.where(current > 0, -SET_TOL, SET_TOL)).view(np.int8)
    return hi - (value < lb - np.where(current < 0, -SET_TOL, SET_TOL)).view(np.int8)
