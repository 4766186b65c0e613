"""`fcp bench commonroad`: FCP and CommonRoad's reactive planner on CommonRoad scenarios, scored by CommonRoad.

Both planners drive each scenario's planning problems in one process, headless, and each driven
trajectory is written as a CommonRoad solution and judged by commonroad-drivability-checker
(`common.commonroad.check_solution`): goal reached, collision, valid, cost. Plan time is the wall time
of one planning cycle [ms] (FCP: DP→DG→BG→PO; reactive: one `ReactivePlanner.plan()`), comfort the
largest |jerk| of the driven speed at the scenario's time step [m/s³].

- FCP runs in `composition.closed_loop` (perception at 1/dt, the tracker at 50 Hz, the simulated
  kinematic bicycle, obstacles following their CommonRoad trajectories), once per prediction asked for
  (`cv`: constant velocity from each frame; `recorded`: the obstacles' recorded futures, what the reactive
  planner plans with, so planner quality and prediction quality can be told apart); with `Trials`, each
  scenario is driven once per decision policy and seed, under perception noise of the given σ (the reactive
  planner reads the scenario's exact future, so it is driven once).
- Every planning problem of a file is driven, and the file's one solution holds them all (CommonRoad's checker
  rejects a solution that leaves one out).
- A file one planner cannot drive (no route, a conversion refused, a traceback) is a row with its `error`; the
  bench goes on with the next. Each FCP row says in one line why its solution is not valid (`why`).
- The reactive planner (commonroad-reactive-planner 2025.1, a Werling-style sampling planner) runs its
  own re-planning loop through its API as its examples do: it plans every `replanning_frequency`
  steps and the ego moves along the planned trajectory, step by step, on the same reference path FCP
  gets (the route planner's, extended at both ends: the ramp's as shipped crashes its projection).

Needs the `[commonroad]` extra (commonroad-reactive-planner for `reactive`).
"""

from __future__ import annotations

import logging
import math
import tempfile
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from bench.runs import Progress
from common.metrics import CommonRoadVerdict

PLANNERS = ("fcp", "reactive")
PREDICTIONS = ("cv", "recorded")  # FCP's (`--prediction`); the reactive planner plans with the recorded futures


class Row(CommonRoadVerdict):
    """One planner on one scenario: CommonRoad's verdict on its solution (the `fcp sim --solution` report's
    `commonroad` block; `message` also says why a run ended early), its plan times and the drive's own figures."""

    scenario: str = Field(description="the CommonRoad file's name")
    planner: str = Field(description="fcp or reactive")
    prediction: str = Field("recorded", description="what the planner predicted the other road users with: cv "
                            "(FCP at constant velocity) or recorded (their recorded futures: FCP's oracle option, "
                            "and the reactive planner always)")
    policy: str | None = Field(None, description="FCP's decision policy; null: its default (and the reactive planner)")
    seed: int = Field(0, description="the seed of the perception noise [-]")
    cycles: int = Field(description="planning cycles run [-]")
    plan_ms_p50: float | None = Field(description="median wall time of one planning cycle [ms]; null: none ran")
    plan_ms_max: float | None = Field(description="largest wall time of one planning cycle [ms]; null: none ran")
    max_abs_jerk: float | None = Field(description="largest |jerk| of the driven speed at the scenario's dt "
                                       "[m/s³]; null: not driven")
    steps: int = Field(description="time steps driven, over every planning problem [-]")
    problems: int = Field(1, description="planning problems driven (the file's every one) [-]")
    error: str | None = Field(None, description="why the file could not be driven (no route, a conversion "
                              "refused, an exception), one line; null: it was")
    why: str = Field("", description="FCP: why its solution is not valid, one line per planning problem from the "
                     "checker's verdict and the drive; empty when valid")


def failed_row(xml: Path, planner: str, prediction: str, error: str, policy: str | None = None,
               seed: int = 0) -> Row:
    """The row of a file a planner could not drive: nothing valid, reached or collided, `error` saying why."""
    return Row(scenario=xml.name, planner=planner, prediction=prediction, policy=policy, seed=seed, solution="",
               valid=False, goal_reached=False, collision=False, off_road=None, feasible=False, cost=None,
               cost_function="", message=error, cycles=0, plan_ms_p50=None, plan_ms_max=None,
               max_abs_jerk=None, steps=0, problems=0, error=error, why=error)


class Summary(BaseModel):
    """One planner (with one prediction) over every scenario of the run."""

    model_config = ConfigDict(extra="forbid")
    planner: str
    prediction: str = Field("recorded", description="cv or recorded (see Row.prediction)")
    scenarios: int = Field(description="scenarios driven [-]")
    drives: int = Field(description="drives: scenarios × policies × seeds for FCP, scenarios for the reactive planner [-]")
    failed: int = Field(0, description="drives that could not be run at all (Row.error) [-]")
    goals: int = Field(description="drives whose goal CommonRoad says was reached [-]")
    feasible_goals: int = Field(description="of those, the drives whose every KS transition CommonRoad finds "
                                "feasible for the vehicle: goals a car could have driven to [-]")
    valid: int = Field(description="drives with a valid solution [-]")
    collisions: int = Field(description="drives with a collision [-]")
    plan_ms_p50: float | None = Field(description="median over all cycles of all scenarios [ms]; null: none ran")

    @property
    def label(self) -> str:
        return self.planner if self.planner != "fcp" else f"fcp {self.prediction}"


class Trials(BaseModel):
    """How often FCP drives each scenario: once per policy and seed, under perception noise of these σ."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    position_noise: float = Field(0.0, ge=0.0, le=5.0, description="σ of the perceived positions [m], 0 to 5")
    heading_noise: float = Field(0.0, ge=0.0, le=1.0, description="σ of the perceived headings [rad], 0 to 1")
    seeds: int = Field(1, ge=1, le=1000, description="seeds 0 … seeds−1 of the noise, 1 to 1000 [-]")
    policies: tuple[str, ...] = Field((), description="decision policies; empty: the default one")


NO_TRIALS = Trials()  # each scenario once, the default policy, no noise


class BenchResult(BaseModel):
    model_config = ConfigDict(extra="forbid")
    trials: Trials = NO_TRIALS
    rows: list[Row]
    summary: list[Summary]
    p50_ratio: float | None = Field(description="reactive's plan time p50 over fcp's (its first prediction's), "
                                    "same run [-]")


def _jerk(speed: np.ndarray, dt: float) -> float:
    if len(speed) < 3:
        return 0.0
    return float(np.abs(np.diff(speed, n=2)).max() / dt**2)


def run_fcp(xml: Path, out_dir: Path, trials: Trials = NO_TRIALS, policy: str | None = None,
            seed: int = 0, prediction: str = "cv") -> tuple[Row, list[float]]:
    """FCP on every planning problem of the file (`prediction`: cv or recorded), one solution holding them all."""
    from common import commonroad
    from composition.closed_loop import ClosedLoopConfig, run_closed_loop
    from composition.pipeline import Planner
    from simulation.drive import DriveConfig

    drives = []
    times: list[float] = []
    config = ClosedLoopConfig(drive=DriveConfig(prediction=prediction))
    off_road: list[str | None] = []
    for conversion in commonroad.convert_all(xml):
        scenario = conversion.scenario
        off_road.append(commonroad.off_road_goal(conversion.warnings))
        if trials.position_noise or trials.heading_noise:
            noise = {"position_noise_std": trials.position_noise, "heading_noise_std": trials.heading_noise}
            scenario = scenario.model_copy(update={"perception": scenario.perception.model_copy(update=noise)})
        outcome = run_closed_loop(scenario, Planner.for_scenario(scenario, policy=policy), seed=seed,
                                  keep_cycles=True, config=config)
        times += [c.timings.total for c in outcome.cycles]
        drives.append((scenario, outcome))
    several = trials.seeds > 1 or len(trials.policies) > 1
    tag = f".{policy or 'default'}.{seed}" if several else ""
    solution = out_dir / f"{xml.stem}.fcp.{prediction}{tag}.xml"
    commonroad.write_solutions([(s, o.states) for s, o in drives], solution)
    verdict = commonroad.check_solution(xml, solution)
    ks = [commonroad.ks_states(s, o.states) for s, o in drives]
    dt = drives[0][0].source.dt if drives[0][0].source else 0.1
    why = "" if verdict["valid"] else "; ".join(explain(s, o.report, o.states, verdict, len(drives), beside)
                                                for (s, o), beside in zip(drives, off_road, strict=True))
    return Row(scenario=xml.name, planner="fcp", prediction=prediction, policy=policy, seed=seed,
               solution=str(solution), **verdict, plan_ms_p50=float(np.median(times)) if times else None,
               plan_ms_max=float(np.max(times)) if times else None, cycles=len(times),
               max_abs_jerk=max(_jerk(np.array([s.velocity for s in k]), dt) for k in ks),
               steps=sum(len(k) for k in ks), problems=len(drives), why=why), times


def explain(scenario: Any, report: Any, states: np.ndarray, verdict: Mapping[str, Any], problems: int = 1,
            off_road: str | None = None) -> str:
    """Why one planning problem's drive does not make a valid solution, in one line: the collision, the road left,
    or where and when the drive ended against the goal's region, window and speed (`off_road`: where the goal
    region lies beside the road, as the conversion found it, `off_road_goal`)."""
    from common.frenet import ReferencePath

    who = f"problem {scenario.source.planning_problem_id}: " if problems > 1 and scenario.source else ""
    if report.first_collision is not None:
        return who + report.first_collision.describe()
    goal = scenario.goal
    ref = ReferencePath(scenario.reference_path.waypoints)
    s_end = float(ref.to_frenet(states[-1, 1:3])[0]) if len(states) else float("nan")
    t_end, v_end = (float(states[-1, 0]), float(states[-1, 4])) if len(states) else (0.0, 0.0)
    region = f"s {goal.s:.1f}–{goal.s_max:.1f} m" if goal.s_max is not None else f"s ≥ {goal.s:.1f} m"
    window = f", t {goal.time.lo:.1f}–{goal.time.hi:.1f} s" if goal.time is not None else ""
    speed = f", v {goal.speed.lo:.1f}–{goal.speed.hi:.1f} m/s" if goal.speed is not None else ""
    where = f"ended at t {t_end:.1f} s, s {s_end:.1f} m, {v_end:.1f} m/s (goal {region}{window}{speed})"
    if report.reached_goal and not verdict["goal_reached"]:
        return who + f"in the goal along the path but not CommonRoad's (position across, orientation): {where}"
    if not verdict["goal_reached"]:
        return who + (f"goal off the road: {off_road}; {where}" if off_road else f"goal not reached: {where}")
    if verdict["off_road"]:
        return who + f"off the lanelets (CommonRoad's road boundary){'; ours too' if report.left_road else ''}: {where}"
    if not verdict["feasible"]:
        return who + "a KS transition not feasible for the vehicle type"
    return who + (verdict["message"] or "not valid")


def run_reactive(xml: Path, out_dir: Path) -> tuple[Row, list[float]]:
    """The reactive planner's own re-planning loop (its documented example, headless), on every planning problem
    of the file, one solution holding them all."""
    from commonroad.common.solution import CommonRoadSolutionWriter, Solution

    from common import commonroad

    logging.getLogger("commonroad_rp").setLevel(logging.ERROR)
    cr, problems = commonroad.read(xml)
    solutions, messages, jerks, steps = [], [], [], 0
    times: list[float] = []
    for conversion in commonroad.convert_all(xml):
        scenario = conversion.scenario
        assert scenario.source is not None
        problem = problems.planning_problem_dict[scenario.source.planning_problem_id]
        pps, message, plan_times = _reactive_drive(cr, problems, problem, scenario)
        solutions.append(pps)
        times += plan_times
        if message:
            messages.append(message if len(problems.planning_problem_dict) == 1
                            else f"problem {problem.planning_problem_id}: {message}")
        speed = np.array([st.velocity for st in pps.trajectory.state_list])
        jerks.append(_jerk(speed, cr.dt))
        steps += len(pps.trajectory.state_list)
    path = out_dir / f"{xml.stem}.reactive.xml"
    CommonRoadSolutionWriter(Solution(cr.scenario_id, solutions)).write_to_file(
        output_path=str(path.parent), filename=path.name, overwrite=True)
    verdict = commonroad.check_solution(xml, path)
    verdict["message"] = verdict["message"] or "; ".join(messages)
    return Row(scenario=xml.name, planner="reactive", solution=str(path), **verdict,
               plan_ms_p50=float(np.median(times)) if times else None,
               plan_ms_max=float(np.max(times)) if times else None, cycles=len(times),
               max_abs_jerk=max(jerks), steps=steps, problems=len(solutions)), times


def _reactive_drive(cr: Any, problems: Any, problem: Any, scenario: Any) -> tuple[Any, str, list[float]]:
    """One planning problem driven by the reactive planner: (its PlanningProblemSolution, why the loop ended early
    or "", the plan times [ms])."""
    from commonroad_rp.reactive_planner import ReactivePlanner
    from commonroad_rp.utility.config import ReactivePlannerConfiguration
    from commonroad_rp.utility.evaluation import create_full_solution_trajectory, create_planning_problem_solution
    from commonroad_rp.utility.utils_coordinate_system import create_coordinate_system

    config = ReactivePlannerConfiguration()
    config.debug.show_plots = config.debug.save_plots = False
    config.update(scenario=cr, planning_problem=problem)
    config.planning_problem_set = problems
    horizon_steps = round(scenario.time_limit / cr.dt)
    message = ""
    times: list[float] = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        planner = ReactivePlanner(config)
        planner.set_reference_path(coordinate_system=create_coordinate_system(
            np.asarray(scenario.reference_path.waypoints, dtype=float)))
        planner.record_state_and_input(planner.x_0)
        optimal: Any = None
        while not planner.goal_reached():
            count = len(planner.record_state_list) - 1
            if count >= horizon_steps:
                message = "time limit: the goal's time window passed"
                break
            k = count % config.planning.replanning_frequency
            if k == 0:
                planner.set_desired_velocity(current_speed=planner.x_0.velocity)
                t0 = time.perf_counter()
                try:
                    optimal = planner.plan()
                except Exception as err:  # noqa: BLE001 — the peer's failure is a result of the run, not a crash
                    optimal, message = None, f"plan raised {type(err).__name__}: {err}"
                times.append((time.perf_counter() - t0) * 1e3)
                if not optimal:
                    message = message or "no feasible trajectory"
                    break
            planner.record_state_and_input(optimal[0].state_list[1 + k])
            planner.reset(initial_state_cart=planner.record_state_list[-1],
                          initial_state_curv=(optimal[1][1 + k], optimal[2][1 + k]),
                          collision_checker=planner.collision_checker, coordinate_system=planner.coordinate_system)
        trajectory = create_full_solution_trajectory(config, planner.record_state_list)
        solution = create_planning_problem_solution(config, trajectory, cr, problem)
    return solution.planning_problem_solutions[0], message.replace("\n", " "), times


def run(scenarios: Sequence[Path], planners: Sequence[str], out_dir: Path | None = None,
        trials: Trials = NO_TRIALS, progress: bool = False, predictions: Sequence[str] = PREDICTIONS) -> BenchResult:
    unknown = sorted(set(planners) - set(PLANNERS))
    if unknown:
        raise ValueError(f"--planners: unknown {unknown} (known: {', '.join(PLANNERS)})")
    unknown = sorted(set(predictions) - set(PREDICTIONS))
    if unknown or not predictions:
        raise ValueError(f"--predictions: unknown {unknown or 'none given'} (known: {', '.join(PREDICTIONS)})")
    if trials.policies:
        from common.model import POLICY_NAMES

        unknown = sorted(set(trials.policies) - set(POLICY_NAMES))
        if unknown:
            raise ValueError(f"--policies: unknown {unknown} (known: {', '.join(POLICY_NAMES)})")
    out = out_dir or Path(tempfile.mkdtemp(prefix="fcp-bench-commonroad-"))
    out.mkdir(parents=True, exist_ok=True)
    drives: list[tuple[str, tuple[str | None, int, str] | None]] = []
    for name in planners:
        if name == "fcp":
            drives += [("fcp", (policy, seed, prediction)) for prediction in predictions
                       for policy in (trials.policies or (None,)) for seed in range(trials.seeds)]
        else:
            drives.append((name, None))
    bar = Progress(len(scenarios) * len(drives), "commonroad", enabled=progress)
    rows: list[Row] = []
    all_times: dict[tuple[str, str], list[float]] = {}
    for xml in scenarios:
        for name, how in drives:
            prediction = "recorded" if how is None else how[2]
            try:
                row, times = run_fcp(xml, out, trials, *how) if how is not None else run_reactive(xml, out)
            except Exception as err:  # noqa: BLE001 — one file the planner cannot drive is that file's result
                row, times = failed_row(xml, name, prediction, _one_line(err), *(how[:2] if how else ())), []
            rows.append(row)
            all_times.setdefault((name, prediction), []).extend(times)
            which = "" if how is None else f" {how[2]}" + (f" {how[0] or 'default'}/{how[1]}"
                                                            if trials.seeds > 1 or len(trials.policies) > 1 else "")
            note = " collision" if row.collision else " failed" if row.error else ""
            bar.advance(f"{xml.name} {name}{which}{note}")
    bar.close()
    summary = summarize(rows, all_times, len(scenarios))
    fcp = next((s for s in summary if s.planner == "fcp"), None)
    reactive = next((s for s in summary if s.planner == "reactive"), None)
    ratio = (reactive.plan_ms_p50 / fcp.plan_ms_p50 if fcp is not None and reactive is not None
             and fcp.plan_ms_p50 and reactive.plan_ms_p50 is not None else None)
    return BenchResult(trials=trials, rows=rows, summary=summary, p50_ratio=ratio)


def _one_line(err: Exception) -> str:
    """An exception as one line: a ScenarioError's own message; anything else its type, message and where."""
    from common.scenario import ScenarioError

    if isinstance(err, ScenarioError):
        return str(err)
    tb = err.__traceback__
    while tb is not None and tb.tb_next is not None:
        tb = tb.tb_next
    where = f" ({Path(tb.tb_frame.f_code.co_filename).name}:{tb.tb_lineno})" if tb is not None else ""
    return f"{type(err).__name__}: {err}{where}".replace("\n", " ")[:500]


def summarize(rows: Sequence[Row], times: Mapping[tuple[str, str], Sequence[float]], scenarios: int) -> list[Summary]:
    """Each planner's (and prediction's) counts over `rows`; `times`: its plan times of every cycle [ms]."""
    def count(key: tuple[str, str], what: Callable[[Row], bool]) -> int:
        return sum(what(r) for r in rows if (r.planner, r.prediction) == key)

    return [Summary(planner=key[0], prediction=key[1], scenarios=scenarios, drives=count(key, lambda r: True),
                    failed=count(key, lambda r: r.error is not None),
                    goals=count(key, lambda r: r.goal_reached),
                    feasible_goals=count(key, lambda r: r.goal_reached and r.feasible),
                    valid=count(key, lambda r: r.valid), collisions=count(key, lambda r: r.collision),
                    plan_ms_p50=float(np.median(times[key])) if times[key] else None) for key in times]


def markdown(result: BenchResult) -> str:
    def num(v: float | None, fmt: str = ".1f") -> str:
        return "—" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, fmt)

    lines = [("| scenario | planner | goal | collision | off road | valid | cost | plan p50 / max [ms] | "
             "max \\|jerk\\| [m/s³] | note |"), "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    t = result.trials
    several = t.seeds > 1 or len(t.policies) > 1
    for r in result.rows:
        who = r.planner if r.planner != "fcp" else f"fcp {r.prediction}"
        who += f" {r.policy or 'default'}/{r.seed}" if several and r.planner == "fcp" else ""
        note = r.error or (r.why if r.planner == "fcp" else r.message)
        lines.append(f"| {r.scenario} | {who} | {'yes' if r.goal_reached else 'no'} | "
                     f"{'yes' if r.collision else 'no'} | {'n/a' if r.off_road is None else 'yes' if r.off_road else 'no'} | "
                     f"{'yes' if r.valid else 'no'} | {num(r.cost)} ({r.cost_function or '—'}) | "
                     f"{num(r.plan_ms_p50, '.2f')} / {num(r.plan_ms_max, '.1f')} | {num(r.max_abs_jerk)} | "
                     f"{note[:300].replace('|', '/')} |")
    lines += ["", "| planner | goals | goals, feasible trajectory | valid | collisions | not driven | plan p50 [ms] |",
              "| --- | --- | --- | --- | --- | --- | --- |"]
    for s in result.summary:
        lines.append(f"| {s.label} | {s.goals}/{s.drives} | {s.feasible_goals}/{s.drives} | {s.valid}/{s.drives} | "
                     f"{s.collisions} | {s.failed} | {num(s.plan_ms_p50, '.2f')} |")
    if t.position_noise or t.heading_noise or several:
        note = (f"FCP's drives: perception noise σ {t.position_noise:g} m, {t.heading_noise:g} rad; "
                f"seeds 0–{t.seeds - 1}; policies {', '.join(t.policies) or 'default'}")
        lines += ["", note]
    if result.p50_ratio is not None:
        first = next(s for s in result.summary if s.planner == "fcp")
        lines += ["", f"Plan time p50, reactive / {first.label}: {result.p50_ratio:.1f}×"]
    return "\n".join(lines)


def register_bench(verbs: Any) -> None:
    p = verbs.add_parser("commonroad", help="FCP and CommonRoad's reactive planner on CommonRoad scenarios")
    p.add_argument("--scenarios", required=True, metavar="DIR", help="folder of CommonRoad XML files (*.xml)")
    p.add_argument("--planners", default="fcp,reactive", help=f"comma-separated of {', '.join(PLANNERS)} "
                   "[%(default)s]")
    p.add_argument("--predictions", default=",".join(PREDICTIONS), help="comma-separated of "
                   f"{', '.join(PREDICTIONS)}: FCP drives each scenario with each (cv: constant velocity; recorded: "
                   "the recorded futures, as the reactive planner plans) [%(default)s]")
    p.add_argument("--out", metavar="DIR", help="write the solution files here (default: a temporary folder)")
    p.add_argument("--position-noise", type=float, default=0.0, metavar="M",
                   help="FCP's perceived positions get Gaussian noise of this σ [m] [%(default)s]")
    p.add_argument("--heading-noise", type=float, default=0.0, metavar="RAD",
                   help="FCP's perceived headings get Gaussian noise of this σ [rad] [%(default)s]")
    p.add_argument("--seeds", type=int, default=1, metavar="N", help="FCP drives each scenario with noise seeds "
                   "0 … N−1 [%(default)s]")
    p.add_argument("--policies", default="", help="comma-separated decision policies FCP drives each scenario with "
                   "(default: the default policy)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--markdown", action="store_true", help="print the tables as Markdown")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=_cli, fail=p.error)


def _cli(args: Any) -> int:
    folder = Path(args.scenarios)
    files = sorted(folder.glob("*.xml"))
    if not files:
        args.fail(f"--scenarios: no CommonRoad file (*.xml) in {folder}")
    planners = [p.strip() for p in args.planners.split(",") if p.strip()]
    try:
        from common import commonroad  # noqa: F401 — the extra, checked before any run
    except ImportError as err:
        args.fail(f"the commonroad extra is not installed (pip install -e \".[commonroad]\"): {err}")
    try:
        trials = Trials(position_noise=args.position_noise, heading_noise=args.heading_noise, seeds=args.seeds,
                        policies=tuple(p.strip() for p in args.policies.split(",") if p.strip()))
    except ValidationError as err:
        first = err.errors()[0]
        args.fail(f"--{str(first['loc'][0]).replace('_', '-')}: {first['msg']}")
    try:
        result = run(files, planners, Path(args.out) if args.out else None, trials, progress=not args.quiet,
                     predictions=[p.strip() for p in args.predictions.split(",") if p.strip()])
    except ValueError as err:
        args.fail(str(err))
    if args.json:
        print(result.model_dump_json(indent=2))
    if args.markdown or not args.json:
        print(markdown(result))
    return 0
