"""Boundary Generator node: Partition(c) + FrenetObstacles(c) → Corridor(c), via `bounds.corridor` (DESIGN §3).

Scenes are cached by cycle (the last `CACHE` of them); a partition that arrives before its
scene waits, as long as the scene is not older than the cache. Waits for the vehicle params
(first VehicleState) that fix the ego shape and config scale.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from pathlib import Path

from pydantic import BaseModel, ValidationError

from common import topics
from common.messages import CorridorMsg, FrenetObstaclesMsg, Header, PartitionMsg, VehicleStateMsg
from common.model import EgoShape, FrenetScene
from common.transport import ServiceRuntime, TransportError, ZenohSettings, add_zenoh_args
from services.bounds import core as bounds
from services.bounds.config import BoundsConfig
from services.pipeline import PlannerConfig

NAME = "bounds"
CACHE = 16  # cycles of scenes / early partitions kept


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


class BoundsNode:
    def __init__(self, rt: ServiceRuntime, overrides: dict[str, object]):
        self.rt = rt
        self.overrides = overrides
        self.config: BoundsConfig | None = None
        self.ego: EgoShape | None = None
        self.scenes: dict[int, FrenetScene] = {}
        self.pending: dict[int, PartitionMsg] = {}  # partitions whose scene has not arrived yet
        self.pub = rt.publisher(topics.corridor(rt.namespace), CorridorMsg)
        rt.subscribe_latest(topics.vehicle_state(rt.namespace), VehicleStateMsg, self.on_state)
        rt.subscribe_queue(topics.frenet_obstacles(rt.namespace), FrenetObstaclesMsg, self.on_scene, maxlen=CACHE)
        rt.subscribe_latest(topics.partition(rt.namespace), PartitionMsg, self.on_partition)
        rt.set_stats(notes=["waiting for vehicle params"])

    def on_state(self, msg: VehicleStateMsg) -> None:
        if self.config is not None:  # vehicle params never change within a run
            return
        base = PlannerConfig.for_vehicle(msg.vehicle.to_vehicle()).bounds
        self.config = BoundsConfig.model_validate({**base.model_dump(), **self.overrides})
        self.rt.config = self.config
        self.ego = msg.vehicle.ego_shape()
        self.rt.set_stats(notes=[])
        for cycle in [c for c in self.pending if c in self.scenes]:
            self._run(self.pending.pop(cycle))

    def on_scene(self, msg: FrenetObstaclesMsg) -> None:
        cycle = msg.header.cycle
        remember(self.scenes, cycle, msg.to_scene())
        if cycle in self.pending and self.config is not None:
            self._run(self.pending.pop(cycle))

    def on_partition(self, msg: PartitionMsg) -> None:
        if self.config is None or msg.header.cycle not in self.scenes:
            remember(self.pending, msg.header.cycle, msg)
            return
        self._run(msg)

    def _run(self, msg: PartitionMsg) -> None:
        scene = self.scenes[msg.header.cycle]
        t0 = time.perf_counter()
        corridor = bounds.corridor(scene, msg.to_partition(), self.ego, self.config)
        self.rt.observe_latency("bg", (time.perf_counter() - t0) * 1e3)
        header = Header.for_cycle(msg.header.cycle)
        self.pub.put(CorridorMsg.from_corridor(corridor, header, governor=msg.governor, epoch=msg.epoch))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog=f"fcp service {NAME}", description="FCP Boundary Generator node")
    add_zenoh_args(parser)
    parser.add_argument("--instance", metavar="ID", default=None, help="instance id (default: <host>-<pid>)")
    parser.add_argument("--config", type=Path, metavar="FILE", default=None,
                        help="JSON of BoundsConfig; its fields override the vehicle-scaled defaults")
    args = parser.parse_args(argv)
    try:
        settings = ZenohSettings.from_args(args)
        if args.instance is not None:
            topics.chunk(args.instance, "instance")
        overrides = load_overrides(args.config, BoundsConfig)
    except (ValidationError, ValueError, OSError) as err:
        parser.error(str(err))
    try:
        with ServiceRuntime(NAME, settings, instance=args.instance) as rt:
            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, lambda *_: rt.request_stop())
            BoundsNode(rt, overrides)
            rt.start()
            print(f"ready {NAME} {rt.instance}", flush=True)
            rt.spin()
    except TransportError as err:
        print(f"{NAME}: {err}", file=sys.stderr)
        return 1
    return 0
