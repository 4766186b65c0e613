"""Tracker node over real Zenoh: commands at the control rate, a stop when the path goes stale."""

from __future__ import annotations

import itertools
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from common import topics
from common.geometry import box_corners
from common.messages import CommandMsg, FrenetObstaclesMsg, Header, LocalPathMsg, ReferencePathMsg, VehicleStateMsg
from common.model import EgoFrenet, EgoState, FrenetObstacle, FrenetScene, Grid, ObstacleKind, RoadLimits
from common.scenario import load_scenario
from common.transport import ServiceRuntime, query_status

ROOT = Path(__file__).resolve().parents[3]
SCENARIO = load_scenario(ROOT / "scenarios" / "mushr_track.json")


def _path_msg(cycle: int, frame_ns: int = 0) -> LocalPathMsg:
    s = np.linspace(0.0, 6.0, 31)
    z = np.zeros_like(s)
    return LocalPathMsg(
        header=Header.for_cycle(cycle, frame_ns), status="optimal", s=s, d=z, phi=z, u=z[:-1], x=s, y=z, yaw=z, kappa=z,
        cost=0.0, iterations=1, solve_ms=1.0, max_slack=0.0, solver="test", message="", stop_s=None,
        governor="g", epoch=1,
    )


@pytest.fixture
def tracker(zenoh_endpoint, zenoh_settings):
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.tracker", "--connect", zenoh_endpoint, "--namespace",
         zenoh_settings.namespace, "--instance", "t1"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    try:
        line = proc.stdout.readline()
        assert line.strip() == "ready tracker t1", proc.stderr.read() if proc.poll() is not None else line
        yield proc
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()


def test_commands_follow_the_path_then_stop_when_it_goes_stale(tracker, zenoh_settings, wait_for):
    v = zenoh_settings.namespace
    commands: list[tuple[float, CommandMsg]] = []
    with ServiceRuntime("tracker_test", zenoh_settings) as rt:
        rt.subscribe_queue(topics.command(v), CommandMsg, lambda m: commands.append((time.monotonic(), m)), 1000)
        ref_pub = rt.publisher(topics.reference(v), ReferencePathMsg)
        state_pub = rt.publisher(topics.vehicle_state(v), VehicleStateMsg)
        path_pub = rt.publisher(topics.local_path(v), LocalPathMsg)
        rt.start()
        wait_for(lambda: commands, timeout=30.0, what="a first command")
        assert commands[-1][1].stop and commands[-1][1].reason == "no path" and commands[-1][1].path_cycle is None

        ego = EgoState(x=0.5, y=0.02, yaw=0.0, speed=0.3)
        reference = ReferencePathMsg.from_scenario(SCENARIO, Header.for_cycle(0))
        streaming = threading.Event()
        streaming.set()
        last_path = [0.0]

        def stream() -> None:
            cycle = 7
            while streaming.is_set():
                ref_pub.put(reference)  # every time: the first may go out before the tracker's route is known
                state_pub.put(VehicleStateMsg.from_ego(ego, SCENARIO.ego.vehicle, Header.for_cycle(cycle)))
                last_path[0] = time.monotonic()  # before the put: the tracker's stale clock starts later
                path_pub.put(_path_msg(cycle))
                cycle += 1
                time.sleep(0.05)

        t = threading.Thread(target=stream, daemon=True)
        t.start()
        try:
            wait_for(lambda: any(not c.stop for _, c in commands), timeout=30.0, what="a driving command")
            t_first = next(ts for ts, c in commands if not c.stop)
            wait_for(lambda: commands[-1][0] - t_first > 0.5 and sum(not c.stop for _, c in commands) >= 10,
                     timeout=30.0, what="0.5 s and 10 driving commands")
        finally:
            streaming.clear()
            t.join()
        driving = [(ts, c) for ts, c in commands if ts >= t_first and not c.stop]
        span = driving[-1][0] - driving[0][0]
        assert len(driving) >= 10 and span > 0.5  # the 50 Hz rate itself is a bench figure, not asserted here
        for _, c in driving:
            assert c.path_cycle is not None and c.path_cycle >= 7
            assert c.header.cycle == c.path_cycle
            assert c.accel > 0.0  # 0.3 m/s towards the 0.8 m/s cruise speed
            assert 0.0 < c.speed <= SCENARIO.ego.cruise_speed
            assert abs(c.steer) < 0.2  # ego 2 cm left of a straight path: a small right turn
        assert driving[-1][1].steer < 0.0

        stopped_at = last_path[0]
        wait_for(lambda: commands[-1][1].stop, timeout=30.0, what="a stop command")
        t_stop, stop_cmd = next((ts, c) for ts, c in commands if ts > stopped_at and c.stop)
        # not before the newest path is stale-after (0.25 s) old; how soon after is the machine's load
        assert t_stop - stopped_at >= 0.25
        assert stop_cmd.reason == "stale path" and stop_cmd.accel < 0.0 and stop_cmd.path_cycle is not None
        assert stop_cmd.steer == pytest.approx(driving[-1][1].steer)

        keys = [topics.local_path(v), topics.vehicle_state(v), topics.reference(v), topics.frenet_obstacles(v)]
        for key in keys:
            rt.session.put(key, os.urandom(40))
        status = wait_for(lambda: [d for d in query_status(rt.session, v, "tracker") if d.rejected >= 4],
                          timeout=30.0, what="4 rejected payloads")[0]
        assert all(status.rejected_by_key[k] == 1 for k in keys)
        n = len(commands)
        wait_for(lambda: len(commands) > n + 5, timeout=30.0, what="commands after the malformed payloads")


def _obstacles_msg(cycle: int, s: float) -> FrenetObstaclesMsg:
    """A stalled car across the test path at s (mushr scale), in a scene around the ego at s = 0.5."""
    box = box_corners(s, 0.0, 0.3, 0.44, 0.27)
    car = FrenetObstacle(id="stalled", kind=ObstacleKind.VEHICLE, members=("stalled",), s=s, d=0.0, heading=0.3,
                         speed=0.0, vs=0.0, vd=0.0, outline=box * 1.2 - (0.2 * s, 0.0), points=box, footprint=box,
                         dynamic=False)
    scene = FrenetScene(ego=EgoFrenet(s=0.5, d=0.02, phi=0.0, speed=0.3), static=(car,), dynamic=(),
                        grid=Grid(s0=0.5, ds=0.1, n=31), road=RoadLimits(right=-0.3, left=0.6))
    return FrenetObstaclesMsg.from_scene(scene, Header.for_cycle(cycle), EgoState(x=0.5, y=0.02, yaw=0.0, speed=0.3))


def _publish_until(rt: ServiceRuntime, wait_for, done, what: str, path_for, obstacles_for=None) -> None:
    """The tracker's inputs as a 20 Hz stream (route, state, obstacles when `obstacles_for`, `path_for(cycle)`),
    published between the polls of `done` until it holds (30 s at most)."""
    v = rt.namespace
    ref_pub = rt.publisher(topics.reference(v), ReferencePathMsg)
    state_pub = rt.publisher(topics.vehicle_state(v), VehicleStateMsg)
    obstacles_pub = rt.publisher(topics.frenet_obstacles(v), FrenetObstaclesMsg)
    path_pub = rt.publisher(topics.local_path(v), LocalPathMsg)
    ego = EgoState(x=0.5, y=0.02, yaw=0.0, speed=0.3)
    reference = ReferencePathMsg.from_scenario(SCENARIO, Header.for_cycle(0))
    cycle, last = [20], [-1.0]

    def step():
        if time.monotonic() - last[0] >= 0.05:  # a 20 Hz input stream, checked between messages
            ref_pub.put(reference)  # every time: the first may go out before the tracker's route is known
            state_pub.put(VehicleStateMsg.from_ego(ego, SCENARIO.ego.vehicle, Header.for_cycle(cycle[0])))
            if obstacles_for is not None:
                obstacles_pub.put(obstacles_for(cycle[0]))
            path_pub.put(path_for(cycle[0]))
            cycle[0], last[0] = cycle[0] + 1, time.monotonic()
        return done()

    wait_for(step, timeout=30.0, what=what)


def test_a_static_obstacle_on_the_path_makes_the_commands_stop_short_of_it(tracker, zenoh_settings, wait_for):
    v = zenoh_settings.namespace
    commands: list[CommandMsg] = []
    with ServiceRuntime("tracker_test", zenoh_settings) as rt:
        rt.subscribe_queue(topics.command(v), CommandMsg, commands.append, 1000)
        rt.start()

        def publish_until(done, what: str) -> None:
            _publish_until(rt, wait_for, done, what, _path_msg, lambda c: _obstacles_msg(c, 1.0))

        def braking() -> bool:
            obstructed = [c for c in commands if c.reason == "obstructed"]
            return len(obstructed) >= 5 and obstructed[-1].accel < 0.0

        publish_until(braking, "obstructed commands braking")
        # the car's rear is 0.3 m ahead of the ego's front: within stop_margin (0.2 m at this scale)
        # of where the footprints would touch, so the ego is told to come to rest now
        obstructed = [c for c in commands if c.reason == "obstructed"]
        assert all(c.stop and c.speed == 0.0 for c in obstructed)
        # the command falls at the jerk bound from wherever it was: a path planned before the obstacle
        # arrived (the tracker's inputs are separate streams) may have left it accelerating; a stop for
        # another reason between two obstructed commands (a stale path on a loaded machine) resets it
        pairs = [(a.accel, b.accel) for a, b in itertools.pairwise(commands)
                 if a.reason == b.reason == "obstructed"]
        assert all(b <= a + 1e-9 for a, b in pairs), pairs


def test_paths_planned_from_frames_older_than_the_limit_are_never_driven(tracker, zenoh_settings, wait_for):
    """Paths at 20 Hz, each stamped with a perception frame 0.8 s old (the default limit is 0.5 s): the tracker
    commands a stop for that reason every tick, and its Diagnostics carry the frame age."""
    v = zenoh_settings.namespace
    commands: list[CommandMsg] = []
    with ServiceRuntime("tracker_test", zenoh_settings) as rt:
        rt.subscribe_queue(topics.command(v), CommandMsg, commands.append, 1000)
        rt.start()
        status: list = []

        def done() -> bool:
            if sum(c.path_cycle is not None for c in commands) < 20:
                return False
            status[:] = [d for d in query_status(rt.session, v, "tracker", timeout=0.5)
                         if "frame_age.p50" in d.latency_ms]
            return bool(status)

        _publish_until(rt, wait_for, done, "20 commands with a path and the frame age in the Diagnostics",
                       lambda c: _path_msg(c, frame_ns=time.time_ns() - 800_000_000))
        with_path = [c for c in commands if c.path_cycle is not None]
        assert all(c.stop for c in with_path)  # never driven (a query's pause may make one stale as well)
        assert sum(c.reason == "path of an old perception frame" for c in with_path) >= 20, \
            {c.reason for c in with_path}
        assert status[0].latency_ms["frame_age.p50"] >= 800.0
