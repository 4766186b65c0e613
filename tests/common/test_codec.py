"""Codec: every message round-trips bit-exactly; malformed payloads raise DecodeError."""

from __future__ import annotations

import math

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from common import messages as m
from common.codec import DecodeError, decode, encode, header_of

FINITE = st.floats(allow_nan=False, allow_infinity=False)  # includes ±0, subnormals, ±max
TEXT = st.text(max_size=12)
IDS = st.text(alphabet="abcdefgh0123456789", min_size=1, max_size=6)
COUNT = st.integers(0, 2**63 - 1)
POS = st.floats(min_value=1e-6, max_value=1e6)

FAST = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def farr(n: int | st.SearchStrategy[int], cols: int | None = None) -> st.SearchStrategy[np.ndarray]:
    shape = n if cols is None else st.tuples(n if isinstance(n, st.SearchStrategy) else st.just(n), st.just(cols))
    if isinstance(shape, int):
        shape = (shape,)
    return hnp.arrays(np.float64, shape, elements=FINITE)


headers = st.builds(m.Header, stamp_ns=COUNT, seq=COUNT, source=TEXT, cycle=COUNT)
vehicles = st.builds(m.VehicleParams, **{k: POS for k in m.VehicleParams.model_fields})
ego_states = st.builds(m.EgoStateMsg, **{k: FINITE for k in m.EgoStateMsg.model_fields})


@st.composite
def reference_paths(draw: st.DrawFn) -> m.ReferencePathMsg:
    right = draw(st.floats(-100, 100))
    return m.ReferencePathMsg(
        header=draw(headers), scenario=draw(TEXT), waypoints=draw(farr(st.integers(2, 30), 2)),
        right_limit=right, left_limit=right + draw(st.floats(0.1, 50)), lane_width=draw(POS),
        goal_s=draw(FINITE), cruise_speed=draw(POS),
    )


@st.composite
def vehicle_states(draw: st.DrawFn) -> m.VehicleStateMsg:
    e = draw(ego_states)
    return m.VehicleStateMsg(header=draw(headers), vehicle=draw(vehicles), **e.model_dump())


perceived = st.builds(
    m.PerceivedObjectMsg, id=IDS, kind=st.sampled_from(["vehicle", "pedestrian"]), x=FINITE, y=FINITE,
    yaw=FINITE, speed=FINITE, length=POS, width=POS,
)


@st.composite
def object_lists(draw: st.DrawFn) -> m.ObjectListMsg:
    objs = draw(st.lists(perceived, max_size=6, unique_by=lambda o: o.id))
    return m.ObjectListMsg(header=draw(headers), ego=draw(ego_states), objects=objs)


@st.composite
def frenet_obstacle(draw: st.DrawFn, oid: str, dynamic: bool, n: int) -> m.FrenetObstacleMsg:
    knots = values = prediction = None
    if dynamic and draw(st.booleans()):
        knots = np.array(sorted(draw(st.sets(st.integers(0, n - 1), max_size=n))), dtype=np.uint32)
        values = draw(farr(len(knots)))
        prediction = draw(farr(st.integers(0, 8), 3))
    return m.FrenetObstacleMsg(
        id=oid, kind=draw(st.sampled_from(["vehicle", "pedestrian", "pedestrian_cluster"])),
        members=draw(st.lists(IDS, max_size=3)), s=draw(FINITE), d=draw(FINITE), heading=draw(FINITE),
        speed=draw(FINITE), vs=draw(FINITE), vd=draw(FINITE), outline=draw(farr(st.integers(0, 6), 2)),
        points=draw(farr(st.integers(1, 12), 2)), footprint=draw(farr(st.integers(0, 6), 2)),
        dynamic=dynamic, predicted_knots=knots, predicted_d=values, prediction=prediction,
    )


@st.composite
def frenet_obstacles(draw: st.DrawFn) -> m.FrenetObstaclesMsg:
    n = draw(st.integers(1, 40))
    ids = draw(st.lists(IDS, max_size=6, unique=True))
    flags = [draw(st.booleans()) for _ in ids]
    obs = [draw(frenet_obstacle(i, f, n)) for i, f in zip(ids, flags)]
    right = draw(st.floats(-50, 50))
    return m.FrenetObstaclesMsg(
        header=draw(headers),
        ego=m.FrenetEgoMsg(**{k: draw(FINITE) for k in m.FrenetEgoMsg.model_fields}),
        grid=m.GridMsg(s0=draw(FINITE), ds=draw(POS), n=n),
        road=m.RoadMsg(right=right, left=right + draw(st.floats(0.1, 20))),
        static=[o for o in obs if not o.dynamic], dynamic=[o for o in obs if o.dynamic],
    )


@st.composite
def partitions(draw: st.DrawFn) -> m.PartitionMsg:
    ids = draw(st.lists(IDS, max_size=8, unique=True))
    sides = [draw(st.sampled_from(["lower", "upper", "risk", "blocked"])) for _ in ids]
    return m.PartitionMsg(
        header=draw(headers), policy=draw(TEXT), governor=draw(TEXT), epoch=draw(COUNT),
        **{side: [i for i, s in zip(ids, sides) if s == side] for side in ("lower", "upper", "risk", "blocked")},
    )


@st.composite
def corridors(draw: st.DrawFn) -> m.CorridorMsg:
    n = draw(st.integers(1, 120))
    return m.CorridorMsg(
        header=draw(headers), s=draw(farr(n)), d_lb=draw(farr(n)), d_ub=draw(farr(n)),
        blocked=draw(st.lists(st.booleans(), min_size=n, max_size=n)), governor=draw(TEXT), epoch=draw(COUNT),
    )


@st.composite
def local_paths(draw: st.DrawFn) -> m.LocalPathMsg:
    n = draw(st.integers(1, 120))
    arrays = {f: draw(farr(n)) for f in ("s", "d", "phi", "x", "y", "yaw", "kappa")}
    return m.LocalPathMsg(
        header=draw(headers), status=draw(st.sampled_from(["optimal", "slacked", "fallback"])), u=draw(farr(n - 1)),
        cost=draw(FINITE), iterations=draw(COUNT), solve_ms=draw(st.floats(0, 1e6)), max_slack=draw(st.floats(0, 1e3)),
        solver=draw(TEXT), message=draw(TEXT), stop_s=draw(st.none() | FINITE), governor=draw(TEXT),
        epoch=draw(COUNT), **arrays,
    )


commands = st.builds(
    m.CommandMsg, header=headers, speed=FINITE, accel=FINITE, steer=FINITE, stop=st.booleans(), reason=TEXT,
    path_cycle=st.none() | COUNT,
)
diagnostics = st.builds(
    m.DiagnosticsMsg, header=headers, service=TEXT, instance=TEXT, pid=COUNT, state=TEXT, published=COUNT,
    received=COUNT, rejected=COUNT, dropped=COUNT, errors=COUNT,
    rejected_by_key=st.dictionaries(TEXT, COUNT, max_size=3), dropped_by_key=st.dictionaries(TEXT, COUNT, max_size=3),
    rates_hz=st.dictionaries(TEXT, st.floats(0, 1e6), max_size=3), latency_ms=st.dictionaries(TEXT, FINITE, max_size=3),
    notes=st.lists(TEXT, max_size=3),
)
admin_events = st.builds(
    m.AdminEventMsg, header=headers, service=TEXT, instance=TEXT, event=TEXT,
    detail=st.dictionaries(TEXT, TEXT, max_size=3),
)

STRATEGIES = {
    m.ReferencePathMsg: reference_paths(),
    m.VehicleStateMsg: vehicle_states(),
    m.ObjectListMsg: object_lists(),
    m.FrenetObstaclesMsg: frenet_obstacles(),
    m.PartitionMsg: partitions(),
    m.CorridorMsg: corridors(),
    m.LocalPathMsg: local_paths(),
    m.CommandMsg: commands,
    m.DiagnosticsMsg: diagnostics,
    m.AdminEventMsg: admin_events,
}
ANY_MESSAGE = st.one_of(*STRATEGIES.values())


def test_every_message_type_has_a_strategy():
    assert set(STRATEGIES) == set(m.Message.__args__)


def _bits(a: np.ndarray) -> bytes:
    return np.ascontiguousarray(a).tobytes()


@FAST
@given(msg=ANY_MESSAGE)
def test_round_trip_is_exact(msg):
    data = encode(msg)
    back = decode(data, type(msg))
    assert back == msg
    assert encode(back) == data  # bit-exact: floats and arrays re-encode to the same bytes
    for name in type(msg).model_fields:
        a, b = getattr(msg, name), getattr(back, name)
        if isinstance(a, np.ndarray):
            assert b.dtype == a.dtype and b.shape == a.shape and _bits(a) == _bits(b)
            assert not b.flags.writeable


@FAST
@given(msg=ANY_MESSAGE)
def test_encode_is_msgpack_of_the_model_dump(msg):
    assert msgpack.unpackb(encode(msg)) == msg.model_dump()


@FAST
@given(msg=ANY_MESSAGE)
def test_decoding_as_another_type_fails(msg):
    other = m.CommandMsg if not isinstance(msg, m.CommandMsg) else m.AdminEventMsg
    with pytest.raises(DecodeError):
        decode(encode(msg), other)


def test_a_header_is_read_without_the_rest_of_the_message():
    msg = m.CorridorMsg(header=m.Header(stamp_ns=5, seq=1, source="bounds", cycle=42, run="r1"), s=np.arange(3.0),
                        d_lb=-np.ones(3), d_ub=np.ones(3), blocked=[False] * 3, governor="g", epoch=0)
    raw = encode(msg)
    assert header_of(raw) == {"stamp_ns": 5, "seq": 1, "source": "bounds", "cycle": 42, "run": "r1", "frame_ns": 0,
                               "sim_time": None}
    broken = msgpack.packb({"header": {"cycle": 7}, "s": "not an array"})
    assert header_of(broken) == {"cycle": 7}  # the rest is not checked
    for garbage in (b"\xc1", msgpack.packb([1, 2]), msgpack.packb({"header": 3}), msgpack.packb({"x": 1})):
        assert header_of(garbage) is None


def test_negative_zero_and_extremes_survive():
    x = np.array([-0.0, 5e-324, -1.7976931348623157e308, 1.7976931348623157e308, math.pi])
    c = m.CorridorMsg(header=m.Header.for_cycle(1), s=x, d_lb=x, d_ub=x, blocked=[False] * 5, governor="", epoch=0)
    back = decode(encode(c), m.CorridorMsg)
    assert _bits(back.s) == _bits(x) and math.copysign(1.0, back.s[0]) == -1.0


# -- malformed payloads ----------------------------------------------------------------
@settings(max_examples=300, deadline=None)
@given(data=st.binary(max_size=200))
def test_random_bytes_raise_decode_error_only(data):
    for model in (m.LocalPathMsg, m.FrenetObstaclesMsg, m.CommandMsg):
        try:
            decode(data, model)
        except DecodeError as err:
            assert str(err)
        else:  # random bytes cannot be a valid message: every message has a header
            pytest.fail("random bytes decoded")


def _cmd() -> m.CommandMsg:
    return m.CommandMsg(header=m.Header(stamp_ns=1, seq=2, source="t", cycle=3), speed=1.0, accel=0.5,
                        steer=0.1, stop=False, reason="", path_cycle=7)


def _path(n: int = 5) -> m.LocalPathMsg:
    z = np.linspace(0.0, 1.0, n)
    return m.LocalPathMsg(
        header=m.Header.for_cycle(1), status="optimal", s=z, d=z, phi=z, u=z[:-1], x=z, y=z, yaw=z, kappa=z,
        cost=1.0, iterations=3, solve_ms=0.5, max_slack=0.0, solver="ipopt", message="", stop_s=None,
        governor="g", epoch=0,
    )


def _mutated(msg, **changes) -> bytes:
    d = msgpack.unpackb(encode(msg))
    for path, value in changes.items():
        node = d
        *parents, leaf = path.split("__")
        for p in parents:
            node = node[p]
        if value is _DELETE:
            del node[leaf]
        else:
            node[leaf] = value
    return msgpack.packb(d)


_DELETE = object()


@pytest.mark.parametrize(
    "changes, reason",
    [
        ({"speed": "1.0"}, "speed"),  # numeric string: no coercion
        ({"speed": True}, "speed"),
        ({"stop": 1}, "stop"),
        ({"path_cycle": 7.0}, "path_cycle"),
        ({"path_cycle": -1}, "path_cycle"),
        ({"header__seq": -1}, "header.seq"),
        ({"header__cycle": "3"}, "header.cycle"),
        ({"header": [1, 2, "t", 3]}, "header"),
        ({"speed": _DELETE}, "speed"),
        ({"header__source": _DELETE}, "header.source"),
        ({"bogus": 1}, "bogus"),
        ({"speed": math.nan}, "speed"),
        ({"steer": math.inf}, "steer"),
        ({"accel": -math.inf}, "accel"),
    ],
)
def test_malformed_command_is_rejected_with_a_reason(changes, reason):
    with pytest.raises(DecodeError) as err:
        decode(_mutated(_cmd(), **changes), m.CommandMsg)
    assert reason in str(err.value)


@pytest.mark.parametrize(
    "changes, reason",
    [
        ({"u": np.zeros(5).tobytes()}, "u 5"),  # u must have n − 1 entries
        ({"d": np.zeros(4).tobytes()}, "d 4"),
        ({"kappa": b"\x00" * 12}, "whole number"),  # not a whole float64
        ({"s": [0.0, 0.25, 0.5, 0.75, 1.0]}, "must be bytes"),  # lists are not the wire form
        ({"yaw": np.r_[0.0, np.nan, 0, 0, 0].tobytes()}, "NaN"),
        ({"x": np.r_[0.0, 0, 0, 0, np.inf].tobytes()}, "NaN or inf"),
        ({"status": "great"}, "status"),
        ({"solve_ms": -1.0}, "solve_ms"),
        ({"stop_s": math.nan}, "stop_s"),
        ({"cost": math.nan}, "cost"),
    ],
)
def test_malformed_local_path_is_rejected(changes, reason):
    with pytest.raises(DecodeError) as err:
        decode(_mutated(_path(), **changes), m.LocalPathMsg)
    assert reason in str(err.value)


@FAST
@given(n=st.integers(2, 60), data=st.data())
def test_nan_or_inf_anywhere_in_an_array_is_rejected(n, data):
    bad = data.draw(st.sampled_from([math.nan, math.inf, -math.inf, -math.nan]))
    field = data.draw(st.sampled_from(["s", "d", "phi", "u", "x", "y", "yaw", "kappa"]))
    size = n - 1 if field == "u" else n
    arr = np.linspace(0.0, 1.0, size)
    arr[data.draw(st.integers(0, size - 1))] = bad
    with pytest.raises(DecodeError, match="NaN or inf"):
        decode(_mutated(_path(n), **{field: arr.tobytes()}), m.LocalPathMsg)


def test_mismatched_corridor_lengths_are_rejected():
    c = m.CorridorMsg(header=m.Header.for_cycle(0), s=np.arange(4.0), d_lb=-np.ones(4), d_ub=np.ones(4),
                      blocked=[False] * 4, governor="g", epoch=1)
    for field, value in [("d_ub", np.ones(3).tobytes()), ("blocked", [False] * 5), ("s", b"")]:
        with pytest.raises(DecodeError, match="lengths differ|no knots"):
            decode(_mutated(c, **{field: value}), m.CorridorMsg)


def test_point_arrays_need_whole_rows_and_obstacle_invariants_hold():
    rng = np.random.default_rng(0)
    ob = m.FrenetObstacleMsg(
        id="a", kind="vehicle", members=["a"], s=1, d=2, heading=0, speed=1, vs=1, vd=0,
        outline=rng.normal(size=(5, 2)), points=rng.normal(size=(8, 2)), footprint=rng.normal(size=(5, 2)),
        dynamic=True, predicted_knots=np.array([1, 2, 3]), predicted_d=np.zeros(3), prediction=np.zeros((4, 3)),
    )
    msg = m.FrenetObstaclesMsg(
        header=m.Header.for_cycle(0), ego=m.FrenetEgoMsg(s=0, d=0, phi=0, speed=0, x=0, y=0, yaw=0),
        grid=m.GridMsg(s0=0, ds=1, n=10), road=m.RoadMsg(right=-3, left=3), static=[], dynamic=[ob],
    )
    assert decode(encode(msg), m.FrenetObstaclesMsg) == msg
    d = msgpack.unpackb(encode(msg))
    cases = [
        (lambda o: o.update(points=np.zeros(3).tobytes()), "whole number"),  # 3 floats ≠ whole [s, d] rows
        (lambda o: o.update(prediction=np.zeros(4).tobytes()), "whole number"),
        (lambda o: o.update(points=b""), "points is empty"),
        (lambda o: o.update(predicted_d=np.zeros(2).tobytes()), "predicted_knots has 3"),
        (lambda o: o.update(predicted_knots=np.array([3, 2, 1], "<u4").tobytes()), "increasing"),
        (lambda o: o.update(predicted_knots=np.array([1, 2, 10], "<u4").tobytes()), "beyond grid"),
        (lambda o: o.update(predicted_knots=None), "go together"),
        (lambda o: o.update(dynamic=False), "dynamic"),  # a static obstacle in the dynamic list
        (lambda o: o.update(kind="truck"), "kind"),
    ]
    for mutate, reason in cases:
        bad = {**d, "dynamic": [dict(d["dynamic"][0])]}
        mutate(bad["dynamic"][0])
        with pytest.raises(DecodeError) as err:
            decode(msgpack.packb(bad), m.FrenetObstaclesMsg)
        assert reason in str(err.value), (reason, str(err.value))
    dup = {**d, "static": [{**d["dynamic"][0], "dynamic": False}]}
    with pytest.raises(DecodeError, match="duplicate obstacle ids"):
        decode(msgpack.packb(dup), m.FrenetObstaclesMsg)


@pytest.mark.parametrize(
    "payload, reason",
    [
        (msgpack.packb([1, 2, 3]), "expected a msgpack map"),
        (msgpack.packb(None), "expected a msgpack map"),
        (msgpack.packb({1: 2}), "not msgpack"),  # non-string map keys
        (encode(_cmd()) + b"\x00", "not msgpack"),  # trailing garbage
        (encode(_cmd())[:-3], "not msgpack"),  # truncated
        (b"", "not msgpack"),
    ],
)
def test_non_message_payloads(payload, reason):
    with pytest.raises(DecodeError, match=reason):
        decode(payload, m.CommandMsg)


def test_decode_error_is_a_value_error():
    assert issubclass(DecodeError, ValueError)


def test_a_header_without_a_run_id_decodes_as_outside_any_run():
    """Logs recorded before run ids: the header's `run` is optional, '' when absent; a run id round-trips."""
    msg = m.CommandMsg(header=m.Header(stamp_ns=5, seq=1, source="tracker", cycle=2, run="r1"), speed=1.0, accel=0.0,
                     steer=0.0, stop=False, reason="", path_cycle=None)
    assert decode(encode(msg), m.CommandMsg).header.run == "r1"
    old = msgpack.unpackb(encode(msg))
    del old["header"]["run"]
    assert decode(msgpack.packb(old), m.CommandMsg).header == m.Header(stamp_ns=5, seq=1, source="tracker", cycle=2)
    assert decode(msgpack.packb(old), m.CommandMsg).header.run == ""
