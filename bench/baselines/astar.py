"""A* over a lattice of the drivable area (Hart, Nilsson, Raphael 1968).

The lattice: stations s_i = s0 + i·Δs at the planning knots (Δs and N of the Data Processor,
1 m and 100 by default), lateral levels d_j every `lateral_resolution` (0.25 m) across the
free range of the reference point. From a node at station i the moves go to every level at
station i+1 within |Δd| ≤ tan(max_heading)·Δs (π/4: ±1 m over 1 m, nine moves at 0.25 m) —
the forward half of an 8-connected grid, refined laterally. A move is allowed when its straight
segment stays in free cells of the inflated obstacle map (checked at half a cell). The first
move leaves the ego's own (s0, d0), off the lattice.

Edge cost: length + deviation_weight·∫|d| ds; heuristic h = (N−1−i)·Δs, the remaining s, which
is admissible and consistent since every move advances Δs with length ≥ Δs. The goal is any node
at the last station. If none is reachable, the path goes to the furthest station reached.
"""

from __future__ import annotations

import heapq

import numpy as np
from pydantic import Field

from bench.baselines.common import BaselineConfig, BaselinePlanner, Occupancy, Search, edge_cost
from common.model import FrenetScene


class AStarConfig(BaselineConfig):
    lateral_resolution: float = Field(0.25, gt=0, description="spacing of the lattice's lateral levels [m]")


class AStarPlanner(BaselinePlanner[AStarConfig]):
    name = "astar"

    @classmethod
    def default_config(cls) -> AStarConfig:
        return AStarConfig()

    def search(self, occ: Occupancy, scene: FrenetScene, s_end: float) -> Search:
        return astar(occ, scene.ego.s, scene.ego.d, scene.grid.ds, scene.grid.n, self.config)


def astar(occ: Occupancy, s0: float, d0: float, ds: float, n: int, config: AStarConfig) -> Search:
    """A* from (s0, d0) to the last of n stations Δs apart [m]; see the module docstring."""
    # levels on multiples of the resolution, so the reference d = 0 is one of them
    res = config.lateral_resolution
    levels = res * np.arange(np.ceil(occ.d_min / res - 1e-9), np.floor(occ.d_max / res + 1e-9) + 1)
    if levels.size == 0:
        return Search(s=np.array([s0]), d=np.array([d0]), complete=False, reached_s=s0, cost=0.0,
                      iterations=0, message="no free lateral range")
    m = int(np.floor(np.tan(config.max_heading) * ds / config.lateral_resolution + 1e-9))
    offsets = np.arange(-m, m + 1)
    stations = s0 + ds * np.arange(n, dtype=float)
    nl = levels.size
    w = config.deviation_weight

    # Every lattice move checked and costed at once: move (i, j, o) goes from (s_i, d_j) to (s_{i+1}, d_{j+o}).
    jj = np.arange(nl)[:, None] + offsets[None, :]
    ok_target = (jj >= 0) & (jj < nl)
    jt = np.clip(jj, 0, nl - 1)
    sa = np.broadcast_to(stations[1:-1, None, None], (n - 2, nl, offsets.size)) if n > 2 else np.empty((0, nl, 1))
    da = np.broadcast_to(levels[None, :, None], sa.shape)
    db = np.broadcast_to(levels[jt][None, :, :], sa.shape)
    free = occ.segments_free(sa, da, sa + ds, db) & ok_target[None]
    cost = edge_cost(sa, da, sa + ds, db, w)
    # the first move, from the ego's own d
    first_free = occ.segments_free(np.full(nl, s0), np.full(nl, d0), np.full(nl, s0 + ds), levels)
    first_free &= np.abs(levels - d0) <= np.tan(config.max_heading) * ds + 1e-9
    first_cost = edge_cost(s0, d0, s0 + ds, levels, w)

    g = np.full((n, nl), np.inf)
    parent = np.full((n, nl), -1, dtype=np.intp)
    closed = np.zeros((n, nl), dtype=bool)
    heap: list[tuple[float, float, int, int]] = []
    for j in np.flatnonzero(first_free).tolist():
        g[1, j] = first_cost[j]
        heapq.heappush(heap, (g[1, j] + (n - 2) * ds, g[1, j], 1, j))
    expanded = 0
    free_l, cost_l, jt_l = free.tolist(), cost.tolist(), jt.tolist()
    goal = None
    while heap:
        _, gc, i, j = heapq.heappop(heap)
        if closed[i, j]:
            continue
        closed[i, j] = True
        expanded += 1
        if i == n - 1:
            goal = (i, j)
            break
        row_free, row_cost, row_t = free_l[i - 1][j], cost_l[i - 1][j], jt_l[j]
        for o in range(offsets.size):
            if not row_free[o]:
                continue
            jn = row_t[o]
            gn = gc + row_cost[o]
            if gn < g[i + 1, jn]:
                g[i + 1, jn] = gn
                parent[i + 1, jn] = j
                heapq.heappush(heap, (gn + (n - 2 - i) * ds, gn, i + 1, jn))

    if goal is None:
        reached = np.flatnonzero(closed.any(axis=1))
        if reached.size == 0:
            return Search(s=np.array([s0]), d=np.array([d0]), complete=False, reached_s=s0, cost=0.0,
                          iterations=expanded, message="no free move from the ego")
        i = int(reached[-1])
        j = int(np.argmin(np.where(closed[i], g[i], np.inf)))
        goal = (i, j)
    i, j = goal
    total = float(g[i, j])
    idx = [j]
    for k in range(i, 1, -1):
        j = int(parent[k, j])
        idx.append(j)
    d = np.r_[d0, levels[idx[::-1]]]
    s = stations[: i + 1]
    complete = i == n - 1
    return Search(s=s, d=d, complete=complete, reached_s=float(s[-1]), cost=total, iterations=expanded,
                  message="" if complete else f"no lattice path past s = {s[-1]:.1f} m")
