"""Bidirectional RRT* (B-RRT*, Jordan & Perez 2013): a start tree and a goal tree, grown in turn.

Both trees are RRT* trees of `bench.baselines.rrtstar.Tree` (choose-parent and rewiring in
each), the start tree growing forward in s from the ego, the goal tree backward from the goal
(the free d nearest the reference at the horizon end). Each of the `iterations` uniform samples
extends one tree, alternating; the new node then tries straight connections to the other tree's
nodes within the rewiring radius (and its nearest), and every connection found is kept. After
the budget, the connection with the least total cost — start-tree cost + bridge + goal-tree
cost, with the costs as rewired by then — is the path. Without one, the path goes to the start
tree's furthest node. Same cost, heading limit and obstacle map as RRT* and A*; seeded.
"""

from __future__ import annotations

import math

import numpy as np

from bench.baselines.common import Occupancy, Search, edge_cost, goal_point
from bench.baselines.rrtstar import RRTStarConfig, SamplingPlanner, Tree
from common.model import FrenetScene


def birrt_star(occ: Occupancy, s0: float, d0: float, s_end: float, config: RRTStarConfig,
               rng: np.random.Generator) -> Search:
    """B-RRT* from (s0, d0) to the goal at the horizon end [m]; see the module docstring."""
    goal = goal_point(occ, s_end, s0)
    if goal is None:
        return Search(s=np.array([s0]), d=np.array([d0]), complete=False, reached_s=s0, cost=0.0,
                      iterations=0, message="no free column ahead")
    s_goal, d_goal = goal
    capacity = config.iterations + 1
    start, end = Tree(s0, d0, +1, capacity, occ, config), Tree(s_goal, d_goal, -1, capacity, occ, config)
    links: set[tuple[int, int]] = set()  # (start-tree node, goal-tree node) joined by a free straight edge
    w = config.deviation_weight
    samples = rng.random((config.iterations, 2))
    for it, (u_s, u_d) in enumerate(samples.tolist()):
        grow, other = (start, end) if it % 2 == 0 else (end, start)
        i = grow.extend(s0 + u_s * (s_goal - s0), occ.d_min + u_d * (occ.d_max - occ.d_min))
        if i is None:
            continue
        s_new, d_new = float(grow.S[i]), float(grow.D[i])
        # other tree's nodes the new node can bridge to: ahead of it for the start tree, behind for the goal tree
        ok = other.can_reach(s_new, d_new)
        if not ok.any():
            continue
        dist = np.hypot(other.S[: other.n] - s_new, other.D[: other.n] - d_new)
        near = np.flatnonzero(ok & (dist <= grow.radius()))
        nearest = int(np.argmin(np.where(ok, dist, np.inf)))
        cand = np.union1d(near, [nearest])
        cand = cand[dist[cand] <= config.step]
        if cand.size == 0:
            continue
        free = occ.segments_free(np.full(cand.size, s_new), np.full(cand.size, d_new), other.S[cand], other.D[cand])
        for j in cand[free].tolist():
            links.add((i, j) if grow is start else (j, i))

    if not links:
        far = int(np.argmax(start.S[: start.n]))
        idx = start.path_to_root(far)[::-1]
        return Search(s=start.S[idx], d=start.D[idx], complete=False, reached_s=float(start.S[far]),
                      cost=float(start.cost[far]), iterations=config.iterations,
                      message=f"the trees did not meet within {config.iterations} samples")
    pairs = np.array(sorted(links))
    a, b = pairs[:, 0], pairs[:, 1]
    total = start.cost[a] + edge_cost(start.S[a], start.D[a], end.S[b], end.D[b], w) + end.cost[b]
    k = int(np.argmin(total))
    head = start.path_to_root(int(a[k]))[::-1]
    tail = end.path_to_root(int(b[k]))
    s = np.r_[start.S[head], end.S[tail]]
    d = np.r_[start.D[head], end.D[tail]]
    return Search(s=s, d=d, complete=s_goal >= s_end - 1e-9, reached_s=float(s[-1]), cost=float(total[k]),
                  iterations=config.iterations, message="" if math.isfinite(total[k]) else "non-finite cost")


class BiRRTStarPlanner(SamplingPlanner):
    name = "birrtstar"

    def search(self, occ: Occupancy, scene: FrenetScene, s_end: float) -> Search:
        return birrt_star(occ, scene.ego.s, scene.ego.d, s_end, self.config, self.rng)
