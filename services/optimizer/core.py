"""Path Optimizer (PO) stage, paper Sec. III-D: a corridor and the scene in, a map-frame path out.

The NLP and its shared pieces are in `problem.py`, `budget.py` and `outcome.py`, the solvers in `ipopt.py` and
`sqp/`, and `solvers.py` picks one (`make_solver`, with IPOPT as the SQP's backup); this module builds each call's
problem (ū from the reference, risk rows from the scene), holds static risk obstacles on their side, pulls the
road edges in by the ego's yaw, and maps the result to the map frame. Pure: numpy/casadi in, a `PathResult` out.
The names the stage's users need are re-exported here (`__all__`).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from common.frenet import ReferencePath, wrap_angle
from common.model import (
    Array,
    Corridor,
    FrenetObstacle,
    FrenetScene,
    Partition,
    Path,
    PathResult,
    PathStatus,
)
from common.scenario import Vehicle
from services.bounds import core as bounds
from services.bounds.config import BoundsConfig
from services.optimizer.budget import Budget, Clock
from services.optimizer.config import OptimizerConfig
from services.optimizer.ipopt import (
    IpoptPathSolver,
)
from services.optimizer.outcome import fallback_solution
from services.optimizer.problem import (
    SLACK_TOL,
    FrenetSolution,
    PathProblem,
    PathSolver,
)
from services.optimizer.solvers import SOLVERS, make_solver
from services.optimizer.sqp.solver import (
    SqpPathSolver,
)

__all__ = [
    "SLACK_TOL",
    "SOLVERS",
    "Budget",
    "Clock",
    "FrenetSolution",
    "IpoptPathSolver",
    "PathProblem",
    "PathSolver",
    "SqpPathSolver",
    "fallback_solution",
    "make_solver",
]


# -- the stage --------------------------------------------------------------------------------
def to_map(s: Array, d: Array, phi: Array, u: Array, ref: ReferencePath) -> Path:
    """A Frenet path with its map-frame x, y [m], yaw [rad] and geometric curvature κ [1/m].

    κ is dθ/dl of the knot polyline: the heading change of consecutive segments over the mean of
    their lengths at interior knots, copied from the neighbour at both ends.
    """
    s, d, phi, u = (np.asarray(a, dtype=float) for a in (s, d, phi, u))
    xy = ref.to_cartesian(s, d)
    yaw = ref.map_yaw(phi, s)
    seg = np.diff(xy, axis=0)
    kappa = np.zeros(len(s))
    if len(s) >= 3:
        theta = np.arctan2(seg[:, 1], seg[:, 0])
        length = np.linalg.norm(seg, axis=1)
        mean_len = 0.5 * (length[1:] + length[:-1])
        kappa[1:-1] = wrap_angle(np.diff(theta)) / np.where(mean_len > 1e-12, mean_len, np.inf)
        kappa[0], kappa[-1] = kappa[1], kappa[-2]
    return Path(s=s, d=d, phi=phi, u=u, x=xy[:, 0], y=xy[:, 1], yaw=yaw, kappa=kappa)


def risk_rows(scene: FrenetScene, partition: Partition, s: Array, ego: Vehicle | None = None) -> Array:
    """Risk rows d̂_ik [m] at knots s (NaN = no weight): each dynamic obstacle's prediction,
    then each static obstacle the Decision Governor left as a risk, at its centre d over its s-span.

    A vehicle going the ego's way (`FrenetObstacle.goes_along`) weighs only at the knots where the ego, at its
    present speed, is alongside it (`_alongside_rows`), and not at all with its centre behind the
    ego's (the tracker does not stop for a follower either); every other mover at each knot its prediction
    reaches (the DP's d̂_k). A lead car at the ego's speed, or a faster one closing from behind,
    would otherwise push the path sideways over the whole stretch its prediction sweeps, although
    the ego never meets it there, and the speed planner then slows for that swerve's curvature.
    """
    n = len(s)
    rows: list[Array] = []
    half_ego = 0.0 if ego is None else 0.5 * ego.length
    for ob in scene.dynamic:
        if ob.goes_along and ob.prediction is not None and len(ob.prediction):
            if ob.s >= scene.ego.s:  # a follower is not the ego's to avoid: a swerve would only slow it
                rows.append(_alongside_rows(ob, scene.ego.s, scene.ego.speed, half_ego, s))
            continue
        if ob.predicted_d is None:
            continue
        row = np.full(n, np.nan)
        pred = np.asarray(ob.predicted_d, dtype=float)[:n]
        row[: len(pred)] = pred
        rows.append(row)
    risky = set(partition.risk)
    for ob in scene.static:
        if ob.id in risky and len(ob.points):
            rows.append(np.where((s >= ob.s_min) & (s <= ob.s_max), ob.d, np.nan))
    return np.array(rows) if rows else np.empty((0, n))


def _alongside_rows(ob: FrenetObstacle, s_ego: float, v_ego: float, half_ego: float, s: Array) -> Array:
    """d̂_k [m] at the knots s_k where the ego, reaching s_k at t_k = (s_k − s_ego)/v_ego [s], overlaps
    the obstacle along s there (centres within its buffered half-length + half_ego [m]); NaN elsewhere,
    past the prediction's end and for an ego at rest."""
    row = np.full(len(s), np.nan)
    if v_ego <= 1e-3:
        return row
    pred = np.asarray(ob.prediction, dtype=float)
    t_k = (np.asarray(s, dtype=float) - s_ego) / v_ego
    known = (t_k >= pred[0, 0]) & (t_k <= pred[-1, 0])
    s_ob = np.interp(t_k, pred[:, 0], pred[:, 1])
    half = 0.5 * float(np.ptp(ob.outline[:, 0])) + half_ego
    meet = known & (np.abs(s_ob - s) <= half)
    row[meet] = np.interp(t_k[meet], pred[:, 0], pred[:, 2])
    return row


def path_problem(
    scene: FrenetScene, partition: Partition, corridor: Corridor, ref: ReferencePath, previous: Path | None = None,
    ego: Vehicle | None = None,
) -> PathProblem:
    """The PO call of a cycle: ū from the reference at the corridor's knots, risk rows from the scene
    (`risk_rows`; `ego` gives the ego's length for a vehicle going its way)."""
    s = np.asarray(corridor.s, dtype=float)
    return PathProblem(
        ego=scene.ego,
        corridor=corridor,
        delta_psi_ref=ref.heading_changes(s),
        risk_d=risk_rows(scene, partition, s, ego),
        previous=previous,
    )


def plan_path(
    solver: PathSolver,
    scene: FrenetScene,
    partition: Partition,
    corridor: Corridor,
    ref: ReferencePath,
    previous: Path | None = None,
    bounds_config: BoundsConfig | None = None,
    clock: Clock | None = None,
) -> PathResult:
    """The PO stage: ū from the reference, risk rows from the scene, a solve, map-frame path.

    A static obstacle the Decision Governor left as a risk is never driven through: after the
    first solve it bounds the corridor (Algorithm 1, `bounds_config`) on the side the path
    passes it, and the path is solved again in that corridor from the first one
    (`hold_risk_sides`), within what the first left of the cycle's `Budget` (the solver's work budget; with a
    `clock`, where real time rules, its time budget on that clock too). Risk rows beyond the solver's M keep the nearest to the ego. Never raises for a solver
    failure: the result is then FALLBACK with a safe path and the reason in `message`; on a blocked
    corridor it is BLOCKED with `stop_s` (or FALLBACK with `stop_s`). A path whose map-frame curvature
    exceeds the vehicle's max_curvature at a knot (`curvature_stop`) is a FALLBACK stopped before it.
    """
    budget = Budget.for_call(_config_of(solver), clock)
    bounds_config = bounds_config or BoundsConfig()
    corridor = road_heading_allowance(scene, corridor, previous, solver.ego, bounds_config)
    problem = path_problem(scene, partition, corridor, ref, previous, solver.ego)
    problem = replace(problem, budget=budget)
    sol = _guarded(solver, problem)
    if sol.status is not PathStatus.FALLBACK and partition.risk:
        held = hold_risk_sides(scene, partition, corridor, sol, solver.ego, bounds_config)
        if held is not corridor:
            held = road_heading_allowance(scene, held, previous, solver.ego, bounds_config)
            again = _guarded(solver, replace(problem, corridor=held, start=sol))
            sol = replace(again, solve_ms=sol.solve_ms + again.solve_ms, iterations=sol.iterations + again.iterations,
                          message=f"{again.message}; risk obstacles held on their side")
    path = to_map(sol.s, sol.d, sol.phi, sol.u, ref)
    status, stop_s, message = sol.status, sol.stop_s, sol.message
    bend = curvature_stop(path, solver.ego.max_curvature)
    if bend is not None:
        status, stop_s = PathStatus.FALLBACK, min(bend, stop_s) if stop_s is not None else bend
        message += f"; curvature above the car's {solver.ego.max_curvature:.3g} 1/m at s = {bend:.2f} m"
    return PathResult(
        status=status,
        path=path,
        cost=sol.cost,
        iterations=sol.iterations,
        solve_ms=sol.solve_ms,
        max_slack=sol.max_slack,
        solver=sol.solver,
        message=message,
        stop_s=stop_s,
    )


KAPPA_TOL = 1e-6
"""Relative excess of a path's |κ| over the vehicle's max_curvature that still counts as within it [-]."""


def curvature_stop(path: Path, max_curvature: float) -> float | None:
    """s of the first knot where the map path bends harder than `max_curvature` [1/m] allows (the car could
    not follow it), None when it never does."""
    over = np.flatnonzero(np.abs(path.kappa) > max_curvature * (1.0 + KAPPA_TOL))
    return None if over.size == 0 else float(path.s[over[0]])


def _config_of(solver: PathSolver) -> OptimizerConfig:
    """The solver's config (a stand-in solver without one: the default)."""
    config = getattr(solver, "config", None)
    return config if isinstance(config, OptimizerConfig) else OptimizerConfig()


def road_heading_allowance(scene: FrenetScene, corridor: Corridor, previous: Path | None, ego: Vehicle,
                           config: BoundsConfig) -> Corridor:
    """The corridor with its road-edge bounds pulled in by the ego's yaw: a car at heading φ to the
    path reaches ℓ/2·|sin φ| [m] further sideways with its corners than its half width. φ per knot is
    the previous path's at the same s (the path changes little from one cycle to the next), so this
    is the corner constraint linearised across cycles; obstacle bounds keep their safety buffers and
    are left alone. Knot 0 (the ego's own state) is unchanged, no open knot is closed, and a blocked
    (inverted) knot stays as it was."""
    if previous is None or len(previous.s) < 2:
        return corridor
    half = 0.5 * ego.width + config.ego_margin
    road_right, road_left = scene.road.at(corridor.s)
    road_lb = road_right + config.road_margin + half
    road_ub = road_left - config.road_margin - half
    reach = 0.5 * ego.length * np.abs(np.sin(np.interp(corridor.s, previous.s, previous.phi)))
    reach[0] = 0.0
    d_lb, d_ub = np.asarray(corridor.d_lb, dtype=float), np.asarray(corridor.d_ub, dtype=float)
    ub = np.maximum(np.minimum(d_ub, road_ub - reach), np.minimum(d_lb, d_ub))
    lb = np.minimum(np.maximum(d_lb, road_lb + reach), np.maximum(ub, d_lb))
    if np.array_equal(lb, d_lb) and np.array_equal(ub, d_ub):
        return corridor
    return replace(corridor, d_lb=lb, d_ub=ub)


def _guarded(solver: PathSolver, problem: PathProblem) -> FrenetSolution:
    try:
        return solver.solve(problem)
    except Exception as err:  # noqa: BLE001 — a PathSolver must not raise; guard anyway
        return fallback_solution(problem, getattr(solver, "name", "?"), f"solver raised {type(err).__name__}: {err}")


def hold_risk_sides(
    scene: FrenetScene, partition: Partition, corridor: Corridor, sol: FrenetSolution, ego: Vehicle,
    bounds_config: BoundsConfig,
) -> Corridor:
    """The corridor with every static risk obstacle of `partition` bounding it on the side `sol`
    passes it (its mean d over the obstacle's s-span against the obstacle's centre d): from
    below when the path is to its left, as the Boundary Generator bounds an 𝒪^lb obstacle, so
    the clearance from its inflated outline is the one every bounded obstacle gets. Where that
    side does not fit (the corridor closes) the other side is taken if it fits; if neither
    does, the knots are blocked and the result BLOCKED before them. Returns `corridor` itself
    when no risk obstacle lies on the knots.
    """
    static = {o.id: o for o in scene.static}
    lower: list[str] = []
    upper: list[str] = []
    for oid in partition.risk:
        ob = static.get(oid)
        if ob is None or not len(ob.points):
            continue
        beside = (sol.s >= ob.s_min) & (sol.s <= ob.s_max)
        if not beside.any():
            continue
        left = float(np.mean(sol.d[beside])) >= ob.d
        first, second = (lower, upper) if left else (upper, lower)
        first.append(oid)
        if _held(scene, corridor, lower, upper, ego, bounds_config).blocked.sum() > corridor.blocked.sum():
            first.pop()
            second.append(oid)
            if _held(scene, corridor, lower, upper, ego, bounds_config).blocked.sum() > corridor.blocked.sum():
                second.pop()
                first.append(oid)  # neither side fits: the corridor closes here, the result is BLOCKED
    if not lower and not upper:
        return corridor
    return _held(scene, corridor, lower, upper, ego, bounds_config)


def _held(scene: FrenetScene, corridor: Corridor, lower: list[str], upper: list[str], ego: Vehicle,
          bounds_config: BoundsConfig) -> Corridor:
    """`corridor` narrowed by the bounds of the `lower`/`upper` obstacles (Algorithm 1)."""
    extra = bounds.corridor(scene, Partition(tuple(lower), tuple(upper), (), (), "risk-held"), ego, bounds_config)
    lb, ub = extra.d_lb, extra.d_ub
    if extra.s.shape != corridor.s.shape or not np.allclose(extra.s, corridor.s):
        lb, ub = np.interp(corridor.s, extra.s, lb), np.interp(corridor.s, extra.s, ub)
    d_lb, d_ub = np.maximum(corridor.d_lb, lb), np.minimum(corridor.d_ub, ub)
    return Corridor(s=corridor.s, d_lb=d_lb, d_ub=d_ub, blocked=corridor.blocked | (d_lb > d_ub))

