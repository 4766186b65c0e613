"""Planted bugs must be caught: hand-made mutants of the referees, each run against the tests that must kill it.

Every collision verdict, corridor, stop and goal the project reports rests on a few referees: the separating-axis
test, Algorithm 1's bound selection, the Frenet transform, the tracker's stop distance and the run report's
verdicts. Each mutant below is one plausible slip in one of them (the classic ones: a separating-axis test that
skips the second polygon's axes, a bound taken on the wrong side, a stop margin added instead of subtracted). The
check copies the repository's code and tests to a temporary folder once, applies one mutant at a time there and
runs only the tests listed for it (in a fresh interpreter importing the copy): the mutant is killed when one of
them fails. A mutant whose original text no longer occurs exactly once fails too, so a refactor updates the list
instead of silently dropping a check. README.md (Testing) lists the mutants and their killing tests.
"""

from __future__ import annotations

import json
import os
import queue
import shutil
import subprocess
import sys
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
COPIED = ("common", "nodekit", "simulation", "remote", "services", "composition", "launch", "tools", "bench", "cli", "tests", "scenarios", "pyproject.toml")
TIMEOUT = 240  # [s] one mutant's test run; each takes a few seconds


@dataclass(frozen=True)
class Mutant:
    name: str
    what: str  # the bug, in words
    file: str  # relative to the repository root
    edits: tuple[tuple[str, str], ...]  # (original text, occurring exactly once; its replacement)
    tests: tuple[str, ...]  # pytest node ids or files, one of which must fail


def _edit(original: str, mutated: str) -> tuple[str, str]:
    return original, mutated


GEOMETRY = "tests/common/test_geometry.py::"
SHAPELY = GEOMETRY + "test_overlap_and_distance_agree_with_shapely_on_3000_pairs_touching_parallel_clockwise_degenerate"
BOUNDS = "tests/services/bounds/test_core.py::"
PROPERTY = BOUNDS + "test_vectorised_pass_matches_sequential_reference"
FRENET = "tests/common/test_frenet.py::"
TRACKER = "tests/services/tracker/test_core.py::"
STOPS = "tests/services/tracker/test_stops.py::"
METRICS = "tests/common/test_metrics.py::"
REGION = METRICS + "test_a_goal_region_is_reached_only_inside_its_s_range_time_window_and_speed_interval"
PAIR_AXES = _edit("np.vstack([_axes(a), _axes(b), between", "np.vstack([_axes(a), between")
BATCH_AXES = _edit("np.concatenate([na, nb, between], axis=1), np.concatenate([va, vb, vc], axis=1)",
                   "np.concatenate([na, between], axis=1), np.concatenate([va, vc], axis=1)")

MUTANTS = (
    # -- the separating-axis test and the distance (common/geometry.py) ---------------------------------------------
    Mutant("sat-skips-b-axes", "overlap tests only the first polygon's edge normals, in both functions (the "
           "classic slip)", "common/geometry.py", (PAIR_AXES, BATCH_AXES), (SHAPELY,)),
    Mutant("sat-pair-skips-b-axes", "the per-pair overlap tests only the first polygon's edge normals",
           "common/geometry.py", (PAIR_AXES,), (SHAPELY,)),
    Mutant("sat-batch-skips-b-axes", "the batched overlap (run metrics, tracker) tests only the first polygon's axes",
           "common/geometry.py", (BATCH_AXES,),
           (GEOMETRY + "test_batched_overlap_and_distance_equal_the_per_pair_ones_on_random_polygons", SHAPELY)),
    Mutant("sat-no-axis-between", "two points, or collinear segments, are called overlapping", "common/geometry.py",
           (_edit("np.vstack([_axes(a), _axes(b), between[np.abs(between).max(axis=1) > 1e-12]])",
                  "np.vstack([_axes(a), _axes(b)])"),), (SHAPELY,)),
    Mutant("sat-touching-is-apart", "polygons that only touch are called separated", "common/geometry.py",
           (_edit("        if pa.max() < pb.min() or pb.max() < pa.min():",
                  "        if pa.max() <= pb.min() or pb.max() <= pa.min():"),), (SHAPELY,)),
    Mutant("distance-to-edge-lines", "a vertex's distance is taken to the edge's line, not to the edge",
           "common/geometry.py",
           (_edit("t = np.clip(((p - a) @ ab) / max(float(ab @ ab), 1e-18), 0.0, 1.0)",
                  "t = ((p - a) @ ab) / max(float(ab @ ab), 1e-18)"),),
           (GEOMETRY + "test_batched_checks_handle_a_repeated_vertex_and_an_empty_batch", SHAPELY)),
    # -- Algorithm 1: the Boundary Generator's bound selection (services/bounds/core.py) ----------------------------
    Mutant("bounds-lower-takes-min", "d_lb keeps the lowest obstacle point per knot instead of the highest",
           "services/bounds/core.py",
           (_edit("_raise_bound(d_lb, _points(static, partition.lower + below_ego), grid, np.maximum)",
                  "_raise_bound(d_lb, _points(static, partition.lower + below_ego), grid, np.minimum)"),),
           (BOUNDS + "test_lower_bound_takes_the_highest_point_per_knot", PROPERTY)),
    Mutant("bounds-no-corner-knot", "a point between two knots bounds only the knot before it",
           "services/bounds/core.py", (_edit("    op.at(bound, k[corner] + 1, d[corner])", "    del corner"),),
           (BOUNDS + "test_point_between_knots_bounds_both_neighbouring_knots", PROPERTY)),
    Mutant("bounds-blocked-wrong-side", "a blocked obstacle bounds the side away from the ego",
           "services/bounds/core.py", (_edit("static[i].d < scene.ego.d)", "static[i].d > scene.ego.d)"),),
           (BOUNDS + "test_blocked_obstacle_bounds_the_side_the_ego_is_on", PROPERTY)),
    Mutant("bounds-dilation-one-knot-short", "the longitudinal dilation reaches one knot less than ℓ/2",
           "services/bounds/core.py",
           (_edit("int(np.ceil(0.5 * ego.length / grid.ds - 1e-9))",
                  "int(np.ceil(0.5 * ego.length / grid.ds - 1e-9)) - 1"),),
           (BOUNDS + "test_longitudinal_dilation_covers_the_ego_half_length", PROPERTY)),
    # -- the Frenet transform (common/frenet.py) ---------------------------------------------------------------------
    Mutant("frenet-d-sign", "d positive to the right of the path", "common/frenet.py",
           (_edit("d = t[:, 0] * diff[:, 1] - t[:, 1] * diff[:, 0]",
                  "d = t[:, 1] * diff[:, 0] - t[:, 0] * diff[:, 1]"),),
           (FRENET + "test_round_trip_within_1e6_for_d_up_to_5m",)),
    Mutant("frenet-no-extension-ahead", "past the path's end the foot point stays at the end", "common/frenet.py",
           (_edit("beyond = along < 0.0 if end_s == 0.0 else along > 0.0", "beyond = along < 0.0"),),
           (FRENET + "test_round_trip_beyond_the_ends",)),
    Mutant("frenet-nearest-sample", "the foot point is the nearest 0.25 m sample (no Newton step)",
           "common/frenet.py", (_edit("    _NEWTON_STEPS = 8", "    _NEWTON_STEPS = 0"),),
           (FRENET + "test_circle_foot_point_is_on_the_curve_not_the_nearest_waypoint",
            FRENET + "test_round_trip_within_1e6_for_d_up_to_5m")),
    # -- the tracker's stop distance (services/tracker/speed.py, profile.py) -----------------------------------------
    Mutant("tracker-stop-margin-beyond", "the ego rests stop_margin past a blocked corridor's stop instead of short",
           "services/tracker/speed.py",
           (_edit("stops = [] if stop_s is None else [stop_s - config.stop_margin]",
                  "stops = [] if stop_s is None else [stop_s + config.stop_margin]"),),
           (TRACKER + "test_stops_before_a_blocked_corridor_with_margin",
            STOPS + "test_a_blocked_result_stops_before_its_stop_s")),
    Mutant("tracker-static-stop-no-margin", "the ego rests at the first knot touching a static obstacle",
           "services/tracker/speed.py", (_edit("stops.append(hit.s - config.stop_margin)", "stops.append(hit.s)"),),
           (STOPS + "test_a_path_through_a_static_obstacle_stops_short_of_it",)),
    Mutant("tracker-stop-knot-after", "a stop snaps to the knot after the stop point instead of the one before",
           "services/tracker/profile.py",
           (_edit('k = int(np.searchsorted(track.s, s_stop, side="right")) - 1',
                  'k = int(np.searchsorted(track.s, s_stop, side="right"))'),),
           (TRACKER + "test_stops_before_a_blocked_corridor_with_margin",)),
    Mutant("tracker-stop-at-comfort-only", "a stop closer than comfort braking allows is braked at comfort_decel",
           "services/tracker/profile.py",
           (_edit("decel = min(max(need, config.comfort_decel), limit)", "decel = config.comfort_decel"),),
           (TRACKER + "test_a_close_stop_brakes_harder_than_comfort_but_within_max_decel",)),
    # -- the run report's verdicts (common/metrics.py, common/scenario/goal.py) --------------------------------------
    Mutant("report-passed-ignores-collision", "a drive that collided but reached the goal passes",
           "common/metrics.py",
           (_edit("passed=bool(reached_goal and not collision and not left_road)",
                  "passed=bool(reached_goal and not left_road)"),),
           (METRICS + "test_a_drive_that_reaches_the_goal_through_a_car_collides_and_fails",)),
    Mutant("report-goal-after-time-limit", "a goal reached after the time limit counts", "common/metrics.py",
           (_edit("reached_goal = completion is not None and completion <= scenario.time_limit + _TIME_TOLERANCE",
                  "reached_goal = completion is not None"),),
           (METRICS + "test_goal_reached_at_the_time_limit_counts_despite_clock_drift",)),
    Mutant("report-last-collision-first", "the report names the last colliding sample as the first",
           "common/metrics.py", (_edit("first = group[hits[0]]", "first = group[hits[-1]]"),),
           (METRICS + "test_the_first_collision_is_reported_with_what_and_where_whatever_the_outline",)),
    Mutant("report-left-road-one-side", "leaving the road on the right goes unnoticed", "common/metrics.py",
           (_edit("np.any(cd < right) or np.any(cd > left)", "np.any(cd > left)"),),
           (METRICS + "test_left_road_when_a_corner_crosses_a_limit",)),
    Mutant("goal-ignores-speed-interval", "the goal's speed interval is not checked", "common/scenario/goal.py",
           (_edit("            ok &= (speed >= self.speed.lo - 1e-9) & (speed <= self.speed.hi + 1e-9)",
                  "            ok &= speed == speed"),), (REGION,)),
    Mutant("goal-ignores-time-window", "the goal's time window is not checked", "common/scenario/goal.py",
           (_edit("            ok &= (t >= self.time.lo - 1e-9) & (t <= self.time.hi + 1e-9)",
                  "            ok &= t == t"),), (REGION,)),
)


SLOTS = max(1, min(2, os.cpu_count() or 1))  # mutants run side by side, each slot in a copy of its own


def _copy(root: Path) -> Path:
    root.mkdir(parents=True)
    ignore = shutil.ignore_patterns("__pycache__", ".hypothesis", "*.png", "*.pyc")
    for name in COPIED:
        src = ROOT / name
        if src.is_dir():
            shutil.copytree(src, root / name, ignore=ignore)
        else:
            shutil.copy2(src, root / name)
    return root


def _env(copy: Path) -> dict[str, str]:
    # the copy first on the path (before the editable install's finder), Hypothesis derandomized as in CI
    env = {**os.environ, "PYTHONPATH": str(copy), "CI": "1", "PYTHONDONTWRITEBYTECODE": "1"}
    env.pop("FCP_SLOW", None)
    return env


@dataclass(frozen=True)
class Outcome:
    applies: str | None  # why the mutant could not be applied; None: it was
    returncode: int
    output: str


class Slot:
    """One copy of the repository and its test runner (tests/mutant_runner.py), one mutant at a time."""

    def __init__(self, copy: Path):
        self.copy = copy
        self.proc = subprocess.Popen([sys.executable, str(copy / "tests" / "mutant_runner.py")], cwd=copy,
                                     env=_env(copy), stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        hello = json.loads(self.proc.stdout.readline() or "{}")
        assert hello.get("ready"), f"the mutant runner did not start: {hello}"

    def pytest(self, args: list[str], log: Path) -> int:
        self.proc.stdin.write(json.dumps({"args": args, "log": str(log)}) + "\n")
        self.proc.stdin.flush()
        return int(json.loads(self.proc.stdout.readline())["code"])

    def close(self) -> None:
        self.proc.stdin.close()
        self.proc.wait(timeout=30)

    def run(self, mutant: Mutant) -> Outcome:
        """Apply `mutant` to the copy, run its tests there, take it back."""
        target = self.copy / mutant.file
        original = target.read_text(encoding="utf-8")
        for before, _ in mutant.edits:
            if original.count(before) != 1:
                return Outcome(f"{before!r} no longer occurs exactly once in {mutant.file}: update the mutant in "
                               "tests/test_mutants.py", -1, "")
        mutated = original
        for before, after in mutant.edits:
            mutated = mutated.replace(before, after)
        target.write_text(mutated, encoding="utf-8")
        log = self.copy.parent / f"{self.copy.name}-{mutant.name}.log"
        try:
            code = self.pytest(["-q", "-x", "-p", "no:cacheprovider", "--no-header", "-W", "ignore",
                                "--hypothesis-profile", "fcp-mutants", *mutant.tests], log)
        finally:
            target.write_text(original, encoding="utf-8")
        return Outcome(None, code, "\n".join(log.read_text(encoding="utf-8", errors="replace").splitlines()[-15:]))


@pytest.fixture(scope="module")
def slots(tmp_path_factory) -> Iterator[list[Slot]]:
    """SLOTS copies of the code and the tests, each with its runner; each mutant is applied to one, then taken back."""
    base = tmp_path_factory.mktemp("mutants")
    made: list[Slot] = []
    try:
        for i in range(SLOTS):
            made.append(Slot(_copy(base / f"repo{i}")))
        yield made
    finally:
        for slot in made:
            slot.close()


@pytest.fixture(scope="module")
def outcomes(slots) -> dict[str, Outcome]:
    """Every mutant's run, SLOTS at a time (about a second each)."""
    free: queue.Queue[Slot] = queue.Queue()
    for slot in slots:
        free.put(slot)

    def one(mutant: Mutant) -> Outcome:
        slot = free.get()
        try:
            return slot.run(mutant)
        finally:
            free.put(slot)

    with ThreadPoolExecutor(max_workers=len(slots)) as pool:
        return dict(zip((m.name for m in MUTANTS), pool.map(one, MUTANTS), strict=True))


def test_the_copy_is_what_the_mutants_run_against(slots, tmp_path):
    # a session in the runner imports the copy's modules, not the repository's
    probe = slots[0].copy / "tests" / "test_probe_mutant_copy.py"
    probe.write_text("import common.geometry\n\ndef test_where():\n    print('FROM', common.geometry.__file__)\n")
    try:
        code = slots[0].pytest(["-q", "-s", "-p", "no:cacheprovider", str(probe)], tmp_path / "probe.log")
    finally:
        probe.unlink()
    out = (tmp_path / "probe.log").read_text()
    assert code == 0, out
    where = next(line.split("FROM ", 1)[1] for line in out.splitlines() if "FROM " in line)
    assert Path(where).is_relative_to(slots[0].copy), where


def test_every_mutant_has_a_unique_name_and_its_tests_exist():
    assert len({m.name for m in MUTANTS}) == len(MUTANTS)
    for m in MUTANTS:
        for test in m.tests:
            assert (ROOT / test.split("::", 1)[0]).is_file(), (m.name, test)


@pytest.mark.parametrize("mutant", MUTANTS, ids=[m.name for m in MUTANTS])
def test_the_mutant_is_killed(mutant: Mutant, outcomes):
    out = outcomes[mutant.name]
    assert out.applies is None, f"{mutant.name}: {out.applies}"
    assert out.returncode != 0, f"{mutant.name} ({mutant.what}) survived {', '.join(mutant.tests)}:\n{out.output}"
    assert out.returncode == 1, f"{mutant.name}: its tests did not run (exit {out.returncode}):\n{out.output}"
