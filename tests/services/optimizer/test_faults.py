"""Optimizer faults: a solver that raises, one out of time, one that returns NaN, and a reference path
jump (the previous path from far away). Each cycle still yields a finite path; failures are flagged."""

from pathlib import Path

import numpy as np
import pytest

from common.model import PathStatus
from common.scenario import load_scenario
from composition.pipeline import Planner, PlannerConfig
from services.optimizer import core as optimizer
from simulation.world import World

SCENARIO = load_scenario(Path(__file__).parents[3] / "scenarios" / "paper_comparative.json")


def _inputs():
    world = World(SCENARIO)
    return world.perceive(np.random.default_rng(0), noise=False), world.ego_state()


def _finite(path) -> bool:
    return all(np.all(np.isfinite(a)) for a in (path.s, path.d, path.phi, path.x, path.y, path.yaw, path.kappa))


class Raising:
    name = "raising"
    ego = SCENARIO.ego.vehicle  # the PathSolver protocol's attributes

    def solve(self, problem):
        raise RuntimeError("solver crashed")


@pytest.mark.parametrize("previous", [False, True])
def test_a_raising_solver_gives_a_flagged_finite_fallback(previous):
    objects, ego = _inputs()
    planner = Planner.for_scenario(SCENARIO)
    first = planner.step(objects, ego)
    assert first.result.status is not PathStatus.FALLBACK
    planner.solver = Raising()
    if not previous:
        planner.previous = None
    r = planner.step(objects, ego).result
    assert r.status is PathStatus.FALLBACK
    assert "solver raised RuntimeError" in r.message
    assert ("previous path" in r.message) is previous
    assert _finite(r.path)
    if previous:  # the previous path, resampled: the ego keeps its plan
        np.testing.assert_allclose(r.path.d, np.interp(r.path.s, first.result.path.s, first.result.path.d), atol=1e-6)


def test_a_solver_out_of_time_is_flagged_fallback_with_its_time():
    objects, ego = _inputs()
    cfg = PlannerConfig.for_vehicle(SCENARIO.ego.vehicle)
    cfg = cfg.model_copy(update={"optimizer": cfg.optimizer.model_copy(update={"solver": "ipopt",
                                                                                "max_cpu_time": 1e-6})})
    r = Planner.for_scenario(SCENARIO, cfg).step(objects, ego).result
    assert r.status is PathStatus.FALLBACK
    assert "CpuTime" in r.message
    assert np.isfinite(r.solve_ms) and r.solve_ms >= 0.0
    assert _finite(r.path)
    print(f"ipopt out of time: solve {r.solve_ms:.2f} ms (limit 0.001 ms), fallback")


def test_a_reference_path_jump_keeps_the_cycle_finite():
    """The previous path lies 60 m ahead (a restarted world, a re-localised ego): it covers none of the
    new knots, and the solve starts from the ego again."""
    objects, ego = _inputs()
    planner = Planner.for_scenario(SCENARIO)
    planner.step(objects, ego)
    far = planner.previous
    planner.previous = type(far)(s=far.s + 60.0, d=far.d + 2.0, phi=far.phi, u=far.u, x=far.x + 60.0,
                                 y=far.y + 2.0, yaw=far.yaw, kappa=far.kappa)
    r = planner.step(objects, ego).result
    assert _finite(r.path)
    assert abs(r.path.d[0] - 0.0) < 0.5  # starts at the ego (d = 0), not on the old path
    assert r.status in (PathStatus.OPTIMAL, PathStatus.SLACKED, PathStatus.FALLBACK)


def test_fallback_solution_is_finite_for_degenerate_corridors():
    objects, ego = _inputs()
    planner = Planner.for_scenario(SCENARIO)
    out = planner.step(objects, ego)
    c = out.corridor
    bad = type(c)(s=c.s, d_lb=np.full_like(c.d_lb, 3.0), d_ub=np.full_like(c.d_ub, -3.0), blocked=np.ones_like(c.blocked))
    problem = optimizer.path_problem(out.scene, out.partition, bad, planner.ref, None)
    sol = optimizer.fallback_solution(problem, "x", "test")
    assert sol.status is PathStatus.FALLBACK
    assert np.all(np.isfinite(sol.d)) and np.all(np.isfinite(sol.phi)) and np.all(np.isfinite(sol.u))


def _step_corridor(k: int, d: float):
    """An open road whose lower bound steps up to `d` at knot k (from the ego at d = 0)."""
    from common.model import EgoState

    planner = Planner.for_scenario(SCENARIO)
    out = planner.step([], EgoState(x=0.0, y=0.0, yaw=0.0, speed=5.0, steer=0.0, accel=0.0, stamp=0.0))
    c = out.corridor
    lb, ub = np.full_like(c.d_lb, -2.0), np.full_like(c.d_ub, 5.0)
    lb[k:] = d
    step = type(c)(s=c.s, d_lb=lb, d_ub=ub, blocked=np.zeros_like(c.blocked))
    return planner, optimizer.plan_path(planner.solver, out.scene, out.partition, step, planner.ref, None)


def test_a_corridor_just_out_of_reach_is_slacked_and_one_far_out_is_a_fallback():
    planner, slacked = _step_corridor(1, 0.5)  # beyond what one knot of steering reaches, within ᾱ
    assert slacked.status is PathStatus.SLACKED
    assert 0.0 < slacked.max_slack <= planner.config.optimizer.alpha_max + 1e-9
    assert _finite(slacked.path)
    _, far = _step_corridor(1, 2.0)  # more than ᾱ out of reach: infeasible, not driven past knot 1
    assert far.status is PathStatus.FALLBACK and "leaves the corridor" in far.message
    assert far.stop_s == far.path.s[1]
    assert _finite(far.path)


def test_a_non_finite_solution_becomes_a_flagged_fallback_and_still_travels_on_the_wire():
    from common.codec import decode, encode
    from common.messages import Header, LocalPathMsg

    objects, ego = _inputs()
    planner = Planner.for_scenario(SCENARIO)
    solver = planner.solver = planner.solver.primary  # the SQP alone: its IPOPT backup would mend the NaN
    inner = solver._solve

    def nan_solve(problem, data):  # the numerics leave a NaN: the guard must catch it
        sol = inner(problem, data)
        return type(sol)(**{**sol.__dict__, "d": np.full_like(sol.d, np.nan)})

    solver._solve = nan_solve
    r = planner.step(objects, ego).result
    assert r.status is PathStatus.FALLBACK and "non-finite" in r.message
    assert _finite(r.path)
    msg = LocalPathMsg.from_result(r, Header(stamp_ns=1, seq=0, source="t", cycle=3), stop_s=None, governor="g", epoch=1)
    back = decode(encode(msg), LocalPathMsg)
    assert back.cost is None and back.status == "fallback"
