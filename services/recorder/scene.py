"""The Foxglove view of a drive: `foxglove.SceneUpdate` and `foxglove.FrameTransform` messages built
with the official Foxglove SDK types (protobuf), and one telemetry message per planning cycle.

Pure: planner messages in, `ViewMessage`s (topic, schema, encoded bytes) out; the recorder writes
them into the MCAP file and the live view hands them to the SDK's WebSocket server.

Seeking: Foxglove shows, after a seek, the newest message of each topic before the seek time. So
every scene message is complete for the entities of its topic: each replaces everything its topic
drew before (a leading delete-all), and the driven trajectory is re-sent whole (points thinned to
`trajectory_spacing`) rather than as persistent segments that a seek would lose.
"""

from __future__ import annotations

import json
from collections import OrderedDict
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from foxglove.messages import (
    Color,
    CubePrimitive,
    FrameTransform,
    KeyValuePair,
    LinePrimitive,
    LinePrimitiveLineType,
    Point3,
    Pose,
    PosesInFrame,
    Quaternion,
    SceneEntity,
    SceneEntityDeletion,
    SceneEntityDeletionType,
    SceneUpdate,
    Timestamp,
    Vector3,
)
from pydantic import BaseModel

from common.frenet import ReferencePath
from common.messages import (
    CommandMsg,
    CorridorMsg,
    FrenetObstacleMsg,
    FrenetObstaclesMsg,
    LocalPathMsg,
    ObjectListMsg,
    PartitionMsg,
    ReferencePathMsg,
    VehicleParams,
    VehicleStateMsg,
)
from services.recorder.config import RecorderConfig

MAP_FRAME = "map"
EGO_FRAME = "ego"
SCENE_ROOT = "scene"  # viewer topics are scene/<v>/<what>: outside fcp/**, never replayed onto Zenoh
PROTOBUF = "protobuf"
JSON = "json"
SCENE_SCHEMA = SceneUpdate.get_schema()
TRANSFORM_SCHEMA = FrameTransform.get_schema()
POSES_SCHEMA = PosesInFrame.get_schema()
TELEMETRY_SCHEMA_NAME = "fcp.Telemetry"
JSON_SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"


@dataclass(frozen=True)
class ViewMessage:
    """One encoded viewer message: its topic, schema (name, encoding, bytes) and payload."""

    topic: str
    schema_name: str
    schema_encoding: str  # "protobuf" (a FileDescriptorSet) or "jsonschema"
    schema_data: bytes
    message_encoding: str  # "protobuf" or "json"
    data: bytes


#: The viewer topics of a namespace (scene/<v>/<what>) and the schema each carries.
SCENE_TOPICS = ("route", "ego", "trajectory", "obstacles", "corridor", "path")
TRANSFORM_TOPIC = "tf"
POSES_TOPIC = "path_poses"  # the local path's knots as poses (x, y, yaw): arrows in the 3D panel
TELEMETRY_TOPIC = "telemetry"
_KEEP_CYCLES = 32  # cycles whose stage stamps (telemetry) and partition policies (corridors) are held


def view_channels(namespace: str) -> list[ViewMessage]:
    """One empty message per viewer topic of `namespace`: what a live view advertises before any data."""
    root = f"{SCENE_ROOT}/{namespace}"
    out = [ViewMessage(f"{root}/{w}", SCENE_SCHEMA.name, SCENE_SCHEMA.encoding, SCENE_SCHEMA.data, PROTOBUF, b"")
           for w in SCENE_TOPICS]
    out.append(ViewMessage(f"{root}/{TRANSFORM_TOPIC}", TRANSFORM_SCHEMA.name, TRANSFORM_SCHEMA.encoding,
                           TRANSFORM_SCHEMA.data, PROTOBUF, b""))
    out.append(ViewMessage(f"{root}/{POSES_TOPIC}", POSES_SCHEMA.name, POSES_SCHEMA.encoding, POSES_SCHEMA.data,
                           PROTOBUF, b""))
    out.append(ViewMessage(f"{root}/{TELEMETRY_TOPIC}", TELEMETRY_SCHEMA_NAME, "jsonschema", TELEMETRY_SCHEMA_DATA,
                           JSON, b""))
    return out


def _proto(topic: str, msg: SceneUpdate | FrameTransform | PosesInFrame) -> ViewMessage:
    schema = msg.get_schema()
    return ViewMessage(topic, schema.name, schema.encoding, schema.data, PROTOBUF, msg.encode())


# -- drawing helpers -----------------------------------------------------------------------
Rgba = tuple[float, float, float, float]
ROUTE, ROAD, EGO, TRAJ = (0.2, 0.7, 0.2, 0.8), (0.1, 0.1, 0.1, 1.0), (0.25, 0.41, 0.88, 0.9), (1.0, 0.55, 0.0, 1.0)
VEHICLE, PEDESTRIAN, DYNAMIC = (0.5, 0.5, 0.5, 1.0), (0.12, 0.47, 0.71, 1.0), (0.84, 0.15, 0.16, 1.0)
LOWER, UPPER, PATH, FALLBACK = (0.84, 0.15, 0.16, 1.0), (0.12, 0.47, 0.71, 1.0), (0.0, 0.75, 1.0, 1.0), (1, 0, 0, 1.0)
RISK, BLOCKED = (1.0, 0.6, 0.0, 1.0), (0.6, 0.0, 0.6, 1.0)
#: Obstacle colour by the governor's side (Partition): below the corridor like the lower bound,
#: above like the upper bound; no side (not partitioned, e.g. dynamic) keeps the kind's colour.
SIDE_COLOR: Mapping[str, Rgba] = {"lower": LOWER, "upper": UPPER, "risk": RISK, "blocked": BLOCKED}


def _time(t_ns: int) -> Timestamp:
    return Timestamp(sec=t_ns // 1_000_000_000, nsec=t_ns % 1_000_000_000)


def _color(c: Rgba) -> Color:
    return Color(r=float(c[0]), g=float(c[1]), b=float(c[2]), a=float(c[3]))


def _identity() -> Pose:
    return Pose(position=Vector3(x=0.0, y=0.0, z=0.0), orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0))


def _yaw(yaw: float) -> Quaternion:
    return Quaternion(x=0.0, y=0.0, z=float(np.sin(0.5 * yaw)), w=float(np.cos(0.5 * yaw)))


def _line(xy: np.ndarray, color: Rgba, width: float, loop: bool = False, z: float = 0.0) -> LinePrimitive:
    pts = [Point3(x=x, y=y, z=z) for x, y in np.asarray(xy, dtype=float).reshape(-1, 2).tolist()]
    return LinePrimitive(type=LinePrimitiveLineType.LineLoop if loop else LinePrimitiveLineType.LineStrip,
                         pose=_identity(), thickness=width, scale_invariant=False, points=pts, color=_color(color))


def _entity(eid: str, t_ns: int, *, lines: Sequence[LinePrimitive] = (), cubes: Sequence[CubePrimitive] = (),
            metadata: Mapping[str, str] | None = None, frame: str = MAP_FRAME) -> SceneEntity:
    return SceneEntity(timestamp=_time(t_ns), frame_id=frame, id=eid, frame_locked=frame != MAP_FRAME,
                       metadata=[KeyValuePair(key=k, value=v) for k, v in (metadata or {}).items()],
                       cubes=list(cubes), lines=list(lines))


def _update(entities: Iterable[SceneEntity], t_ns: int) -> SceneUpdate:
    """A SceneUpdate that first deletes every earlier entity of its topic: complete on its own."""
    return SceneUpdate(deletions=[SceneEntityDeletion(timestamp=_time(t_ns), type=SceneEntityDeletionType.All)],
                       entities=list(entities))


def sides(p: PartitionMsg) -> dict[str, str]:
    """Obstacle id → the governor's side for it (lower, upper, risk, blocked)."""
    return {i: side for side in ("lower", "upper", "risk", "blocked") for i in getattr(p, side)}


# -- the scene -----------------------------------------------------------------------------
class SceneBuilder:
    """The Foxglove scene of one vehicle namespace (topics scene/<v>/...), from its planner messages."""

    def __init__(self, namespace: str, config: RecorderConfig):
        self.ns = namespace
        self.config = config
        self.route: ReferencePathMsg | None = None
        self.ref: ReferencePath | None = None
        self.vehicle: VehicleParams | None = None
        self.trajectory: list[tuple[float, float]] = []  # driven positions, ≥ trajectory_spacing apart
        self.states = 0
        self.sides: dict[str, str] = {}  # from the newest Partition
        self.partition_cycle: int | None = None
        # (governor, epoch, cycle) → policy of the recent partitions, for the corridors built from them
        self.policies: OrderedDict[tuple[str, int, int], str] = OrderedDict()

    def topic(self, what: str) -> str:
        return f"{SCENE_ROOT}/{self.ns}/{what}"

    def update(self, msg: BaseModel, t_ns: int) -> list[ViewMessage]:
        """The viewer messages a planner message makes; [] when it changes nothing drawn."""
        if isinstance(msg, ReferencePathMsg):
            return self._route(msg, t_ns)
        if isinstance(msg, VehicleStateMsg):
            return self._state(msg, t_ns)
        if isinstance(msg, PartitionMsg):
            self.sides, self.partition_cycle = sides(msg), msg.header.cycle
            self.policies[(msg.governor, msg.epoch, msg.header.cycle)] = msg.policy
            while len(self.policies) > _KEEP_CYCLES:
                self.policies.popitem(last=False)
            return []
        if isinstance(msg, FrenetObstaclesMsg):
            return self._obstacles(msg, t_ns) if self.ref is not None else []
        if isinstance(msg, CorridorMsg):
            return self._corridor(msg, t_ns) if self.ref is not None else []
        if isinstance(msg, LocalPathMsg):
            return self._path(msg, t_ns)
        return []

    def _route(self, msg: ReferencePathMsg, t_ns: int) -> list[ViewMessage]:
        r = self.route
        if r is not None and np.array_equal(r.waypoints, msg.waypoints) and r.road() == msg.road():
            return []
        self.route, self.ref = msg, msg.to_reference_path()
        s = np.linspace(0.0, self.ref.length, max(2, int(self.ref.length / 0.5) + 1))
        w = self.config.line_width
        lines = [_line(self.ref.to_cartesian(s, np.zeros_like(s)), ROUTE, w)]
        lines += [_line(self.ref.to_cartesian(s, np.full_like(s, d)), ROAD, w)
                  for d in (msg.right_limit, msg.left_limit)]
        ent = _entity("route", t_ns, lines=lines, metadata={"scenario": msg.scenario})
        return [_proto(self.topic("route"), _update([ent], t_ns))]

    def _state(self, msg: VehicleStateMsg, t_ns: int) -> list[ViewMessage]:
        if self.vehicle is None:
            self.vehicle = msg.vehicle
            k = msg.vehicle.to_vehicle().scale
            if k != 1.0:
                self.config = self.config.scaled(k)
        v, h = msg.vehicle, self.config.ego_height
        tf = FrameTransform(timestamp=_time(t_ns), parent_frame_id=MAP_FRAME, child_frame_id=EGO_FRAME,
                            translation=Vector3(x=msg.x, y=msg.y, z=0.0), rotation=_yaw(msg.yaw))
        # Body and footprint in the ego frame (frame-locked: they follow the transform).
        cube = CubePrimitive(pose=Pose(position=Vector3(x=0.0, y=0.0, z=0.5 * h),
                                       orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)),
                             size=Vector3(x=v.length, y=v.width, z=h), color=_color(EGO))
        hl, hw = 0.5 * v.length, 0.5 * v.width
        foot = _line(np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]]), EGO, self.config.line_width, loop=True)
        ego = _entity("ego", t_ns, cubes=[cube], lines=[foot], frame=EGO_FRAME,
                      metadata={"speed": f"{msg.speed:.2f}", "steer": f"{msg.steer:.3f}"})
        out = [_proto(self.topic(TRANSFORM_TOPIC), tf), _proto(self.topic("ego"), _update([ego], t_ns))]
        last = self.trajectory[-1] if self.trajectory else None
        if last is None or np.hypot(msg.x - last[0], msg.y - last[1]) >= self.config.trajectory_spacing:
            self.trajectory.append((msg.x, msg.y))
        self.states += 1
        if self.states % self.config.trajectory_segment == 0 and len(self.trajectory) > 1:
            xy = np.array([*self.trajectory, (msg.x, msg.y)])
            ent = _entity("trajectory", t_ns, lines=[_line(xy, TRAJ, self.config.line_width)],
                          metadata={"points": str(len(xy))})
            out.append(_proto(self.topic("trajectory"), _update([ent], t_ns)))
        return out

    def _obstacles(self, msg: FrenetObstaclesMsg, t_ns: int) -> list[ViewMessage]:
        ref, w = self.ref, self.config.line_width
        assert ref is not None  # drawn once the route is known
        obs: list[FrenetObstacleMsg] = [*msg.static, *msg.dynamic]
        # One Frenet → map conversion for every vertex of every outline of the cycle.
        parts = [a for o in obs for a in (o.footprint, o.outline)]
        preds = [o.prediction[:, 1:] for o in obs if o.prediction is not None and len(o.prediction) > 1]
        blocks = [np.asarray(a, dtype=float).reshape(-1, 2) for a in parts + preds]
        sizes = [len(b) for b in blocks]
        sd = np.vstack(blocks) if blocks else np.empty((0, 2))
        xy = ref.to_cartesian(sd[:, 0], sd[:, 1]) if len(sd) else sd
        chunks = np.split(xy, np.cumsum(sizes)[:-1]) if sizes else []
        entities, it = [], iter(chunks)
        for o in obs:
            side = self.sides.get(o.id, "")
            kind = DYNAMIC if o.dynamic else (VEHICLE if o.kind == "vehicle" else PEDESTRIAN)
            color = SIDE_COLOR.get(side, kind)
            foot, outline = next(it), next(it)
            # The true footprint drawn thick, the inflated safety outline (boxes, pedestrian hulls) thin.
            lines = [ln for ln in (_line(foot, color, 1.5 * w, loop=True) if len(foot) > 1 else None,
                                   _line(outline, color, 0.5 * w, loop=True) if len(outline) > 1 else None) if ln]
            meta = {"kind": o.kind, "cycle": str(msg.header.cycle), "side": side or "none"}
            if self.partition_cycle is not None:
                meta["partition_cycle"] = str(self.partition_cycle)
            entities.append(_entity(f"obstacle/{o.id}", t_ns, lines=lines, metadata=meta))
        for o in obs:
            if o.prediction is not None and len(o.prediction) > 1:
                entities.append(_entity(f"prediction/{o.id}", t_ns, lines=[_line(next(it), DYNAMIC, 0.5 * w)]))
        return [_proto(self.topic("obstacles"), _update(entities, t_ns))]

    def _corridor(self, msg: CorridorMsg, t_ns: int) -> list[ViewMessage]:
        s, w = np.asarray(msg.s), self.config.line_width
        n = len(s)
        assert self.ref is not None  # drawn once the route is known
        xy = self.ref.to_cartesian(np.r_[s, s], np.r_[msg.d_lb, msg.d_ub])
        # whose corridor it is: the governor and epoch bounds followed, the policy of the partition it was built from
        source = msg.header.cycle if msg.partition_cycle is None else msg.partition_cycle
        meta = {"cycle": str(msg.header.cycle), "blocked_knots": str(sum(msg.blocked)),
                "governor": msg.governor or "none", "epoch": str(msg.epoch),
                "policy": self.policies.get((msg.governor, msg.epoch, source), "unknown")}
        ent = _entity("corridor", t_ns, lines=[_line(xy[:n], LOWER, w), _line(xy[n:], UPPER, w)], metadata=meta)
        return [_proto(self.topic("corridor"), _update([ent], t_ns))]

    def _path(self, msg: LocalPathMsg, t_ns: int) -> list[ViewMessage]:
        color = FALLBACK if msg.status == "fallback" else PATH
        ent = _entity("local_path", t_ns, lines=[_line(np.c_[msg.x, msg.y], color, 1.5 * self.config.line_width)],
                      metadata={"cycle": str(msg.header.cycle), "status": msg.status})
        poses = PosesInFrame(timestamp=_time(t_ns), frame_id=MAP_FRAME, poses=[
            Pose(position=Vector3(x=x, y=y, z=0.0), orientation=_yaw(yaw))
            for x, y, yaw in zip(msg.x.tolist(), msg.y.tolist(), msg.yaw.tolist(), strict=True)])
        return [_proto(self.topic("path"), _update([ent], t_ns)), _proto(self.topic(POSES_TOPIC), poses)]


# -- telemetry -----------------------------------------------------------------------------
#: Status of the local path as a number for plots (the string is in `status`).
STATUS_CODE: Mapping[str, int] = {"optimal": 0, "slacked": 1, "fallback": 2, "blocked": 3}
#: Stage latencies [ms] from the header stamps of one cycle: (name, from channel, to channel).
STAGES = (("perception", "objects", "frenet"), ("decision", "frenet", "partition"),
          ("bounds", "partition", "corridor"), ("optimizer", "corridor", "path"), ("total", "objects", "path"))


def _n(description: str, kind: str = "number") -> dict[str, str]:
    return {"type": kind, "description": description}


def telemetry_schema() -> dict[str, Any]:
    """JSON Schema of the telemetry channel, within what Foxglove's JSON-schema parser accepts
    (object root, typed array items, `oneOf` only of numeric consts, no `anyOf`, no bare dicts)."""
    status_code = {"description": "local path status", "oneOf": [
        {"title": k.upper(), "const": v} for k, v in STATUS_CODE.items()]}
    latency = {"type": "object", "description": "per-stage latency from the header stamps of the cycle [ms]",
               "properties": {name: _n(f"{a} → {b} [ms]") for name, a, b in STAGES}}
    side = {"type": "object", "properties": {"id": _n("obstacle id", "string"),
                                             "side": {"type": "string", "enum": list(SIDE_COLOR)}}}
    props = {
        "cycle": _n("perception frame id of the cycle", "integer"),
        "stamp_ns": _n("local path publish time [ns]", "integer"),
        "speed": _n("ego speed v [m/s]"), "steer": _n("ego steering angle δ [rad]"),
        "accel": _n("ego acceleration a [m/s²]"),
        "cmd_speed": _n("commanded speed [m/s]"), "cmd_steer": _n("commanded steering angle [rad]"),
        "cmd_accel": _n("commanded acceleration [m/s²]"), "stop": _n("tracker commands a stop", "boolean"),
        "latency_ms": latency,
        "solve_ms": _n("PO solve time [ms]"), "iterations": _n("PO solver iterations", "integer"),
        "cost": _n("PO objective value (absent for a fallback)"), "max_slack": _n("largest corridor slack α [m]"),
        "status": {"type": "string", "enum": list(STATUS_CODE)}, "status_code": status_code,
        "fallback": _n("the path is the flagged fallback", "boolean"), "solver": _n("solver name", "string"),
        "sides": {"type": "array", "description": "the governor's side per obstacle id", "items": side},
        "policy": _n("decision policy", "string"), "governor": _n("deciding governor instance", "string"),
        "epoch": _n("governor epoch", "integer"), "partition_cycle": _n("cycle of the sides", "integer"),
    }
    return {"$schema": JSON_SCHEMA_DIALECT, "title": TELEMETRY_SCHEMA_NAME, "type": "object",
            "description": "One planning cycle of FCP, for plots", "properties": props,
            "required": ["cycle", "stamp_ns", "status", "status_code", "fallback"]}


TELEMETRY_SCHEMA_DATA = json.dumps(telemetry_schema(), separators=(",", ":")).encode()


class TelemetryBuilder:
    """One telemetry message per local path: the cycle's figures with the newest ego state and command."""

    def __init__(self, namespace: str):
        self.topic = f"{SCENE_ROOT}/{namespace}/{TELEMETRY_TOPIC}"
        self.state: VehicleStateMsg | None = None
        self.command: CommandMsg | None = None
        self.partition: PartitionMsg | None = None
        self.stamps: OrderedDict[int, dict[str, int]] = OrderedDict()  # cycle → channel → stamp [ns]

    def _stamp(self, cycle: int, what: str, stamp_ns: int) -> None:
        self.stamps.setdefault(cycle, {})[what] = stamp_ns
        self.stamps.move_to_end(cycle)
        while len(self.stamps) > _KEEP_CYCLES:
            self.stamps.popitem(last=False)

    def update(self, msg: BaseModel) -> list[ViewMessage]:
        stage = {ObjectListMsg: "objects", FrenetObstaclesMsg: "frenet", PartitionMsg: "partition",
                 CorridorMsg: "corridor", LocalPathMsg: "path"}.get(type(msg))
        if stage is not None and isinstance(msg, (ObjectListMsg, FrenetObstaclesMsg, PartitionMsg, CorridorMsg,
                                                  LocalPathMsg)):
            self._stamp(msg.header.cycle, stage, msg.header.stamp_ns)
        if isinstance(msg, VehicleStateMsg):
            self.state = msg
        elif isinstance(msg, CommandMsg):
            self.command = msg
        elif isinstance(msg, PartitionMsg):
            self.partition = msg
        elif isinstance(msg, LocalPathMsg):
            data = json.dumps(self.record(msg), separators=(",", ":"), allow_nan=False).encode()
            return [ViewMessage(self.topic, TELEMETRY_SCHEMA_NAME, "jsonschema", TELEMETRY_SCHEMA_DATA, JSON, data)]
        return []

    def record(self, path: LocalPathMsg) -> dict[str, Any]:
        """The telemetry of the cycle `path` ends (fields whose source has not arrived are left out)."""
        c = path.header.cycle
        out: dict[str, Any] = {"cycle": c, "stamp_ns": path.header.stamp_ns, "solve_ms": path.solve_ms,
                               "iterations": path.iterations, "max_slack": path.max_slack, "status": path.status,
                               "status_code": STATUS_CODE[path.status], "fallback": path.status == "fallback",
                               "solver": path.solver, "governor": path.governor, "epoch": path.epoch}
        if path.cost is not None:
            out["cost"] = path.cost
        if (s := self.state) is not None:
            out |= {"speed": s.speed, "steer": s.steer, "accel": s.accel}
        if (cmd := self.command) is not None:
            out |= {"cmd_speed": cmd.speed, "cmd_steer": cmd.steer, "cmd_accel": cmd.accel, "stop": cmd.stop}
        st = self.stamps.get(c, {})
        out["latency_ms"] = {name: (st[b] - st[a]) / 1e6 for name, a, b in STAGES if a in st and b in st}
        if (p := self.partition) is not None:
            out["sides"] = [{"id": i, "side": side} for i, side in sides(p).items()]
            out |= {"policy": p.policy, "partition_cycle": p.header.cycle}
        return out
