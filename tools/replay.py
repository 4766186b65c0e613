"""Replay one FCP stage on the inputs a log recorded and diff its outputs against the recorded ones.

The stage functions are the ones `composition/pipeline.py` composes and the nodes call
(`perception.process`, the decision policy's `partition`, `bounds.corridor`,
`optimizer.plan_path`), fed what the node was fed: inputs matched by cycle id, the vehicle
params of the first VehicleState (which fix the scale of the config, as in the nodes), the
route in force. Stage state that spans cycles is rebuilt from the log: the decision policy
sees the scenes in the order the recorded partitions were made (its memory), and the optimizer's
warm start for cycle c is the LocalPath it published just before (reset where the node resets
it: a new route, a new grid).

`recorded_messages` picks what `fcp replay --publish` puts back onto Zenoh.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

import numpy as np
from pydantic import BaseModel

from common import topics
from common.frenet import ReferencePath
from common.messages import (
    BoundsSettings,
    CorridorMsg,
    FrenetObstaclesMsg,
    LocalPathMsg,
    ObjectListMsg,
    PartitionMsg,
    ReferencePathMsg,
    VehicleStateMsg,
)
from composition.config import PlannerConfig
from services.bounds.config import BoundsConfig
from services.bounds.cycle import served_corridor
from services.decision import core as decision
from services.decision.cycle import SideKeeper
from services.optimizer.cycle import WarmStart, source_partition
from services.perception_proc.smoothing import FrameMemory
from services.recorder.log import LogMessage, RecordedLog

DEFAULT_TOLERANCE = 1e-6
IGNORED = frozenset({"header", "solve_ms"})  # stamps and wall-clock timings differ by nature


class Stage(StrEnum):
    PERCEPTION = "perception_proc"
    DECISION = "decision"
    BOUNDS = "bounds"
    OPTIMIZER = "optimizer"


OUTPUT: dict[Stage, topics.Channel] = {
    Stage.PERCEPTION: topics.Channel.FRENET_OBSTACLES,
    Stage.DECISION: topics.Channel.PARTITION,
    Stage.BOUNDS: topics.Channel.CORRIDOR,
    Stage.OPTIMIZER: topics.Channel.LOCAL_PATH,
}


class ReplayError(ValueError):
    """A log a stage cannot be replayed from (no such namespace, no outputs); str() is one line."""


# -- diffs ---------------------------------------------------------------------------------
def field_deltas(a: Any, b: Any, prefix: str = "", out: dict[str, float] | None = None) -> dict[str, float]:
    """max |Δ| per field path of two model dumps (list items merged as `field[]`); a difference
    that is not numeric (text, flags, lengths, presence) counts as inf."""
    out = {} if out is None else out

    def put(name: str, v: float) -> None:
        out[name] = max(out.get(name, 0.0), v)

    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b), key=str):
            if not prefix and k in IGNORED:
                continue
            name = f"{prefix}.{k}" if prefix else str(k)
            if k not in a or k not in b:
                put(name, math.inf)
            else:
                field_deltas(a[k], b[k], name, out)
    elif isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        x, y = np.asarray(a), np.asarray(b)
        if x.shape != y.shape or x.dtype.kind not in "fiub" or y.dtype.kind not in "fiub":
            put(prefix, math.inf)
        else:
            put(prefix, float(np.max(np.abs(x.astype(float) - y.astype(float)), initial=0.0)))
    elif isinstance(a, list | tuple) and isinstance(b, list | tuple):
        if len(a) != len(b):
            put(prefix, math.inf)
        for x, y in zip(a, b, strict=False):
            field_deltas(x, y, f"{prefix}[]", out)
        out.setdefault(prefix, 0.0)
    elif isinstance(a, bool) or isinstance(b, bool) or not (isinstance(a, int | float) and isinstance(b, int | float)):
        put(prefix, 0.0 if a == b else math.inf)
    else:
        put(prefix, abs(float(a) - float(b)))
    return out


@dataclass(frozen=True)
class CycleDiff:
    cycle: int
    deltas: dict[str, float]  # max |Δ| per field

    def worst(self) -> float:
        return max(self.deltas.values(), default=0.0)


@dataclass
class ReplayResult:
    stage: Stage
    tolerance: float
    diffs: list[CycleDiff] = field(default_factory=list)
    skipped: dict[int, str] = field(default_factory=dict)  # recorded outputs whose inputs the log lacks

    @property
    def cycles(self) -> int:
        return len(self.diffs)

    @property
    def max_abs(self) -> dict[str, float]:
        out: dict[str, float] = {}
        for d in self.diffs:
            for k, v in d.deltas.items():
                out[k] = max(out.get(k, 0.0), v)
        return dict(sorted(out.items()))

    @property
    def mismatching(self) -> list[int]:
        return [d.cycle for d in self.diffs if d.worst() > self.tolerance]

    @property
    def passed(self) -> bool:
        return self.cycles > 0 and not self.mismatching

    def to_json(self) -> dict[str, Any]:
        def num(v: float) -> float | str:
            return v if math.isfinite(v) else "inf"

        worst = {d.cycle: d for d in self.diffs}
        return {
            "stage": self.stage.value, "cycles": self.cycles, "skipped": len(self.skipped),
            "tolerance": self.tolerance, "passed": self.passed,
            "max_abs_delta": num(max(self.max_abs.values(), default=0.0)),
            "max_abs": {k: num(v) for k, v in self.max_abs.items()},
            "mismatching_cycles": self.mismatching,
            "mismatches": {str(c): {k: num(v) for k, v in worst[c].deltas.items() if v > self.tolerance}
                           for c in self.mismatching[:20]},
        }


# -- the recorded inputs -------------------------------------------------------------------
def namespaces(log: RecordedLog) -> list[str]:
    return sorted({c.namespace for c in map(topics.parse_channel, log.topics()) if c is not None})


@dataclass
class _Recorded:
    """The valid messages of one namespace's data channels, in log-time order."""

    log: RecordedLog
    ns: str

    def all(self, ch: topics.Channel) -> list[tuple[LogMessage, Any]]:
        return list(self.log.decoded(topics.channel(self.ns, ch)))

    def by_cycle(self, ch: topics.Channel) -> dict[int, Any]:
        """The last message of each cycle on `ch`."""
        return {msg.header.cycle: msg for _, msg in self.all(ch)}

    def partitions(self) -> dict[tuple[int, str, int], PartitionMsg]:
        """Partitions by (cycle, governor, epoch): during a hand-over two governors decide a cycle."""
        return {(m.header.cycle, m.governor, m.epoch): m for _, m in self.all(topics.Channel.PARTITION)}


def _source_partition(parts: dict[tuple[int, str, int], PartitionMsg], c: CorridorMsg) -> PartitionMsg | None:
    """The partition a corridor was built from, as the corridor names it: its own cycle's or the one
    bounds held (`partition_cycle`), of its governor and epoch."""
    cycle = c.header.cycle if c.partition_cycle is None else c.partition_cycle
    return parts.get((cycle, c.governor, c.epoch))


def _closed(c: CorridorMsg) -> bool:
    """A corridor bounds closed (no governor in time): every knot blocked, no partition behind it."""
    return c.governor == "" and all(c.blocked)


class _Routes:
    """The route in force at a log time (the newest ReferencePath received before it)."""

    def __init__(self, routes: list[tuple[LogMessage, ReferencePathMsg]]):
        self.routes = routes
        self._refs: dict[bytes, ReferencePath] = {}

    def at(self, log_time: int) -> ReferencePathMsg | None:
        found = None
        for m, msg in self.routes:
            if m.log_time > log_time:
                break
            found = msg
        return found

    def ref(self, route: ReferencePathMsg) -> ReferencePath:
        key = route.waypoints.tobytes()
        if key not in self._refs:
            self._refs[key] = route.to_reference_path()
        return self._refs[key]


def _config(rec: _Recorded, overrides: Mapping[str, dict[str, object]] | None) -> tuple[PlannerConfig, VehicleStateMsg]:
    states = rec.all(topics.Channel.VEHICLE_STATE)
    if not states:
        raise ReplayError(f"no VehicleState in namespace {rec.ns}: the vehicle params (config scale) are unknown")
    first = states[0][1]
    base = PlannerConfig.for_vehicle(first.vehicle.to_vehicle())
    if overrides:
        base = base.model_copy(update={
            name: type(getattr(base, name)).model_validate({**getattr(base, name).model_dump(), **fields})
            for name, fields in overrides.items()})
    return base, first


def _dump(value: Any) -> Any:
    """A message as nested dicts and lists with its arrays kept as arrays (model_dump gives bytes)."""
    if isinstance(value, BaseModel):
        return {name: _dump(getattr(value, name)) for name in type(value).model_fields}
    if isinstance(value, list | tuple):
        return [_dump(v) for v in value]
    return value


# -- the stages ----------------------------------------------------------------------------
Step = Callable[[LogMessage, Any], "BaseModel | str"]  # a replayed output, or why it was skipped


def _perception(rec: _Recorded, cfg: PlannerConfig, _: VehicleStateMsg) -> Step:
    objects = rec.by_cycle(topics.Channel.OBJECTS)
    routes = _Routes(rec.all(topics.Channel.REFERENCE))
    frames = FrameMemory(cfg.perception)  # frames replay in order, as the node saw them

    def step(m: LogMessage, out: FrenetObstaclesMsg) -> BaseModel | str:
        frame: ObjectListMsg | None = objects.get(out.header.cycle)
        route = routes.at(m.log_time)
        if frame is None or route is None:
            return "no ObjectList of this cycle" if frame is None else "no route before it"
        ego = frame.to_ego()
        scene = frames.process(frame.to_objects(), ego, routes.ref(route), route.road())
        return FrenetObstaclesMsg.from_scene(scene, out.header, ego)

    return step


def _decision(rec: _Recorded, cfg: PlannerConfig, state: VehicleStateMsg) -> Step:
    scenes = rec.by_cycle(topics.Channel.FRENET_OBSTACLES)
    ego = state.vehicle.to_vehicle()
    # One governor per instance (each keeps its own memory); a live switch starts a fresh policy
    # from the next cycle while the sides already taken stay, as in the node.
    governors: dict[str, SideKeeper] = {}

    def step(_: LogMessage, out: PartitionMsg) -> BaseModel | str:
        scene = scenes.get(out.header.cycle)
        if scene is None:
            return "no FrenetObstacles of this cycle"
        governor = governors.get(out.governor)
        if governor is None:
            governor = governors[out.governor] = SideKeeper(decision.make_policy(cfg.decision, out.policy),
                                                            cfg.decision, ego)
        elif governor.policy.name != out.policy:
            governor.policy = decision.make_policy(cfg.decision, out.policy)
        p = governor.partition(scene.to_scene(), scene.header.time())  # the node's clock: simulated or wall
        return PartitionMsg.from_partition(p, out.header, governor=out.governor, epoch=out.epoch)

    return step


def _bounds_config(corridor: CorridorMsg, cfg: PlannerConfig) -> BoundsConfig:
    """The bounds settings a recorded corridor was built with (`CorridorMsg.bounds`), else the replay's."""
    return cfg.bounds if corridor.bounds is None else corridor.bounds.to(BoundsConfig)


def _bounds(rec: _Recorded, cfg: PlannerConfig, state: VehicleStateMsg) -> Step:
    scenes = rec.by_cycle(topics.Channel.FRENET_OBSTACLES)
    partitions = rec.partitions()
    ego = state.vehicle.to_vehicle()

    def step(_: LogMessage, out: CorridorMsg) -> BaseModel | str:
        # Which partition (own, held, none) was the node's timing-dependent choice: the corridor names it.
        scene = scenes.get(out.header.cycle)
        if scene is None:
            return "no FrenetObstacles of this cycle"
        # the settings the node built it with, where the recording says (a bounds service with its own --config)
        config = _bounds_config(out, cfg)
        settings = None if out.bounds is None else BoundsSettings.of(config)  # sent as recorded
        if _closed(out):
            c = served_corridor(scene.to_scene(), None, ego, config, closed=True)
            return CorridorMsg.from_corridor(c, out.header, governor="", epoch=out.epoch, bounds=settings)
        part = _source_partition(partitions, out)
        if part is None:
            return "no Partition of this cycle (or of the one it held)"
        c = served_corridor(scene.to_scene(), part.to_partition(), ego, config)
        return CorridorMsg.from_corridor(c, out.header, governor=part.governor, epoch=part.epoch,
                                         partition_cycle=out.partition_cycle, bounds=settings)

    return step


def _optimizer(rec: _Recorded, cfg: PlannerConfig, state: VehicleStateMsg) -> Step:
    scenes = rec.by_cycle(topics.Channel.FRENET_OBSTACLES)
    partitions = {key: m.to_partition() for key, m in rec.partitions().items()}
    corridors = rec.by_cycle(topics.Channel.CORRIDOR)
    routes = _Routes(rec.all(topics.Channel.REFERENCE))
    ego = state.vehicle.to_vehicle()
    # What the node holds between cycles: its solver and previous path. The warm start is the node's
    # recorded path, not the replayed one, so that one cycle's difference does not carry into the next.
    warm = WarmStart(cfg.optimizer)

    def step(m: LogMessage, out: LocalPathMsg) -> BaseModel | str:
        c = out.header.cycle
        scene, cor = scenes.get(c), corridors.get(c)
        part = None if cor is None else source_partition(partitions, c, cor.partition_cycle, cor.governor,
                                                         cor.epoch, closed=all(cor.blocked))
        route = routes.at(m.log_time)
        missing = [n for n, v in (("FrenetObstacles", scene), ("Partition", part), ("Corridor", cor),
                                  ("route", route)) if v is None]
        if route is not None:
            warm.on_route(route.waypoints.tobytes())
        if scene is not None:
            warm.solver_for(ego, scene.grid.n, scene.grid.ds)
        if missing:
            warm.previous = out.to_path()
            return "no " + ", ".join(missing) + " for this cycle"
        assert scene is not None and part is not None and cor is not None and route is not None  # none is missing
        result = warm.plan(scene.to_scene(), part, cor.to_corridor(), ego, routes.ref(route), _bounds_config(cor, cfg))
        warm.previous = out.to_path()
        return LocalPathMsg.from_result(result, out.header, stop_s=result.stop_s,
                                        governor=cor.governor, epoch=cor.epoch)

    return step


_STEPS = {Stage.PERCEPTION: _perception, Stage.DECISION: _decision, Stage.BOUNDS: _bounds,
          Stage.OPTIMIZER: _optimizer}


def replay(log: RecordedLog, stage: Stage | str, *, namespace: str | None = None,
           tolerance: float = DEFAULT_TOLERANCE,
           overrides: Mapping[str, dict[str, object]] | None = None,
           progress: Callable[[int, int], None] | None = None) -> ReplayResult:
    """Re-run `stage` on every recorded output's inputs and diff (`overrides`: per-stage config fields,
    e.g. {"optimizer": {...}}, as a node's --config file gives them)."""
    stage = Stage(stage)
    found = namespaces(log)
    ns = namespace or (found[0] if len(found) == 1 else None)
    if ns is None:
        raise ReplayError(f"the log holds namespaces {found}: choose one with --namespace"
                          if found else "the log holds no data channel")
    rec = _Recorded(log, ns)
    cfg, state = _config(rec, overrides)
    step = _STEPS[stage](rec, cfg, state)
    outputs = rec.all(OUTPUT[stage])
    if not outputs:
        raise ReplayError(f"no recorded {OUTPUT[stage].value} messages of {stage.value} in namespace {ns}")
    result = ReplayResult(stage, tolerance)
    for i, (m, out) in enumerate(outputs):
        mine = step(m, out)
        if isinstance(mine, str):
            result.skipped[out.header.cycle] = mine
        else:
            result.diffs.append(CycleDiff(out.header.cycle, field_deltas(_dump(mine), _dump(out))))
        if progress:
            progress(i + 1, len(outputs))
    return result


# -- publishing a log back ----------------------------------------------------------------
def recorded_messages(log: RecordedLog, exclude: Stage | str | None = None) -> Iterator[LogMessage]:
    """The data-channel messages of the log in log-time order, without `exclude`'s outputs
    (diagnostics, events, scene and rejected channels are never replayed)."""
    skip = None if exclude is None else OUTPUT[Stage(exclude)]
    for m in log.messages:
        ch = topics.parse_channel(m.topic)
        if ch is not None and ch.channel is not skip:
            yield m
