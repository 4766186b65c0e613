"""Shared by the stage-node tests: node subprocesses, a harness session, the scenario's inputs.

Imported by path (pytest runs with --import-mode=importlib, so tests are no package).
"""

from __future__ import annotations

import os
import queue
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from common.messages import DiagnosticsMsg, FrenetObstaclesMsg, Header, ObjectListMsg, ReferencePathMsg, VehicleStateMsg
from common.model import CycleResult, ObjectKind, PerceivedObject
from common.scenario import Scenario, load_scenario
from common.transport import ServiceRuntime, ZenohSettings, list_alive, query_status
from composition.pipeline import Planner, PlannerConfig
from services.perception_proc import core as perception
from simulation.world import World

REPO = Path(__file__).resolve().parents[2]
SCENARIO = REPO / "scenarios" / "paper_comparative.json"
TIMEOUT = 30.0  # [s] deadline for one message or a node start: generous, a loaded 2-core machine starts a node in > 8 s


@dataclass(frozen=True)
class Inputs:
    """The bridge's messages for one perception frame of the scenario, and the in-process cycle."""

    scenario: Scenario
    route: ReferencePathMsg
    state: VehicleStateMsg
    objects: ObjectListMsg
    expected: CycleResult  # Planner.step on the same objects and ego


def scenario_inputs(cycle: int) -> Inputs:
    sc = load_scenario(SCENARIO)
    world = World(sc)
    perceived = world.perceive(np.random.default_rng(0), noise=False)
    ego = world.ego_state()
    header = Header.for_cycle(cycle)
    return Inputs(
        scenario=sc,
        route=ReferencePathMsg.from_scenario(sc, header),
        state=VehicleStateMsg.from_ego(ego, sc.ego.vehicle, header),
        objects=ObjectListMsg.from_perception(perceived, ego, header),
        expected=Planner.for_scenario(sc).step(perceived, ego),
    )


def two_gap_scene(inp: Inputs, cycle: int) -> FrenetObstaclesMsg:
    """A pedestrian at s = 20 m, d = 1.5 m on the scenario's road: both gaps fit the ego, so the
    policies differ (cost and hysteresis pass on its right, risk leaves it to the optimizer)."""
    ref = inp.route.to_reference_path()
    x, y = ref.to_cartesian(20.0, 1.5)
    ped = PerceivedObject(id="ped", kind=ObjectKind.PEDESTRIAN, x=float(x), y=float(y), yaw=0.0, speed=0.0,
                          length=0.5, width=0.5)
    ego = inp.objects.to_ego()
    config = PlannerConfig.for_vehicle(inp.scenario.ego.vehicle).perception
    scene = perception.process([ped], ego, ref, inp.route.road(), config)
    return FrenetObstaclesMsg.from_scene(scene, Header.for_cycle(cycle), ego)


class Node:
    """One `python -m services.<name>` subprocess; `start` waits for its "ready" line."""

    def __init__(self, name: str, settings: ZenohSettings, *args: str):
        cmd = [sys.executable, "-m", f"services.{name}", "--connect", settings.connect[0],
               "--namespace", settings.namespace, *args]
        self.name = name
        self.instance: str | None = None
        self.proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                     env={**os.environ, "PYTHONUNBUFFERED": "1"})
        self._lines: queue.Queue[str] = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self._lines.put(line)

    def wait_ready(self) -> str:
        """The instance id from "ready <service> <instance>"."""
        deadline = time.monotonic() + TIMEOUT
        while time.monotonic() < deadline:
            try:
                line = self._lines.get(timeout=0.05)
            except queue.Empty:
                if self.proc.poll() is not None:
                    pytest.fail(f"{self.name} exited {self.proc.returncode}: {self.proc.stderr.read()}")
                continue
            parts = line.split()
            if parts[:2] == ["ready", self.name]:
                self.instance = parts[2]
                return self.instance
        pytest.fail(f"{self.name} not ready after {TIMEOUT} s")

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=TIMEOUT)  # a clean stop (exit 0) is asserted: no SIGKILL on a slow machine
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        return self.proc.returncode


class Harness:
    """The test's own session: typed publishers, and every message of the watched keys collected."""

    def __init__(self, settings: ZenohSettings):
        self.rt = ServiceRuntime("harness", settings, instance="test")
        self.ns = settings.namespace
        self._got: dict[str, list] = {}
        self._lock = threading.Lock()

    def watch(self, key: str, model: type) -> None:
        self._got[key] = []

        def on(msg: object) -> None:
            with self._lock:
                self._got[key].append(msg)

        self.rt.subscribe_queue(key, model, on, maxlen=1000)

    def got(self, key: str) -> list:
        with self._lock:
            return list(self._got[key])

    def start(self, *nodes: Node, wait_for: Callable[..., object]) -> None:
        """Wait for every node's "ready" and its liveliness token at the router: the token is declared
        after the subscriptions on the same link, so from then on the router routes to all of them."""
        want = {(n.name, n.wait_ready()) for n in nodes}

        def seen() -> bool:
            alive = {(a.service, a.instance) for a in list_alive(self.rt.session, self.ns, timeout=0.5)}
            return want <= alive

        wait_for(seen, timeout=TIMEOUT, what=f"liveliness of {sorted(want)}")

    def put(self, key: str, msg: object, wait_for: Callable[..., object]) -> None:
        """Publish once a subscriber matches (a node's subscription may still be propagating)."""
        pub = self.rt.publisher(key, type(msg))
        wait_for(lambda: pub.matched, timeout=TIMEOUT, what=f"a subscriber on {key}")
        pub.put(msg)

    def await_cycle(self, key: str, cycle: int, wait_for: Callable[..., object], **match: object):
        """The first message on `key` with header.cycle == cycle (and the given field values)."""

        def find():
            for m in self.got(key):
                if m.header.cycle == cycle and all(getattr(m, k) == v for k, v in match.items()):
                    return m
            return None

        return wait_for(find, timeout=TIMEOUT, what=f"cycle {cycle} on {key}")

    def statuses(self, service: str) -> list[DiagnosticsMsg]:
        """Every instance's status, sorted by instance id."""
        return query_status(self.rt.session, self.ns, service)

    def status(self, service: str) -> DiagnosticsMsg | None:
        found = self.statuses(service)
        return found[0] if found else None

    def await_status(self, service: str, pred: Callable[[DiagnosticsMsg], bool],
                     wait_for: Callable[..., object], what: str) -> DiagnosticsMsg:
        def check():
            d = self.status(service)
            return d if d is not None and pred(d) else None

        return wait_for(check, timeout=TIMEOUT, what=f"{service} status: {what}")

    def await_rejected(self, service: str, key: str, wait_for: Callable[..., object]) -> DiagnosticsMsg:
        """Send random bytes on `key` and wait until `service` counts them as rejected."""
        before = self.await_status(service, lambda d: True, wait_for, "answering").rejected_by_key.get(key, 0)
        self.rt.session.put(key, np.random.default_rng(1).bytes(64))
        return self.await_status(service, lambda d: d.rejected_by_key.get(key, 0) > before, wait_for,
                                 f"rejected on {key}")

    def close(self) -> None:
        self.rt.close()

