"""Recorder core: which MCAP channel and schema each message goes to, and the Foxglove scene of a drive.

Pure: payloads in (key, bytes, receipt time), `Entry`s out; the node writes them with the `mcap`
package. Every key gets one channel, message encoding `msgpack`; a key whose message type is
known (`common.messages.message_for_key`) gets a `jsonschema` schema generated from the pydantic
model with `$defs` inlined. The schemas describe the msgpack data model, where a numeric array is
a `bin` value: in JSON terms a base64 string (`wire_jsonable` makes that mapping). A payload that
does not validate goes, unchanged, to a schemaless channel under `REJECTED_PREFIX`; a key with no
known message type to a schemaless channel of its own.

Alongside, `SceneBuilder` turns the planner's messages into `foxglove.SceneUpdate` messages
(json + jsonschema, which Foxglove decodes natively) in the `map` frame: the route and road
edges, the ego as a cube, obstacle footprints, safety outlines and pedestrian hulls as line
loops, dynamic predictions, the corridor bounds and the local path as line strips, and the
executed trajectory as persistent segments.
"""

from __future__ import annotations

import base64
import copy
import json
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pydantic import BaseModel

from common import topics
from common.codec import DecodeError, decode
from common.frenet import ReferencePath
from common.messages import (
    CorridorMsg,
    FrenetObstacleMsg,
    FrenetObstaclesMsg,
    LocalPathMsg,
    ReferencePathMsg,
    VehicleParams,
    VehicleStateMsg,
    message_for_key,
)
from services.recorder.config import RecorderConfig

MESSAGE_ENCODING = "msgpack"
SCHEMA_ENCODING = "jsonschema"
SCENE_ENCODING = "json"
SCENE_SCHEMA_NAME = "foxglove.SceneUpdate"
MAP_FRAME = "map"
PROFILE = "fcp"
REJECTED_PREFIX = "_rejected/"  # + the key: payloads that failed validation, as received
SCENE_ROOT = "scene"  # scene topics are scene/<v>/<what>: outside fcp/**, never replayed onto Zenoh
RAW_ENCODING = "application/octet-stream"
JSON_SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"


# -- schemas -------------------------------------------------------------------------------
def inline_refs(schema: Mapping[str, Any]) -> dict[str, Any]:
    """`schema` with every local `$ref` to `#/$defs/X` replaced by X (recursively) and `$defs` dropped.

    Some viewers resolve no references, so each channel's schema is self-contained. A recursive
    model cannot be inlined: ValueError.
    """
    defs = schema.get("$defs", {})

    def resolve(node: Any, stack: tuple[str, ...]) -> Any:
        if isinstance(node, dict):
            ref = node.get("$ref")
            if isinstance(ref, str) and ref.startswith("#/$defs/"):
                name = ref.removeprefix("#/$defs/")
                if name in stack:
                    raise ValueError(f"recursive schema through {name}: cannot inline")
                if name not in defs:
                    raise ValueError(f"unresolved reference {ref}")
                target = resolve(defs[name], (*stack, name))
                rest = {k: resolve(v, stack) for k, v in node.items() if k != "$ref"}
                return {**target, **rest}
            return {k: resolve(v, stack) for k, v in node.items() if k != "$defs"}
        if isinstance(node, list):
            return [resolve(v, stack) for v in node]
        return node

    return resolve(dict(schema), ())


def _binary_as_base64(node: Any) -> Any:
    if isinstance(node, dict):
        out = {k: _binary_as_base64(v) for k, v in node.items()}
        if out.get("type") == "string" and out.get("format") == "binary":
            out["contentEncoding"] = "base64"  # a msgpack bin in the JSON data model
        return out
    if isinstance(node, list):
        return [_binary_as_base64(v) for v in node]
    return node


def message_schema(model: type[BaseModel]) -> dict[str, Any]:
    """The self-contained JSON Schema (2020-12) of a message as it travels (its serialised dump)."""
    schema = _binary_as_base64(inline_refs(model.model_json_schema(mode="serialization")))
    return {"$schema": JSON_SCHEMA_DIALECT, **schema}


def wire_jsonable(obj: Any) -> Any:
    """A decoded msgpack value in the JSON data model the schemas describe: `bin` → base64 string."""
    if isinstance(obj, bytes | bytearray | memoryview):
        return base64.b64encode(bytes(obj)).decode("ascii")
    if isinstance(obj, dict):
        return {str(k): wire_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [wire_jsonable(v) for v in obj]
    return obj


def _obj(title: str, props: Mapping[str, Any], description: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {"title": title, "type": "object", "properties": dict(props)}
    if description:
        out["description"] = description
    return out


def _num(description: str) -> dict[str, str]:
    return {"type": "number", "description": description}


def scene_update_schema() -> dict[str, Any]:
    """JSON Schema of the `foxglove.SceneUpdate` messages written here (the fields of Foxglove's
    schema this recorder uses: deletions, and entities with cubes, lines and texts)."""
    time = {"type": "object", "title": "time", "properties": {
        "sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}}
    duration = {"type": "object", "title": "duration", "properties": {
        "sec": {"type": "integer"}, "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}}
    vec3 = _obj("foxglove.Vector3", {a: _num(f"{a} [m]") for a in "xyz"})
    point3 = _obj("foxglove.Point3", {a: _num(f"{a} [m]") for a in "xyz"})
    quat = _obj("foxglove.Quaternion", {a: _num(a) for a in "xyzw"})
    pose = _obj("foxglove.Pose", {"position": vec3, "orientation": quat})
    color = _obj("foxglove.Color", {c: {"type": "number", "minimum": 0, "maximum": 1} for c in "rgba"})
    line_type = {"title": "foxglove.LineType", "oneOf": [
        {"title": "LINE_STRIP", "const": 0}, {"title": "LINE_LOOP", "const": 1}, {"title": "LINE_LIST", "const": 2}]}
    cube = _obj("foxglove.CubePrimitive", {"pose": pose, "size": vec3, "color": color})
    line = _obj("foxglove.LinePrimitive", {
        "type": line_type, "pose": pose, "thickness": _num("[m] or [px]"),
        "scale_invariant": {"type": "boolean"}, "points": {"type": "array", "items": point3}, "color": color,
        "colors": {"type": "array", "items": color},
        "indices": {"type": "array", "items": {"type": "integer", "minimum": 0}}})
    text = _obj("foxglove.TextPrimitive", {
        "pose": pose, "billboard": {"type": "boolean"}, "font_size": {"type": "number"},
        "scale_invariant": {"type": "boolean"}, "color": color, "text": {"type": "string"}})
    kv = _obj("foxglove.KeyValuePair", {"key": {"type": "string"}, "value": {"type": "string"}})
    arr = {"type": "array", "maxItems": 0, "description": "primitive kind this recorder does not use"}
    entity = _obj("foxglove.SceneEntity", {
        "timestamp": time, "frame_id": {"type": "string"}, "id": {"type": "string"}, "lifetime": duration,
        "frame_locked": {"type": "boolean"}, "metadata": {"type": "array", "items": kv},
        "arrows": arr, "cubes": {"type": "array", "items": cube}, "spheres": arr, "cylinders": arr,
        "lines": {"type": "array", "items": line}, "triangles": arr, "texts": {"type": "array", "items": text},
        "models": arr})
    deletion = _obj("foxglove.SceneEntityDeletion", {
        "timestamp": time,
        "type": {"title": "foxglove.SceneEntityDeletionType",
                 "oneOf": [{"title": "MATCHING_ID", "const": 0}, {"title": "ALL", "const": 1}]},
        "id": {"type": "string"}})
    return {"$schema": JSON_SCHEMA_DIALECT,
            **_obj(SCENE_SCHEMA_NAME, {"deletions": {"type": "array", "items": deletion},
                                       "entities": {"type": "array", "items": entity}},
                   "An update to the entities displayed in a 3D scene")}


# -- channels and entries ------------------------------------------------------------------
@dataclass(frozen=True)
class SchemaSpec:
    name: str
    encoding: str
    data: bytes  # the JSON Schema, UTF-8


@dataclass(frozen=True)
class ChannelSpec:
    topic: str
    message_encoding: str
    schema: SchemaSpec | None  # None: a schemaless channel
    metadata: Mapping[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class Entry:
    """One MCAP message to write."""

    channel: ChannelSpec
    log_time: int  # [ns] receipt, time.time_ns()
    publish_time: int  # [ns] the header's stamp_ns (receipt when there is no header)
    sequence: int  # the header's per-key seq, modulo 2³²
    data: bytes


def _schema_spec(name: str, schema: Mapping[str, Any]) -> SchemaSpec:
    return SchemaSpec(name=name, encoding=SCHEMA_ENCODING, data=json.dumps(schema, separators=(",", ":")).encode())


class ChannelBook:
    """The channel of each key, and one schema per message type (both built once)."""

    def __init__(self) -> None:
        self._schemas: dict[str, SchemaSpec] = {}
        self._channels: dict[str, ChannelSpec] = {}

    def schema(self, model: type[BaseModel]) -> SchemaSpec:
        name = f"fcp.{model.__name__}"
        spec = self._schemas.get(name)
        if spec is None:
            spec = self._schemas[name] = _schema_spec(name, message_schema(model))
        return spec

    def message(self, key: str) -> ChannelSpec:
        """Channel of `key`: msgpack with the message's schema, or schemaless for an unknown key."""
        spec = self._channels.get(key)
        if spec is None:
            model = message_for_key(key)
            if model is None:
                spec = ChannelSpec(key, MESSAGE_ENCODING, None, {"fcp.unknown": "true"})
            else:
                spec = ChannelSpec(key, MESSAGE_ENCODING, self.schema(model), {"fcp.message": model.__name__})
            self._channels[key] = spec
        return spec

    def rejected(self, key: str) -> ChannelSpec:
        """Schemaless channel of the payloads on `key` that failed validation."""
        topic = REJECTED_PREFIX + key
        spec = self._channels.get(topic)
        if spec is None:
            spec = self._channels[topic] = ChannelSpec(topic, RAW_ENCODING, None, {"fcp.rejected_from": key})
        return spec

    def scene(self, topic: str) -> ChannelSpec:
        spec = self._channels.get(topic)
        if spec is None:
            sch = self._schemas.get(SCENE_SCHEMA_NAME)
            if sch is None:
                sch = self._schemas[SCENE_SCHEMA_NAME] = _schema_spec(SCENE_SCHEMA_NAME, scene_update_schema())
            spec = self._channels[topic] = ChannelSpec(topic, SCENE_ENCODING, sch)
        return spec


@dataclass
class Tally:
    """What the recorder has seen, per key."""

    recorded: dict[str, int] = field(default_factory=dict)  # valid messages, per key
    rejected: dict[str, int] = field(default_factory=dict)  # payloads that failed validation, per key
    scene: int = 0  # SceneUpdate messages written

    def count(self, table: dict[str, int], key: str) -> None:
        table[key] = table.get(key, 0) + 1


class RecorderCore:
    """Turns each received payload into the MCAP entries to write (the message, then any scene updates)."""

    def __init__(self, config: RecorderConfig | None = None):
        self.config = config or RecorderConfig()
        self.channels = ChannelBook()
        self.tally = Tally()
        self.scenes: dict[str, SceneBuilder] = {}  # per vehicle namespace

    def ingest(self, key: str, payload: bytes, log_time: int) -> list[Entry]:
        model = message_for_key(key)
        if model is None:
            self.tally.count(self.tally.recorded, key)
            return [Entry(self.channels.message(key), log_time, log_time, 0, payload)]
        try:
            msg = decode(payload, model)
        except DecodeError:
            self.tally.count(self.tally.rejected, key)
            return [Entry(self.channels.rejected(key), log_time, log_time, 0, payload)]
        self.tally.count(self.tally.recorded, key)
        header = msg.header
        out = [Entry(self.channels.message(key), log_time, header.stamp_ns, header.seq & 0xFFFF_FFFF, payload)]
        if self.config.scene:
            ch = topics.parse_channel(key)
            if ch is not None:
                scene = self.scenes.get(ch.namespace)
                if scene is None:
                    scene = self.scenes[ch.namespace] = SceneBuilder(ch.namespace, self.config)
                for topic, update in scene.update(msg, log_time):
                    self.tally.scene += 1
                    data = json.dumps(update, separators=(",", ":")).encode()
                    out.append(Entry(self.channels.scene(topic), log_time, header.stamp_ns, 0, data))
        return out


# -- the Foxglove scene --------------------------------------------------------------------
Rgba = tuple[float, float, float, float]
ROUTE, ROAD, EGO, TRAJ = (0.2, 0.7, 0.2, 0.8), (0.1, 0.1, 0.1, 1.0), (0.25, 0.41, 0.88, 0.9), (1.0, 0.55, 0.0, 1.0)
VEHICLE, PEDESTRIAN, DYNAMIC = (0.5, 0.5, 0.5, 1.0), (0.12, 0.47, 0.71, 1.0), (0.84, 0.15, 0.16, 1.0)
LOWER, UPPER, PATH, FALLBACK = (0.84, 0.15, 0.16, 1.0), (0.12, 0.47, 0.71, 1.0), (0.0, 0.75, 1.0, 1.0), (1, 0, 0, 1.0)
_IDENTITY = {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}


def _time(t_ns: int) -> dict[str, int]:
    return {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}


def _color(c: Rgba) -> dict[str, float]:
    return dict(zip("rgba", map(float, c), strict=True))


def _points(xy: np.ndarray, z: float = 0.0) -> list[dict[str, float]]:
    return [{"x": x, "y": y, "z": z} for x, y in np.asarray(xy, dtype=float).tolist()]


def _line(xy: np.ndarray, color: Rgba, width: float, loop: bool = False, z: float = 0.0) -> dict[str, Any]:
    return {"type": 1 if loop else 0, "pose": copy.deepcopy(_IDENTITY), "thickness": width,
            "scale_invariant": False, "points": _points(xy, z), "color": _color(color), "colors": [], "indices": []}


def _entity(eid: str, t_ns: int, *, lines: Sequence[dict] = (), cubes: Sequence[dict] = (),
            texts: Sequence[dict] = (), metadata: Mapping[str, str] | None = None) -> dict[str, Any]:
    return {"timestamp": _time(t_ns), "frame_id": MAP_FRAME, "id": eid, "lifetime": {"sec": 0, "nsec": 0},
            "frame_locked": False, "metadata": [{"key": k, "value": v} for k, v in (metadata or {}).items()],
            "arrows": [], "cubes": list(cubes), "spheres": [], "cylinders": [], "lines": list(lines),
            "triangles": [], "texts": list(texts), "models": []}


def _update(entities: Iterable[dict], t_ns: int | None = None) -> dict[str, Any]:
    """A SceneUpdate; with `t_ns`, one that first deletes every earlier entity of its topic."""
    dels = [] if t_ns is None else [{"timestamp": _time(t_ns), "type": 1, "id": ""}]
    return {"deletions": dels, "entities": list(entities)}


class SceneBuilder:
    """The Foxglove scene of one vehicle namespace, from its planner messages (topics scene/<v>/...)."""

    def __init__(self, namespace: str, config: RecorderConfig):
        self.ns = namespace
        self.config = config
        self.route: ReferencePathMsg | None = None
        self.ref: ReferencePath | None = None
        self.vehicle: VehicleParams | None = None
        self.trajectory: list[tuple[float, float]] = []  # states since the last written segment
        self.segments = 0

    def topic(self, what: str) -> str:
        return f"{SCENE_ROOT}/{self.ns}/{what}"

    def update(self, msg: BaseModel, t_ns: int) -> list[tuple[str, dict[str, Any]]]:
        """The (topic, SceneUpdate) pairs a message makes; [] when it changes nothing drawn."""
        if isinstance(msg, ReferencePathMsg):
            return self._route(msg, t_ns)
        if isinstance(msg, VehicleStateMsg):
            return self._state(msg, t_ns)
        if isinstance(msg, FrenetObstaclesMsg):
            return self._obstacles(msg, t_ns) if self.ref is not None else []
        if isinstance(msg, CorridorMsg):
            return self._corridor(msg, t_ns) if self.ref is not None else []
        if isinstance(msg, LocalPathMsg):
            return self._path(msg, t_ns)
        return []

    def _route(self, msg: ReferencePathMsg, t_ns: int) -> list[tuple[str, dict]]:
        r = self.route
        if r is not None and np.array_equal(r.waypoints, msg.waypoints) and r.road() == msg.road():
            return []
        self.route, self.ref = msg, msg.to_reference_path()
        s = np.linspace(0.0, self.ref.length, max(2, int(self.ref.length / 0.5) + 1))
        w = self.config.line_width
        lines = [_line(self.ref.to_cartesian(s, np.zeros_like(s)), ROUTE, w)]
        lines += [_line(self.ref.to_cartesian(s, np.full_like(s, d)), ROAD, w)
                  for d in (msg.right_limit, msg.left_limit)]
        return [(self.topic("route"), _update([_entity("route", t_ns, lines=lines,
                                                       metadata={"scenario": msg.scenario})], t_ns))]

    def _state(self, msg: VehicleStateMsg, t_ns: int) -> list[tuple[str, dict]]:
        if self.vehicle is None:
            self.vehicle = msg.vehicle
            k = msg.vehicle.to_vehicle().scale
            if k != 1.0:
                self.config = self.config.scaled(k)
        v, h = msg.vehicle, self.config.ego_height
        half = 0.5 * msg.yaw
        cube = {"pose": {"position": {"x": msg.x, "y": msg.y, "z": 0.5 * h},
                         "orientation": {"x": 0.0, "y": 0.0, "z": float(np.sin(half)), "w": float(np.cos(half))}},
                "size": {"x": v.length, "y": v.width, "z": h}, "color": _color(EGO)}
        out = [(self.topic("ego"), _update([_entity("ego", t_ns, cubes=[cube],
                                                    metadata={"speed": f"{msg.speed:.2f}"})]))]
        self.trajectory.append((msg.x, msg.y))
        if len(self.trajectory) >= self.config.trajectory_segment:
            # A persistent segment per batch (distinct ids, lifetime 0): the drive grows without
            # re-sending it; the segment's last point starts the next so the strip is unbroken.
            xy = np.array(self.trajectory)
            ent = _entity(f"trajectory/{self.segments}", t_ns, lines=[_line(xy, TRAJ, self.config.line_width)])
            out.append((self.topic("trajectory"), _update([ent])))
            self.segments += 1
            self.trajectory = self.trajectory[-1:]
        return out

    def _obstacles(self, msg: FrenetObstaclesMsg, t_ns: int) -> list[tuple[str, dict]]:
        ref, w = self.ref, self.config.line_width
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
            color = DYNAMIC if o.dynamic else (VEHICLE if o.kind == "vehicle" else PEDESTRIAN)
            foot, outline = next(it), next(it)
            lines = [ln for ln in (_line(foot, color, 1.5 * w, loop=True) if len(foot) > 1 else None,
                                   _line(outline, color, 0.5 * w, loop=True) if len(outline) > 1 else None) if ln]
            entities.append(_entity(f"obstacle/{o.id}", t_ns, lines=lines,
                                    metadata={"kind": o.kind, "cycle": str(msg.header.cycle)}))
        for o in obs:
            if o.prediction is not None and len(o.prediction) > 1:
                entities.append(_entity(f"prediction/{o.id}", t_ns, lines=[_line(next(it), DYNAMIC, 0.5 * w)]))
        return [(self.topic("obstacles"), _update(entities, t_ns))]

    def _corridor(self, msg: CorridorMsg, t_ns: int) -> list[tuple[str, dict]]:
        s, w = np.asarray(msg.s), self.config.line_width
        n = len(s)
        xy = self.ref.to_cartesian(np.r_[s, s], np.r_[msg.d_lb, msg.d_ub])
        ent = _entity("corridor", t_ns, lines=[_line(xy[:n], LOWER, w), _line(xy[n:], UPPER, w)],
                      metadata={"cycle": str(msg.header.cycle), "blocked_knots": str(sum(msg.blocked))})
        return [(self.topic("corridor"), _update([ent], t_ns))]

    def _path(self, msg: LocalPathMsg, t_ns: int) -> list[tuple[str, dict]]:
        color = FALLBACK if msg.status == "fallback" else PATH
        ent = _entity("local_path", t_ns, lines=[_line(np.c_[msg.x, msg.y], color, 1.5 * self.config.line_width)],
                      metadata={"cycle": str(msg.header.cycle), "status": msg.status})
        return [(self.topic("path"), _update([ent], t_ns))]
