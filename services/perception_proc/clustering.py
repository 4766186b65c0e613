"""DBSCAN's cluster labels of the static pedestrians' Frenet centres, without sklearn's set-up cost. Pure."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial.distance import cdist

from common.model import Array

# Above this many core points the transitive closure by matrix squaring (O(c³ log c)) loses
# to a sparse graph search.
_DENSE_CLOSURE_MAX = 128


def dbscan_labels(points: Array, eps: float, min_samples: int) -> NDArray[np.intp]:
    """DBSCAN cluster labels of (n, 2) points, −1 for noise.

    The labels of `sklearn.cluster.DBSCAN(eps=eps, min_samples=min_samples).fit(points)`:
    neighbours at distance ≤ ε, the point itself counted; clusters numbered by their
    lowest-index core point; a border point joins the lowest-numbered cluster that reaches it.
    Done with dense n × n arrays instead of sklearn, whose per-call set-up (≈ 0.25 ms) alone
    would be most of the DP budget at 30 pedestrians.
    """
    n = len(points)
    labels = np.full(n, -1, dtype=np.intp)
    if n == 0:
        return labels
    near = cdist(points, points, "sqeuclidean") <= eps * eps
    is_core = near.sum(axis=1) >= min_samples
    if not is_core.any():
        return labels
    lowest = _lowest_in_component(near[is_core][:, is_core])
    core_label = (np.cumsum(lowest == np.arange(len(lowest))) - 1)[lowest]
    labels[is_core] = core_label
    border = ~is_core & near[:, is_core].any(axis=1)
    if border.any():
        reach = np.where(near[border][:, is_core], core_label[None, :], n)
        labels[border] = reach.min(axis=1)
    return labels


def _lowest_in_component(adjacent: NDArray[np.bool_]) -> NDArray[np.intp]:
    """For each node of a symmetric adjacency (diagonal set), the lowest node index in its component."""
    c = len(adjacent)
    if c <= _DENSE_CLOSURE_MAX:
        reach = adjacent.astype(np.float32)
        while True:  # each squaring doubles the path length covered: ⌈log2 c⌉ rounds at most
            wider = (reach @ reach > 0).astype(np.float32)
            if np.array_equal(wider, reach):
                return np.argmax(reach, axis=1)
            reach = wider
    _, comp = connected_components(csr_matrix(adjacent), directed=False)
    lowest = np.full(comp.max() + 1, c, dtype=np.intp)
    np.minimum.at(lowest, comp, np.arange(c))
    return lowest[comp]
