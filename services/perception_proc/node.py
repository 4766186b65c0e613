"""Data Processor node: ObjectList(c) → FrenetObstacles(c), via `perception.process` (DESIGN §3).

Waits for the route (ReferencePath, also queried once at start for a late join) and the
vehicle params (first VehicleState: they fix the scale of the stage config).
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
from common.messages import FrenetObstaclesMsg, Header, ObjectListMsg, ReferencePathMsg, VehicleStateMsg
from common.transport import ServiceRuntime, TransportError, ZenohSettings, add_zenoh_args
from services.perception_proc import core as perception
from services.perception_proc.config import PerceptionConfig
from services.pipeline import PlannerConfig

NAME = "perception_proc"


def load_overrides(path: Path | None, model: type[BaseModel]) -> dict[str, object]:
    """The fields a `--config` JSON file sets (validated against `model`); {} without a file."""
    if path is None:
        return {}
    try:
        return model.model_validate(json.loads(path.read_text())).model_dump(exclude_unset=True)
    except ValidationError as err:
        why = "; ".join(f"{'.'.join(map(str, e['loc'])) or 'file'}: {e['msg']}" for e in err.errors())
        raise ValueError(f"--config {path}: {why}") from None


def same_route(a: ReferencePathMsg | None, b: ReferencePathMsg) -> bool:
    return a is not None and np.array_equal(a.waypoints, b.waypoints) and a.road() == b.road()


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


class PerceptionNode:
    def __init__(self, rt: ServiceRuntime, overrides: dict[str, object]):
        self.rt = rt
        self.overrides = overrides
        self.config: PerceptionConfig | None = None
        self.route: ReferencePathMsg | None = None
        self.ref: ReferencePath | None = None
        self._missing: list[str] | None = None
        self.pub = rt.publisher(topics.frenet_obstacles(rt.namespace), FrenetObstaclesMsg)
        rt.subscribe_latest(topics.reference(rt.namespace), ReferencePathMsg, self.on_route)
        rt.subscribe_latest(topics.vehicle_state(rt.namespace), VehicleStateMsg, self.on_state)
        rt.subscribe_latest(topics.objects(rt.namespace), ObjectListMsg, self.on_objects)
        self._note()

    def on_route(self, msg: ReferencePathMsg) -> None:
        if not same_route(self.route, msg):
            self.ref = msg.to_reference_path()
            self.route = msg
        self._note()

    def on_state(self, msg: VehicleStateMsg) -> None:
        if self.config is None:  # vehicle params never change within a run
            base = PlannerConfig.for_vehicle(msg.vehicle.to_vehicle()).perception
            self.config = PerceptionConfig.model_validate({**base.model_dump(), **self.overrides})
            self.rt.config = self.config
        self._note()

    def on_objects(self, msg: ObjectListMsg) -> None:
        if self._note():
            return
        ego = msg.to_ego()
        t0 = time.perf_counter()
        scene = perception.process(msg.to_objects(), ego, self.ref, self.route.road(), self.config)
        self.rt.observe_latency("dp", (time.perf_counter() - t0) * 1e3)
        self.pub.put(FrenetObstaclesMsg.from_scene(scene, Header.for_cycle(msg.header.cycle), ego))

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
    parser = argparse.ArgumentParser(prog=f"fcp service {NAME}", description="FCP Data Processor node")
    add_zenoh_args(parser)
    parser.add_argument("--instance", metavar="ID", default=None, help="instance id (default: <host>-<pid>)")
    parser.add_argument("--config", type=Path, metavar="FILE", default=None,
                        help="JSON of PerceptionConfig; its fields override the vehicle-scaled defaults")
    args = parser.parse_args(argv)
    try:
        settings = ZenohSettings.from_args(args)
        if args.instance is not None:
            topics.chunk(args.instance, "instance")
        overrides = load_overrides(args.config, PerceptionConfig)
    except (ValidationError, ValueError, OSError) as err:
        parser.error(str(err))
    try:
        with ServiceRuntime(NAME, settings, instance=args.instance) as rt:
            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, lambda *_: rt.request_stop())
            node = PerceptionNode(rt, overrides)
            rt.start()
            query_route(rt, node.on_route)
            print(f"ready {NAME} {rt.instance}", flush=True)
            rt.spin()
    except TransportError as err:
        print(f"{NAME}: {err}", file=sys.stderr)
        return 1
    return 0
