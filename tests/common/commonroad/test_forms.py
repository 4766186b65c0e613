"""Every form of a CommonRoad file reads, or is refused with one line naming the file (`common/commonroad/`: its
values, obstacles and goals).

The property test builds scenarios through commonroad-io's own API — initial and goal states with intervals and
shapes, missing velocities and orientations, goals given by shapes, shape groups and lanelets, several planning
problems, static, dynamic, phantom and environment obstacles, trajectories of KS, point-mass and custom states,
set-based predictions, obstacles without a prediction, the whole map moved and turned — writes them with
commonroad-io's writer (a 2020a file) and converts each planning problem with `fcp convert`. Runs in the CommonRoad
venv (`.ci/run`).
"""

from __future__ import annotations

import contextlib
import io
import itertools
import math
import warnings
from pathlib import Path

import numpy as np
import pytest
from commonroad.common.file_writer import CommonRoadFileWriter, OverwriteExistingFile
from commonroad.common.util import AngleInterval, Interval
from commonroad.geometry.shape import Circle, Polygon, Rectangle, ShapeGroup
from commonroad.planning.goal import GoalRegion
from commonroad.planning.planning_problem import PlanningProblem, PlanningProblemSet
from commonroad.prediction.prediction import Occupancy, SetBasedPrediction, TrajectoryPrediction
from commonroad.scenario.lanelet import LaneletNetwork
from commonroad.scenario.obstacle import (
    DynamicObstacle,
    EnvironmentObstacle,
    ObstacleType,
    PhantomObstacle,
    StaticObstacle,
)
from commonroad.scenario.scenario import Scenario as CrScenario
from commonroad.scenario.scenario import ScenarioID
from commonroad.scenario.state import CustomState, InitialState, KSState, PMState
from commonroad.scenario.trajectory import Trajectory
from commonroad_helpers import DT, _lanelet
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cli.main import main
from common import commonroad
from common.frenet import ReferencePath
from common.scenario import load_scenario

LANE = 3.5  # [m] the two lanes along x: y ∈ [-1.75, 1.75] and [1.75, 5.25]


finite = {"allow_nan": False, "allow_infinity": False}


# -- commonroad-io values of every form ------------------------------------------------------
def number(centre: float, spread: float) -> st.SearchStrategy:
    """An exact value or an interval around `centre`."""
    return st.one_of(st.just(float(centre)),
                     st.floats(0.01, spread, **finite).map(lambda a: Interval(centre - a, centre + a)))


def angle(centre: float) -> st.SearchStrategy:
    return st.one_of(st.just(float(centre)),
                     st.floats(0.01, 0.3, **finite).map(lambda a: AngleInterval(centre - a, centre + a)))


def position(x: float, y: float) -> st.SearchStrategy:
    """An exact point, or an uncertain one: a shape centred there."""
    c = np.array([x, y])
    return st.one_of(st.just(c), st.just(Circle(0.5, center=c)), st.just(Rectangle(1.0, 0.6, center=c)))


def shape() -> st.SearchStrategy:
    """An obstacle's shape in its own frame."""
    return st.one_of(
        st.builds(lambda l, w: Rectangle(l, w), st.floats(0.5, 6.0, **finite), st.floats(0.4, 2.5, **finite)),
        st.builds(lambda r: Circle(r), st.floats(0.2, 1.5, **finite)),
        st.builds(lambda l, w: Polygon(np.array([[-l / 2, -w / 2], [l / 2, -w / 2], [l / 2, w / 2], [-l / 3, w / 2]])),
                  st.floats(1.0, 5.0, **finite), st.floats(0.5, 2.0, **finite)),
        st.just(ShapeGroup([Rectangle(3.0, 1.6), Rectangle(1.0, 1.6, center=np.array([2.0, 0.0]))])),
    )


@st.composite
def states(draw, x0: float, y: float, speed: float, k0: int, n: int) -> list:
    """A trajectory's states after the initial one, of one state type each: KS, point-mass, or custom states
    without a velocity, without an orientation, or with an interval orientation."""
    form = draw(st.sampled_from(["ks", "pm", "no_velocity", "no_orientation", "interval"]))
    out = []
    for k in range(k0 + 1, k0 + 1 + n):
        p = np.array([x0 + speed * (k - k0) * DT, y])
        if form == "ks":
            out.append(KSState(position=p, orientation=0.0, velocity=speed, steering_angle=0.0, time_step=k))
        elif form == "pm":  # made point-mass states once moved (`_as_point_mass`): commonroad-io cannot move them
            out.append(CustomState(position=p, orientation=0.0, velocity=speed, time_step=k))
        elif form == "no_velocity":
            out.append(CustomState(position=p, orientation=0.0, time_step=k))
        elif form == "no_orientation":
            out.append(CustomState(position=p, velocity=speed, time_step=k))
        else:
            out.append(CustomState(position=p, orientation=AngleInterval(-0.05, 0.05), velocity=speed, time_step=k))
    return out if form != "pm" else _PointMassLater(out)


class _PointMassLater(list):
    """A trajectory's states to become point-mass states after the map is moved (`_as_point_mass`)."""


def _as_point_mass(o: DynamicObstacle) -> None:
    """The obstacle's trajectory as point-mass states (velocity along x and y), its states already moved."""
    states = o.prediction.trajectory.state_list
    pm = [PMState(position=s.position, velocity=s.velocity * math.cos(s.orientation),
                  velocity_y=s.velocity * math.sin(s.orientation), time_step=s.time_step) for s in states]
    o.prediction = TrajectoryPrediction(Trajectory(states[0].time_step, pm), o.obstacle_shape)


@st.composite
def obstacle(draw, oid: int):
    kind = draw(st.sampled_from(["static", "trajectory", "no_prediction", "set_based", "phantom", "environment"]))
    x = draw(st.floats(30.0, 180.0, **finite))
    y = draw(st.sampled_from([0.0, LANE, -3.5, 8.0]))
    speed = draw(st.floats(0.0, 15.0, **finite))
    k_init = draw(st.integers(0, 8))
    kind_type = draw(st.sampled_from([ObstacleType.CAR, ObstacleType.PEDESTRIAN, ObstacleType.BICYCLE,
                                      ObstacleType.PARKED_VEHICLE]))
    if kind == "environment":
        return EnvironmentObstacle(oid, ObstacleType.BUILDING, Polygon(np.array(
            [[x, y - 1.0], [x + 8.0, y - 1.0], [x + 8.0, y - 6.0], [x, y - 6.0]])))
    if kind == "phantom":
        return PhantomObstacle(oid, SetBasedPrediction(k_init + 1, [
            Occupancy(k, Rectangle(4.0, 1.8, center=np.array([x + speed * k * DT, y])))
            for k in range(k_init + 1, k_init + 1 + draw(st.integers(1, 12)))]))
    body = draw(shape())
    exact = isinstance(body, ShapeGroup)  # commonroad-io has no occupancy of a shape group at an uncertain state
    init = InitialState(position=np.array([x, y]) if exact else draw(position(x, y)),
                        orientation=0.0 if exact else draw(angle(0.0)), velocity=draw(number(speed, 1.0)),
                        time_step=k_init)
    if kind == "static":
        return StaticObstacle(oid, ObstacleType.PARKED_VEHICLE, body, init)
    if kind == "no_prediction":
        return DynamicObstacle(oid, kind_type, body, init)
    if kind == "set_based":
        return DynamicObstacle(oid, kind_type, body, init, SetBasedPrediction(k_init + 1, [
            Occupancy(k, Rectangle(4.0, 1.8, center=np.array([x + speed * (k - k_init) * DT, y])))
            for k in range(k_init + 1, k_init + 1 + draw(st.integers(1, 12)))]))
    trajectory = draw(states(x, y, speed, k_init, draw(st.integers(1, 40))))
    return DynamicObstacle(oid, kind_type, body, init,
                           TrajectoryPrediction(Trajectory(k_init + 1, trajectory), body))


@st.composite
def goal(draw, lanelet_polygon) -> GoalRegion:
    count = draw(st.integers(1, 2))
    goal_states, lanelets = [], {}
    for i in range(count):
        x = draw(st.floats(90.0, 185.0, **finite))
        where = draw(st.sampled_from(["rectangle", "circle", "polygon", "group", "lanelet", "none"]))
        fields: dict = {"time_step": Interval(draw(st.integers(0, 60)), draw(st.integers(61, 300)))}
        if where == "rectangle":
            fields["position"] = Rectangle(10.0, 3.0, center=np.array([x, 0.0]), orientation=draw(st.floats(-0.3, 0.3)))
        elif where == "circle":
            fields["position"] = Circle(3.0, center=np.array([x, 0.0]))
        elif where == "polygon":
            fields["position"] = Polygon(np.array([[x, -1.5], [x + 8.0, -1.5], [x + 6.0, 1.5], [x, 1.5]]))
        elif where == "group":
            fields["position"] = ShapeGroup([Rectangle(5.0, 3.0, center=np.array([x, 0.0])),
                                             Circle(2.0, center=np.array([x + 6.0, LANE]))])
        elif where == "lanelet":
            fields["position"] = ShapeGroup([lanelet_polygon])
            lanelets[i] = [1]
        if draw(st.booleans()):
            lo = draw(st.floats(0.0, 10.0, **finite))
            fields["velocity"] = Interval(lo, lo + draw(st.floats(1.0, 20.0, **finite)))
        if draw(st.booleans()):
            fields["orientation"] = AngleInterval(-0.4, 0.4)
        goal_states.append(CustomState(**fields))
    return GoalRegion(goal_states, lanelets or None)


@st.composite
def commonroad_file(draw) -> tuple[CrScenario, PlanningProblemSet]:
    cr = CrScenario(dt=DT, scenario_id=ScenarioID(country_id="ZAM", map_name="Forms", map_id=1))
    net = LaneletNetwork()
    net.add_lanelet(_lanelet(1, 0.0, 200.0, -LANE / 2, LANE / 2, adjacent_left=2, adjacent_left_same_direction=True))
    net.add_lanelet(_lanelet(2, 0.0, 200.0, LANE / 2, 1.5 * LANE, adjacent_right=1, adjacent_right_same_direction=True))
    cr.add_objects(net)
    obstacles = [draw(obstacle(100 + i)) for i in range(draw(st.integers(0, 4)))]
    # commonroad-io moves neither an environment obstacle nor point-mass states: those are added moved
    buildings = [o for o in obstacles if isinstance(o, EnvironmentObstacle)]
    point_mass = [o for o in obstacles if isinstance(o, DynamicObstacle) and isinstance(o.prediction, TrajectoryPrediction)
                  and isinstance(o.prediction.trajectory.state_list, _PointMassLater)]
    for o in obstacles:
        if not isinstance(o, EnvironmentObstacle):
            cr.add_objects(o)
    problems = []
    for pid in range(1, draw(st.integers(1, 3)) + 1):
        x, y = draw(st.floats(5.0, 60.0, **finite)), draw(st.sampled_from([0.0, LANE]))
        init = InitialState(position=draw(position(x, y)), orientation=draw(angle(0.0)),
                            velocity=draw(number(draw(st.floats(0.0, 20.0, **finite)), 2.0)),
                            time_step=draw(st.integers(0, 5)), yaw_rate=0.0, slip_angle=0.0)
        problems.append(PlanningProblem(pid, init, draw(goal(net.find_lanelet_by_id(1).polygon))))
    pps = PlanningProblemSet(problems)
    shift, turn = np.array([draw(st.floats(-500.0, 500.0, **finite)), draw(st.floats(-500.0, 500.0, **finite))]), \
        draw(st.floats(-3.0, 3.0, **finite))
    cr.translate_rotate(shift, turn)
    pps.translate_rotate(shift, turn)
    for o in point_mass:
        _as_point_mass(o)
    for o in buildings:
        cr.add_objects(EnvironmentObstacle(o.obstacle_id, o.obstacle_type, o.obstacle_shape.translate_rotate(shift, turn)))
    return cr, pps


# -- the property -------------------------------------------------------------------------------
def _centre(v) -> float:
    return 0.5 * (v.start + v.end) if isinstance(v, Interval) else float(v)


def _xy(p) -> np.ndarray:
    if isinstance(p, np.ndarray):
        return p
    c = p.shapely_object.centroid
    return np.array([c.x, c.y])


def _convert(xml: Path, pid: int, out: Path) -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = main(["convert", str(xml), "-o", str(out), "--planning-problem", str(pid)])
    return code, err.getvalue()


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(built=commonroad_file())
def test_every_form_commonroad_io_writes_converts_or_is_refused_in_one_line(built, tmp_path_factory):
    cr, pps = built
    folder = tmp_path_factory.mktemp("forms")
    xml = folder / "ZAM_Forms-1_1_T-1.xml"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        CommonRoadFileWriter(cr, pps, author="fcp tests", affiliation="", source="", tags=set()).write_to_file(
            str(xml), OverwriteExistingFile.ALWAYS)
    read, problems = commonroad.read(xml)  # what the file holds, as commonroad-io reads it back
    ids = sorted(problems.planning_problem_dict)
    for pid in ids:
        out = folder / f"{pid}.json"
        code, err = _convert(xml, pid, out)
        lines = [line for line in err.splitlines() if not line.startswith("fcp: warning:")]
        assert code in (0, 2), err
        if code == 2:  # refused: one line, naming the file
            assert len(lines) == 1 and lines[0].startswith(f"fcp: error: {xml}"), err
            continue
        assert lines == [], err
        sc = load_scenario(out)
        init = problems.planning_problem_dict[pid].initial_state
        ref = ReferencePath(sc.reference_path.waypoints)
        start = ref.to_cartesian(sc.ego.start.s, sc.ego.start.d)
        np.testing.assert_allclose(start, _xy(init.position), atol=1e-3)
        assert sc.ego.start.speed == pytest.approx(min(max(_centre(init.velocity), 0.0), sc.ego.vehicle.max_speed))
        k0 = math.floor(_centre(init.time_step) + 1e-9)
        assert (sc.source.planning_problem_id, sc.source.initial_time_step) == (pid, k0)
        if sc.goal.time is not None:
            his = [(float(s.time_step.end) - k0) * DT for s in problems.planning_problem_dict[pid].goal.state_list]
            assert any(sc.goal.time.hi == pytest.approx(min(h, 3600.0)) for h in his)
        written = {str(o.obstacle_id) for o in read.obstacles}
        for o in sc.obstacles:
            assert o.id in written
            if o.motion is not None:
                t = [s.t for s in o.motion.states]
                assert t[0] >= 0.0 and all(b > a for a, b in itertools.pairwise(t))
        # every static obstacle and every dynamic one still in the scene at the start is kept
        for o in read.static_obstacles:
            assert str(o.obstacle_id) in {x.id for x in sc.obstacles}
