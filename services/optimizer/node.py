"""Path Optimizer node: Corridor(c) + FrenetObstacles(c) + Partition(c) → LocalPath(c), via
`optimizer.plan_path` (DESIGN §3).

Scenes and partitions are cached by cycle (the last `CACHE`); a corridor whose scene or
partition has not arrived yet waits for them. The solver is built once per (ego shape, N, Δs),
the previous path warm-starts the next solve (reset when the route changes). Waits for the
route (also queried once at start) and the vehicle params (first VehicleState).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from pydantic import BaseModel, ValidationError

from common import topics
from common.codec import decode
from common.frenet import ReferencePath
from common.messages import (
    CorridorMsg,
    FrenetObstaclesMsg,
    Header,
    LocalPathMsg,
    PartitionMsg,
    ReferencePathMsg,
    VehicleStateMsg,
)
from common.model import EgoShape, FrenetScene, Partition, Path as LocalPath
from common.transport import ServiceRuntime, TransportError, ZenohSettings, add_zenoh_args
from services.optimizer import core as optimizer
from services.optimizer.config import OptimizerConfig
from services.pipeline import PlannerConfig

NAME = "optimizer"
CACHE = 16  # cycles of scenes / partitions / early corridors kept


def load_overrides(path: Path | None, model: type[BaseModel]) -> dict[str, object]:
    """The fields a `--config` JSON file sets (validated against `model`); {} without a file."""
    if path is None:
        return {}
    try:
        return model.model_validate(json.loads(path.read_text())).model_dump(exclude_unset=True)
    except ValidationError as err:
        why = "; ".join(f"{'.'.join(map(str, e['loc'])) or 'file'}: {e['msg']}" for e in err.errors())
        raise ValueError(f"--config {path}: {why}") from None


def remember(cache: dict, key: int, value: object) -> None:
    """Insert, dropping the oldest entries beyond CACHE (dicts keep insertion order)."""
    cache.pop(key, None)
    cache[key] = value
    while len(cache) > CACHE:
        cache.pop(next(iter(cache)))


def query_route(rt: ServiceRuntime, deliver: Callable[[ReferencePathMsg], None]) -> None:
    """Ask the bridge's route queryable once, off the worker thread (a node may start after it published)."""

    def run() -> None:
        try:
            for reply in rt.session.get(topics.reference(rt.namespace), timeout=2.0):
                if reply.ok is not None:
                    msg = decode(reply.ok.payload.to_bytes(), ReferencePathMsg)
                    rt.call_soon(lambda: deliver(msg))
                    return
        except Exception as err:  # no bridge yet, a closing session, a bad reply: the subscription still serves
            rt.log.debug("route query: %s", err)

    threading.Thread(target=run, name=f"{rt.service}-route", daemon=True).start()


class OptimizerNode:
    def __init__(self, rt: ServiceRuntime, overrides: dict[str, object]):
        self.rt = rt
        self.overrides = overrides
        self.config: OptimizerConfig | None = None
        self.ego: EgoShape | None = None
        self.route: ReferencePathMsg | None = None
        self.ref: ReferencePath | None = None
        self.solver: optimizer.PathSolver | None = None
        self.solver_key: tuple[EgoShape, int, float] | None = None
        self.previous: LocalPath | None = None
        self.scenes: dict[int, FrenetScene] = {}
        self.partitions: dict[int, Partition] = {}
        self.pending: dict[int, CorridorMsg] = {}  # corridors still missing their scene or partition
        self._missing: list[str] | None = None
        ns = rt.namespace
        self.pub = rt.publisher(topics.local_path(ns), LocalPathMsg)
        rt.subscribe_latest(topics.reference(ns), ReferencePathMsg, self.on_route)
        rt.subscribe_latest(topics.vehicle_state(ns), VehicleStateMsg, self.on_state)
        rt.subscribe_queue(topics.frenet_obstacles(ns), FrenetObstaclesMsg, self.on_scene, maxlen=CACHE)
        rt.subscribe_queue(topics.partition(ns), PartitionMsg, self.on_partition, maxlen=CACHE)
        rt.subscribe_latest(topics.corridor(ns), CorridorMsg, self.on_corridor)
        self._note()

    def on_route(self, msg: ReferencePathMsg) -> None:
        if self.route is None or not np.array_equal(self.route.waypoints, msg.waypoints):
            self.ref = msg.to_reference_path()
            self.previous = None  # a path on another route is no warm start
        self.route = msg
        self._drain()

    def on_state(self, msg: VehicleStateMsg) -> None:
        if self.config is None:  # vehicle params never change within a run
            base = PlannerConfig.for_vehicle(msg.vehicle.to_vehicle()).optimizer
            self.config = OptimizerConfig.model_validate({**base.model_dump(), **self.overrides})
            self.rt.config = self.config
            self.ego = msg.vehicle.ego_shape()
            self._drain()

    def on_scene(self, msg: FrenetObstaclesMsg) -> None:
        remember(self.scenes, msg.header.cycle, msg.to_scene())
        self._drain()

    def on_partition(self, msg: PartitionMsg) -> None:
        remember(self.partitions, msg.header.cycle, msg.to_partition())
        self._drain()

    def on_corridor(self, msg: CorridorMsg) -> None:
        remember(self.pending, msg.header.cycle, msg)
        self._drain()

    def _drain(self) -> None:
        """Plan every waiting corridor whose inputs are all here, oldest first."""
        if self._note():
            return
        for cycle in [c for c in self.pending if c in self.scenes and c in self.partitions]:
            self._plan(self.pending.pop(cycle))

    def _plan(self, msg: CorridorMsg) -> None:
        cycle = msg.header.cycle
        scene = self.scenes[cycle]
        key = (self.ego, scene.grid.n, scene.grid.ds)
        if key != self.solver_key:
            self.solver = optimizer.make_solver(self.config, self.ego, scene.grid.n, scene.grid.ds)
            self.solver_key = key
            self.previous = None
        corridor = msg.to_corridor()
        t0 = time.perf_counter()
        result = optimizer.plan_path(self.solver, scene, self.partitions[cycle], corridor, self.ref, self.previous)
        self.rt.observe_latency("po", (time.perf_counter() - t0) * 1e3)
        self.previous = result.path
        out = LocalPathMsg.from_result(result, Header.for_cycle(cycle), stop_s=corridor.first_blocked_s,
                                       governor=msg.governor, epoch=msg.epoch)
        self.pub.put(out)

    def _note(self) -> list[str]:
        """The inputs still missing (kept in the Diagnostics notes; logged when they change)."""
        missing = [w for w, v in (("route", self.route), ("vehicle params", self.config)) if v is None]
        if missing != self._missing:
            self._missing = missing
            self.rt.set_stats(notes=[f"waiting for {w}" for w in missing])
            if missing:
                self.rt.log.info("waiting for %s", ", ".join(missing))
        return missing


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog=f"fcp service {NAME}", description="FCP Path Optimizer node")
    add_zenoh_args(parser)
    parser.add_argument("--instance", metavar="ID", default=None, help="instance id (default: <host>-<pid>)")
    parser.add_argument("--config", type=Path, metavar="FILE", default=None,
                        help="JSON of OptimizerConfig; its fields override the vehicle-scaled defaults")
    args = parser.parse_args(argv)
    try:
        settings = ZenohSettings.from_args(args)
        if args.instance is not None:
            topics.chunk(args.instance, "instance")
        overrides = load_overrides(args.config, OptimizerConfig)
    except (ValidationError, ValueError, OSError) as err:
        parser.error(str(err))
    try:
        with ServiceRuntime(NAME, settings, instance=args.instance) as rt:
            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, lambda *_: rt.request_stop())
            node = OptimizerNode(rt, overrides)
            rt.start()
            query_route(rt, node.on_route)
            print(f"ready {NAME} {rt.instance}", flush=True)
            rt.spin()
    except TransportError as err:
        print(f"{NAME}: {err}", file=sys.stderr)
        return 1
    return 0
