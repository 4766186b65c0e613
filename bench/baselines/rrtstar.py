"""RRT* in the Frenet frame (Karaman & Frazzoli 2011), and the tree B-RRT* shares.

The space is the free range of the reference point over s ∈ [s0, s0 + (N−1)·Δs]: samples are
uniform there, with probability `goal_bias` the goal instead (the free d nearest the reference
at the horizon end). Each iteration: the nearest node that can reach the sample (edges advance
in s, |heading| ≤ max_heading), steer at most η towards it, check the straight edge against the
inflated obstacle map, choose the cheapest parent among the nodes within
r = min(γ·√(log n / n), η), γ = γ_factor · 2·√(3/2)·√(free area/π) (the bound of Karaman &
Frazzoli for d = 2), and rewire the near nodes ahead through the new one, pushing cost changes
down their subtrees. Cost: length + deviation_weight·∫|d| ds, as for A*.

After the fixed budget of `iterations` samples every node within η of the goal tries a
straight connection to it; the cheapest wins. Without one, the path goes to the furthest node.
Sampling is seeded: a planner built with the same seed repeats its run.
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import Field

from bench.baselines.common import (
    BaselineConfig,
    BaselinePlanner,
    Occupancy,
    Search,
    edge_cost,
    goal_point,
)
from common.frenet import ReferencePath
from common.model import FrenetScene, RoadLimits
from common.scenario import Vehicle
from services.bounds.config import BoundsConfig
from services.perception_proc.config import PerceptionConfig


class RRTStarConfig(BaselineConfig):
    iterations: int = Field(1000, ge=1, description="samples drawn per planning call [-]")
    step: float = Field(5.0, gt=0, description="steering distance η, also the largest rewiring radius [m]")
    goal_bias: float = Field(0.05, ge=0, le=1, description="probability of sampling the goal [-]")
    gamma_factor: float = Field(1.0, gt=0, description="rewiring constant γ over the Karaman–Frazzoli bound [-]")
    seed: int = Field(0, description="seed of the sampler [-]")


class Tree:
    """A tree of straight edges in (s, d); `sign` = +1 grows forward from its root (edges to
    larger s), −1 backward (a goal tree). `cost[i]` is the cost from the root to node i."""

    def __init__(self, s: float, d: float, sign: int, capacity: int, occ: Occupancy, config: RRTStarConfig):
        self.S = np.empty(capacity)
        self.D = np.empty(capacity)
        self.cost = np.empty(capacity)
        self.parent = np.full(capacity, -1, dtype=np.intp)
        self.children: list[list[int]] = [[] for _ in range(capacity)]
        self.S[0], self.D[0], self.cost[0] = s, d, 0.0
        self.n = 1
        self.sign = sign
        self.occ = occ
        self.config = config
        self.slope = math.tan(config.max_heading)
        self.gamma = config.gamma_factor * 2.0 * math.sqrt(1.5) * math.sqrt(max(occ.free_area, 1e-9) / math.pi)

    def radius(self) -> float:
        n = self.n + 1
        return min(self.gamma * math.sqrt(math.log(n) / n), self.config.step)

    def can_reach(self, s: float, d: float) -> np.ndarray:
        """Nodes from which an edge to (s, d) is allowed (direction and heading), as a mask."""
        ahead = self.sign * (s - self.S[: self.n])
        return (ahead > 1e-9) & (np.abs(d - self.D[: self.n]) <= self.slope * ahead + 1e-12)

    def reachable_from(self, s: float, d: float) -> np.ndarray:
        """Nodes an edge from (s, d) may go to."""
        ahead = self.sign * (self.S[: self.n] - s)
        return (ahead > 1e-9) & (np.abs(self.D[: self.n] - d) <= self.slope * ahead + 1e-12)

    def path_to_root(self, i: int) -> list[int]:
        out = [i]
        while self.parent[out[-1]] >= 0:
            out.append(int(self.parent[out[-1]]))
        return out

    def extend(self, s_rand: float, d_rand: float) -> int | None:
        """One RRT* extension towards a sample; the new node's index, or None."""
        n = self.n
        S, D = self.S[:n], self.D[:n]
        ahead = self.sign * (s_rand - S)
        if not (ahead > 1e-9).any():
            return None
        dist = np.where(ahead > 1e-9, np.hypot(s_rand - S, d_rand - D), np.inf)
        near_i = int(np.argmin(dist))
        ds, dd = s_rand - S[near_i], d_rand - D[near_i]
        length = math.hypot(ds, dd)
        if length > self.config.step:
            ds, dd = ds * self.config.step / length, dd * self.config.step / length
        if abs(dd) > self.slope * abs(ds):
            dd = math.copysign(self.slope * abs(ds), dd)
        if abs(ds) < 0.5 * self.occ.cell_s:
            return None
        s_new, d_new = float(S[near_i] + ds), float(D[near_i] + dd)
        if not self.occ.segments_free(S[near_i], D[near_i], s_new, d_new):
            return None
        r = self.radius()
        dist_new = np.hypot(S - s_new, D - d_new)
        within = dist_new <= r
        cand = np.flatnonzero((within & self.can_reach(s_new, d_new)) | (np.arange(n) == near_i))
        w = self.config.deviation_weight
        via = self.cost[cand] + edge_cost(S[cand], D[cand], s_new, d_new, w)
        order = np.argsort(via)
        cand, via = cand[order], via[order]
        free = self.occ.segments_free(S[cand], D[cand], s_new, d_new)
        if not free.any():
            return None
        k = int(np.argmax(free))
        parent, cost_new = int(cand[k]), float(via[k])
        rw = np.flatnonzero(within & self.reachable_from(s_new, d_new))
        i = n
        self.S[i], self.D[i], self.cost[i], self.parent[i] = s_new, d_new, cost_new, parent
        self.children[parent].append(i)
        self.n += 1
        # rewire: near nodes beyond the new one that get cheaper through it
        if rw.size:
            through = cost_new + edge_cost(s_new, d_new, S[rw], D[rw], w)
            better = through < self.cost[rw] - 1e-12
            rw, through = rw[better], through[better]
            if rw.size:
                ok = self.occ.segments_free(s_new, d_new, S[rw], D[rw])
                for q, c in zip(rw[ok].tolist(), through[ok].tolist()):
                    self._reparent(q, i, c)
        return i

    def _reparent(self, q: int, parent: int, cost: float) -> None:
        self.children[int(self.parent[q])].remove(q)
        self.parent[q] = parent
        self.children[parent].append(q)
        delta = cost - self.cost[q]
        stack = [q]
        while stack:
            k = stack.pop()
            self.cost[k] += delta
            stack.extend(self.children[k])


def rrt_star(occ: Occupancy, s0: float, d0: float, s_end: float, config: RRTStarConfig,
             rng: np.random.Generator) -> Search:
    """RRT* from (s0, d0) to the goal at the horizon end [m]; see the module docstring."""
    goal = goal_point(occ, s_end, s0)
    tree = Tree(s0, d0, +1, config.iterations + 1, occ, config)
    if goal is None:
        return Search(s=np.array([s0]), d=np.array([d0]), complete=False, reached_s=s0, cost=0.0,
                      iterations=0, message="no free column ahead")
    s_goal, d_goal = goal
    samples = rng.random((config.iterations, 3))
    for u_goal, u_s, u_d in samples.tolist():
        if u_goal < config.goal_bias:
            s_rand, d_rand = s_goal, d_goal
        else:
            s_rand, d_rand = s0 + u_s * (s_goal - s0), occ.d_min + u_d * (occ.d_max - occ.d_min)
        tree.extend(s_rand, d_rand)
    return _finish(tree, occ, s0, d0, s_goal, d_goal, s_end, config)


def _finish(tree: Tree, occ: Occupancy, s0: float, d0: float, s_goal: float, d_goal: float, s_end: float,
            config: RRTStarConfig) -> Search:
    n = tree.n
    S, D = tree.S[:n], tree.D[:n]
    close = np.flatnonzero(tree.can_reach(s_goal, d_goal) & (np.hypot(S - s_goal, D - d_goal) <= config.step))
    at_goal = np.flatnonzero((np.abs(S - s_goal) < 1e-9) & (np.abs(D - d_goal) < 1e-9))
    best, best_cost = None, math.inf
    if at_goal.size:
        best, best_cost = int(at_goal[np.argmin(tree.cost[at_goal])]), float(tree.cost[at_goal].min())
    if close.size:
        total = tree.cost[close] + edge_cost(S[close], D[close], s_goal, d_goal, config.deviation_weight)
        ok = occ.segments_free(S[close], D[close], s_goal, d_goal)
        if ok.any() and float(total[ok].min()) < best_cost:
            k = int(np.argmin(np.where(ok, total, np.inf)))
            best, best_cost = -1 - int(close[k]), float(total[k])
    if best is None:
        far = int(np.argmax(S))
        idx = tree.path_to_root(far)[::-1]
        return Search(s=S[idx], d=D[idx], complete=False, reached_s=float(S[far]), cost=float(tree.cost[far]),
                      iterations=config.iterations, message=f"no path to the goal within {config.iterations} samples")
    idx = tree.path_to_root(best if best >= 0 else -1 - best)[::-1]
    s, d = S[idx], D[idx]
    if best < 0:
        s, d = np.r_[s, s_goal], np.r_[d, d_goal]
    return Search(s=s, d=d, complete=s_goal >= s_end - 1e-9, reached_s=float(s[-1]), cost=best_cost,
                  iterations=config.iterations)


class SamplingPlanner(BaselinePlanner[RRTStarConfig]):
    """A baseline whose search draws from its own seeded generator (one stream per planner, over its calls)."""

    def __init__(self, config: RRTStarConfig, ego: Vehicle, ref: ReferencePath, road: RoadLimits,
                 perception_config: PerceptionConfig, bounds_config: BoundsConfig, *, seed: int | None = None):
        super().__init__(config, ego, ref, road, perception_config, bounds_config)
        self.rng = np.random.default_rng(config.seed if seed is None else seed)

    @classmethod
    def default_config(cls) -> RRTStarConfig:
        return RRTStarConfig()


class RRTStarPlanner(SamplingPlanner):
    name = "rrtstar"

    def search(self, occ: Occupancy, scene: FrenetScene, s_end: float) -> Search:
        return rrt_star(occ, scene.ego.s, scene.ego.d, s_end, self.config, self.rng)
