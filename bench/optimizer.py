"""`fcp bench optimizer`: Path Optimizer solve time per solver on randomized corridors.

Each case is one randomized paper_comparative scenario (its randomize block, a seeded rng) with
the ego driven along its own plans to a random s, so corridors, risk rows and the warm start are
what a running planner sees: the measured call is the cycle 0.1 s after the one before it, with
that cycle's path as `previous`. Every solver solves the same problems, case by case, in one
thread; each call is timed around `solve` (input checks included). The same problems without a
previous path are timed too ("cold"). The plot is the runtime histogram of the paper's Fig. 8.

Beside them, a corpus of hard corridors (`hard_corpus`: closed, narrow, out of reach, crossed by predicted cars,
curved; `--hard` cases of each kind) is solved by the solver as the stage deploys it (`make_solver`: the SQP within
its work budget, the IPOPT backup) and by IPOPT: timings per kind (p50, p99, max against the deadline), statuses,
and the SQP's cost against IPOPT's where IPOPT has a drivable optimum (p50 and max relative gap); and once more as
on the car (`on_car`: the node's thread CPU clock passed, so `time_budget` is a deadline as well).
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from bench.harness import SCENARIOS, percentiles, rerun_single_threaded, single_threaded
from common import strict_json
from common.model import Corridor, EgoFrenet, PathStatus
from common.scenario import Scenario
from composition.config import PlannerConfig
from composition.pipeline import Planner
from services.bounds import core as bounds
from services.decision import core as decision
from services.optimizer import core as optimizer
from services.optimizer.core import Budget, FrenetSolution, PathProblem, PathSolver
from services.perception_proc import core as perception
from simulation.world import World

REFERENCE = "ipopt"
CYCLE_S = 0.1
"""Time between the warm-start cycle and the measured one [s] (a 10 Hz planner)."""
JUMP_M = 10.0
"""Longest move of the ego along its plan between pre-roll cycles [m]."""


def register_bench(verbs: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = verbs.add_parser("optimizer", help="PO solve time per solver on randomized corridors (Fig. 8)")
    p.add_argument("--n", type=int, default=1000, help="number of randomized scenarios")
    p.add_argument("--horizon", type=int, default=100, help="knots N of the corridor")
    p.add_argument("--scenario", default=str(SCENARIOS / "paper_comparative.json"), help="scenario JSON")
    p.add_argument("--seed", type=int, default=0, help="seed of the randomization")
    p.add_argument("--solvers", default="ipopt,sqp", help="comma-separated PathSolver names")
    p.add_argument("--fast", default="sqp", help="the solver compared against ipopt")
    p.add_argument("--hard", type=int, default=40, help="cases of each kind in the hard corpus (0: none)")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.add_argument("--plot", metavar="PNG", help="write the runtime histogram")
    p.set_defaults(run=run)


@dataclass(frozen=True)
class Case:
    """One measured PO call: the problem of a running planner (warm) and the same without `previous`."""

    trial: int
    s: float
    problem: PathProblem

    @property
    def cold(self) -> PathProblem:
        return replace(self.problem, previous=None)


def _cycle_problem(planner: Planner, world: World) -> PathProblem:
    """The PO problem of the planner's next cycle (the stages of Planner.step up to PO)."""
    objects = world.perceive(noise=False)
    ego = world.ego_state()
    scene = perception.process(objects, ego, planner.ref, planner.road, planner.config.perception)
    partition = planner.policy.partition(scene, planner.ego)
    corridor = bounds.corridor(scene, partition, planner.ego, planner.config.bounds)
    return optimizer.path_problem(scene, partition, corridor, planner.ref, planner.previous, planner.ego)


def _drive(world: World, planner: Planner, jump: float, speed: float) -> None:
    """Move the ego `jump` metres along its last plan and the world by the time that takes."""
    world.step(jump / speed)
    path = planner.previous
    if path is None:
        return
    s_to = float(path.s[0]) + jump
    x, y = np.interp(s_to, path.s, path.x), np.interp(s_to, path.s, path.y)
    yaw = np.interp(s_to, path.s, np.unwrap(path.yaw))
    world.car.state = replace(world.car.state, x=float(x), y=float(y), yaw=float(yaw), speed=speed, steer=0.0)


def make_cases(scenario: Scenario, n: int, horizon: int, seed: int, config: PlannerConfig | None = None) -> list[Case]:
    """n cases: a randomized scenario each, the ego driven along its plans to s ~ U(start, goal).

    The pre-roll moves up to JUMP_M per cycle; the last move is one 0.1 s cycle at cruise speed,
    so the measured problem's `previous` is the plan a 10 Hz planner would warm-start from.
    """
    rng = np.random.default_rng(seed)
    base = config or PlannerConfig.for_vehicle(scenario.ego.vehicle)
    base = base.model_copy(update={"perception": base.perception.model_copy(update={"horizon": horizon})})
    planner = Planner.for_scenario(scenario, base)  # the route is not randomized: one solver build
    cases = []
    for trial in range(n):
        sc = scenario.randomized(rng)
        world = World(sc)
        planner.previous = None
        planner.policy = decision.make_policy(base.decision, None)
        speed = max(sc.ego.cruise_speed, 0.5)
        last = speed * CYCLE_S
        s = start = sc.ego.start.s
        target = float(rng.uniform(start + last, max(sc.goal.s, start + 2 * last)))
        while s < target - 1e-9:
            planner.step(world.perceive(noise=False), world.ego_state())
            remaining = target - s
            jump = last if remaining <= last + 1e-9 else min(JUMP_M, remaining - last)
            _drive(world, planner, jump, speed)
            s += jump
        problem = _cycle_problem(planner, world)
        cases.append(Case(trial, float(problem.ego.s), problem))
    return cases


@dataclass(frozen=True)
class Timed:
    ms: float
    solution: FrenetSolution
    units: int = 0  # the work budget's units the call spent (0: not counted)
    cpu_ms: float = 0.0  # its CPU time (this thread's): the wall time without a busy machine's waits


def _time(solver: PathSolver, problem: PathProblem, budget: Budget | None = None) -> Timed:
    t0, c0 = time.perf_counter(), time.thread_time()
    sol = solver.solve(problem if budget is None else replace(problem, budget=budget))
    return Timed(1e3 * (time.perf_counter() - t0), sol, 0 if budget is None else budget.spent,
                 1e3 * (time.thread_time() - c0))


def work_to_time(timed: list[Timed], work_budget: int) -> dict[str, Any]:
    """How the work budget maps to time on this machine: the units the calls spent (p50/p99/max), how many
    spent it all, the time per unit [ms] over the calls of at least 10 units (p50/p99/max), wall and CPU, and
    what a whole budget takes at those rates [ms]."""
    units = np.array([t.units for t in timed], dtype=float)
    busy = [t for t in timed if t.units >= 10]
    out: dict[str, Any] = {"work_budget": work_budget, "calls": len(timed),
                 "units_p50": float(np.median(units)) if units.size else math.nan,
                 "units_p99": float(np.percentile(units, 99)) if units.size else math.nan,
                 "units_max": float(units.max()) if units.size else math.nan,
                 "spent_all": int(np.sum(units >= work_budget))}
    for clock in ("wall", "cpu"):
        per = np.array([(t.ms if clock == "wall" else t.cpu_ms) / t.units for t in busy]) if busy else np.full(1, np.nan)
        p50, p99 = (float(np.percentile(per, q)) for q in (50, 99))
        out[clock] = {"ms_per_unit_p50": p50, "ms_per_unit_p99": p99, "ms_per_unit_max": float(per.max()),
                      "budget_ms_p50": work_budget * p50, "budget_ms_p99": work_budget * p99}
    return out


def measure(cases: list[Case], solvers: dict[str, PathSolver], cold: bool = False) -> dict[str, list[Timed]]:
    """Every solver on every case, interleaved case by case so load changes hit all alike."""
    out: dict[str, list[Timed]] = {name: [] for name in solvers}
    if cases:  # first calls pay for lazy initialisation
        for solver in solvers.values():
            solver.solve(cases[0].cold if cold else cases[0].problem)
    for case in cases:
        problem = case.cold if cold else case.problem
        for name, solver in solvers.items():
            out[name].append(_time(solver, problem))
    return out


def _failed(t: Timed) -> bool:
    return t.solution.status is PathStatus.FALLBACK


def summarize(runs: dict[str, list[Timed]], fast: str) -> dict[str, Any]:
    """Per-solver timing percentiles and failures, and the fast solver against the reference."""
    solvers = {}
    for name, timed in runs.items():
        stats = percentiles([t.ms for t in timed])
        stats["failures"] = sum(_failed(t) for t in timed)
        stats["slacked"] = sum(t.solution.status is PathStatus.SLACKED for t in timed)
        stats["mean_iterations"] = float(np.mean([t.solution.iterations for t in timed])) if timed else 0.0
        solvers[name] = stats
    out: dict[str, Any] = {"solvers": solvers, "reference": REFERENCE, "fast": fast}
    if REFERENCE in runs and fast in runs and fast != REFERENCE:
        ref, fst = runs[REFERENCE], runs[fast]
        both = [(r, f) for r, f in zip(ref, fst, strict=True) if not _failed(r) and not _failed(f)]
        dd = [float(np.max(np.abs(r.solution.d - f.solution.d))) for r, f in both]
        out["speedup_p50"] = solvers[REFERENCE]["p50_ms"] / solvers[fast]["p50_ms"]
        out["speedup_max"] = solvers[REFERENCE]["max_ms"] / solvers[fast]["max_ms"]
        out["max_abs_dd"] = max(dd, default=0.0)
        out["p99_abs_dd"] = float(np.percentile(dd, 99)) if dd else 0.0
        out["fast_failures_where_reference_ok"] = sum(_failed(f) and not _failed(r) for r, f in zip(ref, fst))
        out["status_mismatches"] = sum(r.solution.status is not f.solution.status for r, f in zip(ref, fst))
    return out


def plot(runs: dict[str, list[Timed]], path: str, title: str) -> None:
    """Runtime histogram per solver on log-spaced bins (the paper's Fig. 8)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    every = np.concatenate([[t.ms for t in timed] for timed in runs.values()])
    bins = np.geomspace(max(every.min() * 0.9, 1e-3), every.max() * 1.1, 60).tolist()  # Axes.hist: a list (its stub takes no array)
    fig, ax = plt.subplots(figsize=(7, 4))
    for name, timed in runs.items():
        ms = np.array([t.ms for t in timed])
        ax.hist(ms, bins=bins, alpha=0.6, label=f"{name}: p50 {np.median(ms):.2f} ms, max {ms.max():.2f} ms")
    ax.set_xscale("log")
    ax.set_xlabel("PO solve time [ms]")
    ax.set_ylabel("count")
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _argv(args: argparse.Namespace) -> list[str]:
    argv = ["bench", "optimizer", "--n", str(args.n), "--horizon", str(args.horizon), "--scenario", args.scenario,
            "--seed", str(args.seed), "--solvers", args.solvers, "--fast", args.fast, "--hard", str(args.hard)]
    return argv + (["--json"] if args.json else []) + (["--plot", args.plot] if args.plot else [])


def run(args: argparse.Namespace) -> int:
    from common.usage import UsageError, scenario_arg

    if not single_threaded():
        return rerun_single_threaded(_argv(args))
    names = [s for s in args.solvers.split(",") if s]
    unknown = sorted(set(names) - set(optimizer.SOLVERS))
    if unknown:
        raise UsageError(f"unknown solvers {unknown}; known: {sorted(optimizer.SOLVERS)}")
    if args.n < 1 or args.horizon < 3 or args.hard < 0:
        raise UsageError("need --n ≥ 1, --horizon ≥ 3 and --hard ≥ 0")
    scenario = scenario_arg(args.scenario)
    config = PlannerConfig.for_vehicle(scenario.ego.vehicle)
    t0 = time.perf_counter()
    cases = make_cases(scenario, args.n, args.horizon, args.seed, config)
    ego = Planner.for_scenario(scenario, config).ego
    ds = config.perception.ds
    solvers = {name: optimizer.SOLVERS[name](config.optimizer, ego, args.horizon, ds) for name in names}
    warm = measure(cases, solvers)
    cold = measure(cases, solvers, cold=True)
    out = {"n": args.n, "horizon": args.horizon, "scenario": scenario.name, "seed": args.seed,
           "threads": 1, **summarize(warm, args.fast), "cold": summarize(cold, args.fast),
           "setup_s": time.perf_counter() - t0, "deadline_ms": 1e3 * config.optimizer.time_budget}
    if args.hard:
        corpus = hard_corpus(args.hard, args.horizon, args.seed, ds)
        deployed = optimizer.make_solver(config.optimizer, ego, args.horizon, ds)
        out["hard"] = measure_hard(corpus, deployed, optimizer.SOLVERS[REFERENCE](config.optimizer, ego, args.horizon, ds))
        out["work"] = out["hard"].pop("work")
    if args.plot:
        plot(warm, args.plot, f"PO solve time, N={args.horizon}, {args.n} randomized {scenario.name}")
    if args.json:
        print(strict_json.dumps(out))
        return 0
    for label, block in (("warm", out), ("cold", out["cold"])):
        print(f"{label} (n={args.n}, N={args.horizon}):")
        for name, s in block["solvers"].items():
            print(f"  {name:8s} p50 {s['p50_ms']:7.3f}  p90 {s['p90_ms']:7.3f}  p99 {s['p99_ms']:7.3f}  "
                  f"max {s['max_ms']:7.3f} ms  failures {s['failures']}  iterations {s['mean_iterations']:.1f}")
        if "speedup_p50" in block:
            print(f"  speedup p50 {block['speedup_p50']:.1f}x  max |Δd| {block['max_abs_dd']:.2e} m  "
                  f"fast failures where reference ok {block['fast_failures_where_reference_ok']}")
    if "hard" in out:
        w = out["work"]
        print(f"work budget {w['work_budget']} units (QP passes and trial points) on the hard corpus: spent p50 "
              f"{w['units_p50']:.0f} p99 {w['units_p99']:.0f} max {w['units_max']:.0f}, all of it in {w['spent_all']} "
              f"of {w['calls']} calls; against the deadline {out['deadline_ms']:g} ms:")
        for clock in ("wall", "cpu"):
            c = w[clock]
            print(f"  {clock:4s} {c['ms_per_unit_p50']:.3f} / {c['ms_per_unit_p99']:.3f} / {c['ms_per_unit_max']:.3f} "
                  f"ms a unit (p50/p99/max): a whole budget {c['budget_ms_p50']:.1f} ms at p50, "
                  f"{c['budget_ms_p99']:.1f} ms at p99")
        print(f"hard corpus ({args.hard} of each kind, N={args.horizon}; deployed = the configured solver, "
              f"deadline {out['deadline_ms']:g} ms):")
        for name, b in [("all", out["hard"]["all"]), *out["hard"]["kinds"].items()]:
            d, r = b["deployed"], b["ipopt"]
            gap = "—" if b["gap_p50"] is None else f"{100 * b['gap_p50']:+.4f} % / {100 * b['gap_max']:+.4f} %"
            print(f"  {name:12s} deployed p50 {d['p50_ms']:7.3f} p99 {d['p99_ms']:7.3f} max {d['max_ms']:7.3f} ms "
                  f"(CPU max {d['cpu']['max_ms']:6.2f})  "
                  f"ipopt p50 {r['p50_ms']:7.3f} max {r['max_ms']:8.3f} ms  cost gap p50/max {gap}  "
                  f"worse >0.1 % {b['worse_than_0.1%']}  failed where ipopt drivable {b['failed_where_ipopt_drivable']}")
        print(f"on the car (the deadline on the thread's CPU clock as well, `--clock wall`), deadline "
              f"{out['deadline_ms']:g} ms:")
        for name, b in [("all", out["hard"]["all"]), *out["hard"]["kinds"].items()]:
            c = b["on_car"]
            print(f"  {name:12s} wall p50 {c['p50_ms']:7.3f} p99 {c['p99_ms']:7.3f} max {c['max_ms']:7.3f} ms  "
                  f"CPU p50 {c['cpu']['p50_ms']:6.2f} p99 {c['cpu']['p99_ms']:6.2f} max {c['cpu']['max_ms']:6.2f} ms  "
                  f"statuses {c['statuses']}")
    if args.plot:
        print(f"wrote {Path(args.plot)}")
    return 0


# -- the hard corpus -------------------------------------------------------------------------------------------
HARD_KINDS = ("closed", "narrow", "out_of_reach", "risk", "curved_risk")
"""The corpus's kinds of corridor: blocked from a knot on (a wall, a blocked obstacle), a lane narrowed to a few
decimetres by obstacle bumps, one the ego cannot reach (it is beside it, or it jumps sideways faster than the car
can steer), one crossed by predicted cars, and that on a curved road."""


@dataclass(frozen=True)
class HardCase:
    kind: str
    problem: PathProblem


def hard_corpus(n: int, horizon: int, seed: int, ds: float = 1.0) -> list[HardCase]:
    """n cases per kind (`HARD_KINDS`), seeded: corridors of the kinds a running planner meets least often and
    that cost a solver most, from the ego at s = 0 without a previous path (a cold start)."""
    rng = np.random.default_rng([seed, 34])
    s = np.arange(horizon, dtype=float) * ds
    cases = []
    for kind in HARD_KINDS:
        for _ in range(n):
            lb, ub = np.full(horizon, rng.uniform(-2.5, -0.8)) * ds, np.full(horizon, rng.uniform(0.8, 4.0)) * ds
            ego_d, ego_phi = rng.uniform(-0.5, 0.5) * ds, rng.uniform(-0.15, 0.15)
            blocked = np.zeros(horizon, dtype=bool)
            risk = np.empty((0, horizon))
            dpsi = np.zeros(horizon - 1)
            if kind == "closed":
                at = int(rng.integers(horizon // 5, horizon - 2))
                blocked[at:] = True
                lb[at:], ub[at:] = 1.0 * ds, -1.0 * ds  # wall to wall
            elif kind == "narrow":
                for _ in range(int(rng.integers(2, 5))):
                    a, length = int(rng.integers(3, horizon - 3)), int(rng.integers(3, 15))
                    centre, width = rng.uniform(-1.0, 2.0) * ds, rng.uniform(0.05, 0.4) * ds
                    lb[a : a + length] = np.maximum(lb[a : a + length], centre - 0.5 * width)
                    ub[a : a + length] = np.minimum(ub[a : a + length], centre + 0.5 * width)
                blocked = lb > ub
            elif kind == "out_of_reach":
                a, shift = int(rng.integers(1, 4)), rng.uniform(1.0, 3.0) * ds
                lb[a:], ub[a:] = lb[a:] + shift + (ub[a:] - lb[a:]) + 0.5 * ds, ub[a:] + shift + (ub[a:] - lb[a:]) + 2.0 * ds
            else:
                rows = []
                for _ in range(int(rng.integers(1, 4))):
                    a, length = int(rng.integers(2, horizon - 5)), int(rng.integers(5, 30))
                    k = np.arange(a, min(a + length, horizon))
                    row = np.full(horizon, np.nan)
                    row[k] = (rng.uniform(-1.0, 1.5) + rng.uniform(-0.06, 0.06) * (k - a)) * ds
                    rows.append(row)
                risk = np.array(rows)
                if kind == "curved_risk":
                    dpsi = np.full(horizon - 1, rng.choice([-1.0, 1.0]) * rng.uniform(0.02, 0.12) * ds)
            corridor = Corridor(s=s.copy(), d_lb=lb, d_ub=ub, blocked=blocked)
            cases.append(HardCase(kind, PathProblem(EgoFrenet(0.0, ego_d, ego_phi, 5.0), corridor, dpsi, risk_d=risk)))
    return cases


def measure_hard(cases: list[HardCase], deployed: PathSolver, reference: PathSolver) -> dict[str, Any]:
    """The deployed solver (as `make_solver` builds it: the SQP, its time budget and IPOPT backup) against IPOPT
    on the corpus: timings per kind and in all (p50/p99/max), statuses, and the SQP's cost against IPOPT's where
    IPOPT has a drivable optimum (not a FALLBACK), its relative gap (cost − IPOPT's)/IPOPT's."""
    deployed.solve(cases[0].problem)  # the first call pays for lazy initialisation
    reference.solve(cases[0].problem)
    rows, on_car = [], []
    for case in cases:
        fast = _time(deployed, case.problem, Budget.for_call(deployed.config))
        rows.append((case.kind, fast, _time(reference, case.problem)))
        # as on the car (`--clock wall`): the node passes its thread's CPU clock, and the deadline rules too
        on_car.append((case.kind, _time(deployed, case.problem, Budget.for_call(deployed.config, time.thread_time))))

    def block(subset: list[tuple[str, Timed, Timed]]) -> dict[str, Any]:
        gaps = [(f.solution.cost - r.solution.cost) / max(abs(r.solution.cost), 1e-12) for _, f, r in subset
                if r.solution.status is not PathStatus.FALLBACK and np.isfinite(f.solution.cost)]
        return {
            "cases": len(subset),
            "deployed": {**percentiles([f.ms for _, f, _ in subset]),
                         "cpu": percentiles([f.cpu_ms for _, f, _ in subset]),
                         "statuses": _statuses([f for _, f, _ in subset])},
            "ipopt": {**percentiles([r.ms for _, _, r in subset]), "statuses": _statuses([r for _, _, r in subset])},
            "compared": len(gaps),
            "gap_p50": float(np.median(gaps)) if gaps else None,
            "gap_max": float(np.max(gaps)) if gaps else None,
            "worse_than_0.1%": int(sum(g > 1e-3 for g in gaps)),
            "failed_where_ipopt_drivable": int(sum(r.solution.status is not PathStatus.FALLBACK
                                                   and not np.isfinite(f.solution.cost) for _, f, r in subset)),
        }

    def car(subset: list[tuple[str, Timed]]) -> dict[str, Any]:
        return {**percentiles([f.ms for _, f in subset]), "cpu": percentiles([f.cpu_ms for _, f in subset]),
                "statuses": _statuses([f for _, f in subset])}

    out = {"all": block(rows), "kinds": {k: block([r for r in rows if r[0] == k]) for k in HARD_KINDS},
           "work": work_to_time([f for _, f, _ in rows], deployed.config.work_budget)}
    out["all"]["on_car"] = car(on_car)
    for k in HARD_KINDS:
        out["kinds"][k]["on_car"] = car([r for r in on_car if r[0] == k])
    return out


def _statuses(timed: list[Timed]) -> dict[str, int]:
    out: dict[str, int] = {}
    for t in timed:
        out[t.solution.status.value] = out.get(t.solution.status.value, 0) + 1
    return out
