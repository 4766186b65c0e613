"""Messages: model value → message → bytes → message → model value is exact; invariants hold."""

from __future__ import annotations

import dataclasses
import math
import typing
from pathlib import Path as FsPath

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from pydantic import ValidationError

from common import messages as m
from common import topics
from common.codec import decode, encode
from common.model import (
    Corridor,
    EgoFrenet,
    EgoState,
    FrenetObstacle,
    FrenetScene,
    Grid,
    ObjectKind,
    ObstacleKind,
    Partition,
    Path,
    PathResult,
    PathStatus,
    PerceivedObject,
    RoadLimits,
)
from common.scenario import Vehicle, load_scenario

SCENARIOS = sorted((FsPath(__file__).parents[2] / "scenarios").glob("*.json"))
FINITE = st.floats(allow_nan=False, allow_infinity=False)
IDS = st.text(alphabet="abcdef0123", min_size=1, max_size=5)
FAST = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
H = m.Header(stamp_ns=123, seq=4, source="test", cycle=9)


def farr(shape) -> st.SearchStrategy[np.ndarray]:
    return hnp.arrays(np.float64, shape, elements=FINITE)


def wire(msg):
    """Through the codec, as a receiving service sees it."""
    return decode(encode(msg), type(msg))


def assert_same(a, b, where="value"):
    """Exact equality of model values: dataclass fields, tuples, arrays bit for bit (NaN where NaN)."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        assert a.shape == b.shape and a.dtype == b.dtype, f"{where}: {a.shape}/{a.dtype} vs {b.shape}/{b.dtype}"
        if a.dtype.kind == "f":
            nan = np.isnan(a)
            assert np.array_equal(nan, np.isnan(b)), f"{where}: NaN positions differ"
            assert a[~nan].tobytes() == b[~nan].tobytes(), f"{where}: values differ"
        else:
            assert np.array_equal(a, b), where
    elif dataclasses.is_dataclass(a):
        assert type(a) is type(b), where
        for f in dataclasses.fields(a):
            assert_same(getattr(a, f.name), getattr(b, f.name), f"{where}.{f.name}")
    elif isinstance(a, (tuple, list)):
        assert type(a) is type(b) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, f"{where}[{i}]")
    elif isinstance(a, float):
        assert type(b) is float and struct_bits(a) == struct_bits(b), f"{where}: {a!r} vs {b!r}"
    else:
        assert type(a) is type(b) and a == b, f"{where}: {a!r} vs {b!r}"


def struct_bits(x: float) -> bytes:
    return np.float64(x).tobytes()


# -- strategies for model values -------------------------------------------------------
ego_states = st.builds(EgoState, x=FINITE, y=FINITE, yaw=FINITE, speed=FINITE, steer=FINITE, accel=FINITE, stamp=FINITE)
# an oracle's future (`--prediction recorded`): rows (τ from 0, increasing; x, y)
futures = st.lists(st.tuples(st.floats(0.01, 5.0), FINITE, FINITE), min_size=1, max_size=5).map(
    lambda rows: np.c_[np.cumsum([0.0] + [r[0] for r in rows[1:]]), [r[1] for r in rows], [r[2] for r in rows]])
objects = st.builds(
    PerceivedObject, id=IDS, kind=st.sampled_from(list(ObjectKind)), x=FINITE, y=FINITE, yaw=FINITE,
    speed=FINITE, length=st.floats(0.01, 20), width=st.floats(0.01, 20), future=st.none() | futures,
)


@st.composite
def obstacles(draw, oid: str, dynamic: bool, n: int) -> FrenetObstacle:
    predicted = prediction = None
    if dynamic and draw(st.booleans()):
        predicted = draw(hnp.arrays(np.float64, n, elements=st.just(math.nan) | FINITE))
        prediction = draw(farr(st.tuples(st.integers(0, 6), st.just(3))))
    return FrenetObstacle(
        id=oid, kind=draw(st.sampled_from(list(ObstacleKind))), members=tuple(draw(st.lists(IDS, max_size=3))),
        s=draw(FINITE), d=draw(FINITE), heading=draw(FINITE), speed=draw(FINITE), vs=draw(FINITE), vd=draw(FINITE),
        outline=draw(farr(st.tuples(st.integers(0, 6), st.just(2)))),
        points=draw(farr(st.tuples(st.integers(1, 10), st.just(2)))),
        footprint=draw(farr(st.tuples(st.integers(0, 6), st.just(2)))),
        dynamic=dynamic, predicted_d=predicted, prediction=prediction,
    )


@st.composite
def scenes(draw) -> FrenetScene:
    n = draw(st.integers(1, 30))
    ids = draw(st.lists(IDS, max_size=6, unique=True))
    obs = [draw(obstacles(i, draw(st.booleans()), n)) for i in ids]
    right = draw(st.floats(-20, 20))
    return FrenetScene(
        ego=EgoFrenet(s=draw(FINITE), d=draw(FINITE), phi=draw(FINITE), speed=draw(FINITE)),
        static=tuple(o for o in obs if not o.dynamic), dynamic=tuple(o for o in obs if o.dynamic),
        grid=Grid(s0=draw(FINITE), ds=draw(st.floats(0.01, 10)), n=n),
        road=RoadLimits(right=right, left=right + draw(st.floats(0.1, 20))),
    )


@st.composite
def partitions(draw) -> Partition:
    ids = draw(st.lists(IDS, max_size=8, unique=True))
    sides = [draw(st.sampled_from(["lower", "upper", "risk", "blocked"])) for _ in ids]
    sets = {s: tuple(i for i, x in zip(ids, sides) if x == s) for s in ("lower", "upper", "risk", "blocked")}
    return Partition(policy=draw(st.text(max_size=8)), **sets)


@st.composite
def corridors(draw) -> Corridor:
    n = draw(st.integers(1, 120))
    return Corridor(s=draw(farr(n)), d_lb=draw(farr(n)), d_ub=draw(farr(n)), blocked=draw(hnp.arrays(np.bool_, n)))


@st.composite
def results(draw) -> PathResult:
    n = draw(st.integers(1, 120))
    p = Path(*(draw(farr(n)) for _ in range(3)), draw(farr(n - 1)), *(draw(farr(n)) for _ in range(4)))
    return PathResult(
        status=draw(st.sampled_from(list(PathStatus))), path=p, cost=draw(FINITE), iterations=draw(st.integers(0, 10**6)),
        solve_ms=draw(st.floats(0, 1e4)), max_slack=draw(st.floats(0, 10)), solver=draw(st.text(max_size=8)),
        message=draw(st.text(max_size=20)),
    )


# -- round trips ------------------------------------------------------------------------
@FAST
@given(scene=scenes(), ego=ego_states)
def test_frenet_scene_round_trip(scene, ego):
    msg = wire(m.FrenetObstaclesMsg.from_scene(scene, H, ego))
    assert_same(msg.to_scene(), scene, "scene")
    back = msg.ego_map()
    assert (back.x, back.y, back.yaw, back.speed) == (ego.x, ego.y, ego.yaw, scene.ego.speed)


def test_sparse_prediction_travels_without_nan():
    pd = np.full(10, np.nan)
    pd[3:7] = [0.5, 0.25, -0.0, 1.0]
    ob = FrenetObstacle("p", ObstacleKind.PEDESTRIAN, ("p",), 5.0, 1.0, 0.0, 1.0, 1.0, 0.0, np.zeros((4, 2)), np.ones((3, 2)),
                        np.zeros((4, 2)), True, pd, np.zeros((2, 3)))
    msg = m.FrenetObstacleMsg.from_obstacle(ob, 10)
    assert msg.predicted_knots.tolist() == [3, 4, 5, 6] and not np.isnan(msg.predicted_d).any()
    assert_same(wire_obstacle(msg).to_obstacle(10), ob)
    with pytest.raises(ValueError, match="grid has 12 knots"):
        m.FrenetObstacleMsg.from_obstacle(ob, 12)


def wire_obstacle(ob: m.FrenetObstacleMsg) -> m.FrenetObstacleMsg:
    scene = m.FrenetObstaclesMsg(
        header=H, ego=m.FrenetEgoMsg(s=0, d=0, phi=0, speed=0, x=0, y=0, yaw=0), grid=m.GridMsg(s0=0, ds=1, n=10),
        road=m.RoadMsg(right=-1, left=1), static=[] if ob.dynamic else [ob], dynamic=[ob] if ob.dynamic else [],
    )
    back = wire(scene)
    return (back.dynamic or back.static)[0]


@FAST
@given(p=partitions(), epoch=st.integers(0, 2**40))
def test_partition_round_trip(p, epoch):
    msg = wire(m.PartitionMsg.from_partition(p, H, governor="decision-1", epoch=epoch))
    assert_same(msg.to_partition(), p)
    assert (msg.governor, msg.epoch) == ("decision-1", epoch)


@FAST
@given(c=corridors())
def test_corridor_round_trip(c):
    back = wire(m.CorridorMsg.from_corridor(c, H, governor="g", epoch=3)).to_corridor()
    assert_same(back, c)
    assert back.first_blocked_s == c.first_blocked_s


@FAST
@given(r=results(), stop=st.none() | FINITE)
def test_path_result_round_trip(r, stop):
    msg = wire(m.LocalPathMsg.from_result(r, H, stop_s=stop, governor="g", epoch=1))
    assert_same(msg.to_result(), dataclasses.replace(r, stop_s=stop))  # the stop travels back too
    assert_same(msg.to_path(), r.path)
    assert msg.stop_s == stop


@FAST
@given(objs=st.lists(objects, max_size=6, unique_by=lambda o: o.id), ego=ego_states)
def test_object_list_round_trip(objs, ego):
    msg = wire(m.ObjectListMsg.from_perception(objs, ego, H))
    assert_same(msg.to_objects(), objs)
    assert_same(msg.to_ego(), ego)


@FAST
@given(ego=ego_states)
def test_vehicle_state_round_trip(ego):
    v = Vehicle(length=0.44, width=0.25, lf=0.15, lr=0.14, max_steer=0.35, max_speed=3, max_accel=1.5, max_decel=3)
    msg = wire(m.VehicleStateMsg.from_ego(ego, v, H))
    assert_same(msg.to_ego(), ego)
    assert msg.vehicle.to_vehicle() == v
    assert msg.vehicle.to_vehicle().u_max == pytest.approx(v.lr / (v.lf + v.lr) * v.max_steer)


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.stem)
def test_reference_path_from_every_scenario(path):
    sc = load_scenario(path)
    msg = wire(m.ReferencePathMsg.from_scenario(sc, H))
    assert msg.waypoints.tolist() == [list(w) for w in sc.reference_path.waypoints]
    assert msg.road() == RoadLimits(right=sc.road.right_limit, left=sc.road.left_limit)
    assert (msg.goal_s, msg.cruise_speed, msg.scenario) == (sc.goal.s, sc.ego.cruise_speed, sc.name)
    assert msg.to_reference_path().length > 0
    assert m.VehicleParams.from_vehicle(sc.ego.vehicle).to_vehicle() == sc.ego.vehicle
    physical = sc.ego.vehicle.model_copy(update={"physical_decel": sc.ego.vehicle.max_decel + 1.5})
    assert wire(m.VehicleParams.from_vehicle(physical)).to_vehicle() == physical  # the physical envelope travels too



def test_a_road_varying_along_s_crosses_the_wire_on_the_route_and_the_scene():
    sc = load_scenario(SCENARIOS[0])
    data = sc.model_dump()
    data["format"] = "fcp-scenario/2"
    data["road"]["profile"] = {"s": [0.0, 40.0, 80.0], "right": [-2.5, -1.0, -2.0], "left": [5.25, 3.0, 4.0]}
    profiled = type(sc).model_validate(data)
    road = wire(m.ReferencePathMsg.from_scenario(profiled, H)).road()
    assert road == profiled.road.limits() and road.profile[1] == (40.0, -1.0, 3.0)
    assert m.RoadMsg.from_road(road).to_road() == road
    with pytest.raises(ValidationError, match="profile_s must increase"):
        m.RoadMsg(right=-3, left=3, profile=np.array([[-1.0, 1.0], [-1.0, 1.0]]), profile_s=np.array([1.0, 1.0]))

# -- construction-side validation ------------------------------------------------------
def test_literals_match_the_model_enums():
    def literal(model, field):
        return set(typing.get_args(model.model_fields[field].annotation))

    assert literal(m.PerceivedObjectMsg, "kind") == {k.value for k in ObjectKind}
    assert literal(m.FrenetObstacleMsg, "kind") == {k.value for k in ObstacleKind}
    assert literal(m.LocalPathMsg, "status") == {s.value for s in PathStatus}


def test_messages_own_read_only_copies_of_their_arrays():
    s = np.arange(4.0)
    c = m.CorridorMsg.from_corridor(Corridor(s, s - 1, s + 1, np.zeros(4, bool)), H, "g", 0)
    s[0] = 99.0
    assert c.s[0] == 0.0
    with pytest.raises(ValueError):
        c.d_lb[0] = 1.0
    with pytest.raises(ValidationError):
        c.epoch = 2  # frozen


@pytest.mark.parametrize("times", [[0.5, 1.0], [0.0, 1.0, 1.0], [0.0, 2.0, 1.0]])
def test_a_future_must_start_now_and_go_forward_in_time(times):
    o = m.PerceivedObjectMsg(id="a", kind="vehicle", x=0, y=0, yaw=0, speed=1, length=4, width=2)
    with pytest.raises(ValidationError, match="future: its times must start at 0 and increase"):
        m.PerceivedObjectMsg(**{**o.__dict__, "future": np.c_[times, np.zeros((len(times), 2))]})


@pytest.mark.parametrize(
    "build, reason",
    [
        (lambda c: m.CorridorMsg(**{**c.__dict__, "d_ub": np.zeros(3)}), "lengths differ"),
        (lambda c: m.CorridorMsg(**{**c.__dict__, "s": np.zeros((4, 2))}), "shape"),
        (lambda c: m.CorridorMsg(**{**c.__dict__, "s": ["a", "b", "c", "d"]}), "numeric"),
        (lambda c: m.CorridorMsg(**{**c.__dict__, "s": np.r_[0, 1, np.nan, 3]}), "NaN"),
        (lambda c: m.CorridorMsg(**{**c.__dict__, "blocked": [0, 0, 0, 0]}), "bool"),
        (lambda c: m.CorridorMsg(**{**c.__dict__, "epoch": np.int64(1)}), "epoch"),
        (lambda c: m.CorridorMsg(**{**c.__dict__, "extra": 1}), "extra"),
    ],
)
def test_invalid_construction_is_refused(build, reason):
    c = m.CorridorMsg(header=H, s=np.arange(4.0), d_lb=-np.ones(4), d_ub=np.ones(4), blocked=[False] * 4,
                      governor="g", epoch=0)
    with pytest.raises(ValidationError, match=reason):
        build(c)


def test_no_stage_can_publish_nan():
    p = Path(*(np.zeros(3) for _ in range(3)), np.zeros(2), *(np.zeros(3) for _ in range(4)))
    with pytest.raises(ValidationError, match="cost"):
        m.LocalPathMsg.from_result(PathResult(PathStatus.OPTIMAL, p, math.inf, 0, 1.0), H, None, "g", 0)
    # a fallback path has no objective value: it travels with cost None, not NaN
    assert m.LocalPathMsg.from_result(PathResult(PathStatus.FALLBACK, p, math.nan, 0, 1.0), H, None, "g", 0).cost is None
    with pytest.raises(ValidationError, match="speed"):
        m.CommandMsg(header=H, speed=math.nan, accel=0, steer=0, stop=True, reason="x", path_cycle=None)


def test_partition_sets_must_be_disjoint():
    with pytest.raises(ValidationError, match="duplicate"):
        m.PartitionMsg.from_partition(Partition(("a",), ("a",), (), (), "cost"), H, "g", 0)


def test_local_path_needs_n_minus_one_inputs():
    z = np.zeros(5)
    with pytest.raises(ValidationError, match="u 5"):
        m.LocalPathMsg.from_result(PathResult(PathStatus.OPTIMAL, Path(z, z, z, z, z, z, z, z), 0, 0, 0), H, None, "g", 0)


def test_header_for_cycle_and_key_registry():
    assert m.Header.for_cycle(42).cycle == 42
    assert m.message_for_key(topics.corridor("car2")) is m.CorridorMsg
    assert m.message_for_key(topics.local_path()) is m.LocalPathMsg
    assert m.message_for_key(topics.diag("ego", "decision")) is m.DiagnosticsMsg
    assert m.message_for_key(topics.events("ego", "decision")) is m.AdminEventMsg
    assert m.message_for_key(topics.alive("ego", "decision", "i1")) is None
    assert m.message_for_key("other/ego/corridor") is None
    assert set(m.CHANNEL_MESSAGES) == set(topics.Channel)


def test_bounds_settings_carry_every_field_of_the_bounds_config():
    # the bounds node sends BoundsSettings.of(config) with each corridor, the optimizer plans with
    # settings.to(BoundsConfig): a field added to one and not the other breaks a node at its first cycle
    from common.messages import BoundsSettings
    from services.bounds.config import BoundsConfig

    assert set(BoundsSettings.model_fields) == set(BoundsConfig.model_fields)
    config = BoundsConfig(road_margin=0.35, ego_margin=0.05, longitudinal_dilation=False)
    assert BoundsSettings.of(config).to(BoundsConfig) == config
