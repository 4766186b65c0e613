"""Vehicle bridge node over real Zenoh: the wall clock (frozen until a path is followed, real-time steps) and the
sim clock (a lockstep against stand-in stages: each step once its messages are in, a silent stage named)."""

from __future__ import annotations

import itertools
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from common import topics
from common.codec import decode
from common.messages import (
    AdminEventMsg,
    CommandMsg,
    CorridorMsg,
    FrenetEgoMsg,
    FrenetObstaclesMsg,
    GridMsg,
    Header,
    LocalPathMsg,
    ObjectListMsg,
    PartitionMsg,
    ReferencePathMsg,
    RoadMsg,
    VehicleStateMsg,
)
from common.transport import ServiceRuntime, query_admin, query_status

ROOT = Path(__file__).resolve().parents[3]
SCENARIO = ROOT / "scenarios" / "mushr_track.json"


def _bridge(endpoint: str, namespace: str, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "services.vehicle_bridge", "--connect", endpoint, "--namespace", namespace,
         "--instance", "b1", *extra],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )


def _stop(proc: subprocess.Popen) -> None:
    proc.terminate()
    try:
        proc.wait(timeout=15)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def _command(path_cycle: int | None, accel: float) -> CommandMsg:
    return CommandMsg(header=Header.for_cycle(path_cycle or 0), speed=1.0, accel=accel, steer=0.0, stop=False,
                      reason="", path_cycle=path_cycle)


def test_frozen_until_a_path_is_followed_then_drives_and_brakes(zenoh_endpoint, zenoh_settings, wait_for):
    v = zenoh_settings.namespace
    states: list[VehicleStateMsg] = []
    frames: list[ObjectListMsg] = []
    refs: list[ReferencePathMsg] = []
    with ServiceRuntime("bridge_test", zenoh_settings) as rt:
        rt.subscribe_queue(topics.vehicle_state(v), VehicleStateMsg, states.append, 10_000)
        rt.subscribe_queue(topics.objects(v), ObjectListMsg, frames.append, 10_000)
        rt.subscribe_queue(topics.reference(v), ReferencePathMsg, refs.append, 100)
        cmd_pub = rt.publisher(topics.command(v), CommandMsg)
        rt.start()
        proc = _bridge(zenoh_endpoint, v, "--scenario", str(SCENARIO), "--clock", "wall", "--time-scale", "5")
        try:
            assert proc.stdout.readline().strip() == "ready vehicle_bridge b1"
            wait_for(lambda: refs and len(frames) >= 5 and len(states) >= 20, timeout=30.0, what="bridge outputs")
            ref = refs[0]
            assert ref.scenario == "mushr_track" and ref.goal_s == 10.0 and ref.cruise_speed == 0.8
            replies = [r.ok for r in rt.session.get(topics.reference(v), timeout=2.0) if r.ok is not None]
            assert len(replies) == 1
            assert decode(replies[0].payload.to_bytes(), ReferencePathMsg).waypoints.tolist() == ref.waypoints.tolist()

            cycles = [f.header.cycle for f in frames]
            assert cycles == list(range(cycles[0], cycles[0] + len(cycles)))  # 0, 1, 2, … without gaps
            assert all(f.ego.x == 0.0 and f.ego.stamp == 0.0 for f in frames)
            assert {o.id for o in frames[-1].objects} == {"mushr_parked_1", "mushr_parked_2"}  # range 8 m

            # Frozen: commands without a path (the tracker's "no path" stop) do not start the world.
            for _ in range(5):
                cmd_pub.put(_command(None, 1.0))
                time.sleep(0.02)
            n = len(states)
            wait_for(lambda: len(states) > n + 20, timeout=30.0, what="states after path-less commands")
            assert all(s.stamp == 0.0 and s.x == 0.0 and s.speed == 0.0 for s in states)
            assert states[-1].vehicle.length == pytest.approx(0.44)

            # A command that follows a path starts it; accelerating commands move the car.
            t_end = time.monotonic() + 0.3
            while time.monotonic() < t_end:
                cmd_pub.put(_command(3, 2.0))
                time.sleep(0.01)
            moving = wait_for(lambda: [s for s in states if s.speed > 0.5], timeout=30.0, what="the car moving")
            assert moving[-1].stamp > 0.0 and moving[-1].x > 0.0
            stamps = [s.stamp for s in states]
            assert stamps == sorted(stamps)
            assert frames[-1].ego.stamp > 0.0 and frames[-1].header.cycle > cycles[-1]

            # No more commands: the watchdog brakes the car to a stop.
            stopped = wait_for(lambda: [s for s in states[-5:] if s.stamp > moving[-1].stamp and s.speed == 0.0],
                               timeout=30.0, what="the car braked to a stop")
            x_stop = stopped[-1].x
            wait_for(lambda: states[-1].stamp > stopped[-1].stamp + 0.5, timeout=30.0, what="time passing")
            assert states[-1].x == pytest.approx(x_stop) and states[-1].speed == 0.0

            # Malformed commands are counted; the bridge keeps publishing.
            # (one at a time: the latest-value subscription would let the second supersede the first)
            for i, payload in enumerate((os.urandom(50), b"\x81\xa6header\xc0"), start=1):
                rt.session.put(topics.command(v), payload)
                status = wait_for(lambda i=i: [d for d in query_status(rt.session, v, "vehicle_bridge")
                                           if d.rejected >= i], timeout=30.0, what=f"{i} rejected commands")[0]
            assert status.rejected_by_key[topics.command(v)] == 2 and status.errors == 0
            n = len(states)
            wait_for(lambda: len(states) > n + 10, timeout=30.0, what="states after the malformed commands")
            assert proc.poll() is None
        finally:
            _stop(proc)


def test_bad_scenario_exits_2_with_one_line(zenoh_endpoint, tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "fcp-scenario/1", "name": "x"}')
    for path in (bad, tmp_path / "missing.json"):
        proc = _bridge(zenoh_endpoint, "ego", "--scenario", str(path))
        try:
            out, err = proc.communicate(timeout=60)
        finally:
            if proc.poll() is None:
                _stop(proc)
        assert proc.returncode == 2
        assert len(err.strip().splitlines()) == 1 and str(path) in err
        assert out == ""


@pytest.mark.parametrize("flags, why", [(["--car-name", "9car"], "not a ROS name"),
                                        (["--obstacle-cars", "car2,car"], "ego car"),
                                        (["--ros", "3"], "invalid choice")])
def test_mushr_backend_rejects_bad_flags_clearly(zenoh_endpoint, flags, why):
    proc = _bridge(zenoh_endpoint, "ego", "--bridge", "mushr", "--scenario", str(SCENARIO), *flags)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 2 and why in err and out == ""


def test_scenario_end_writes_plot_report_and_announces(zenoh_endpoint, zenoh_settings, tmp_path, wait_for):
    v = zenoh_settings.namespace
    short = json.loads(SCENARIO.read_text()) | {"time_limit": 1.0}
    scenario = tmp_path / "short.json"
    scenario.write_text(json.dumps(short))
    report, plot = tmp_path / "r.json", tmp_path / "p.png"
    events: list[AdminEventMsg] = []
    with ServiceRuntime("bridge_test", zenoh_settings) as rt:
        rt.subscribe_queue(topics.events(v, "vehicle_bridge"), AdminEventMsg, events.append)
        cmd_pub = rt.publisher(topics.command(v), CommandMsg)
        rt.start()
        proc = _bridge(zenoh_endpoint, v, "--scenario", str(scenario), "--clock", "wall", "--time-scale", "5",
                       "--seed", "7", "--report", str(report), "--plot", str(plot))
        try:
            assert proc.stdout.readline().strip() == "ready vehicle_bridge b1"
            for _ in range(10):  # start it, then let the watchdog hold the car
                cmd_pub.put(_command(0, 0.5))
                time.sleep(0.01)
            line = proc.stdout.readline().strip()
            assert line == "scenario_end passed=False"  # the goal is out of reach in 1 s
            ev = wait_for(lambda: events, timeout=30.0, what="the scenario_end event")[0]
            assert ev.event == "scenario_end" and ev.detail == {"passed": "false", "report": str(report), "error": ""}
            body = json.loads(report.read_text())
            assert body["scenario"] == "mushr_track" and body["passed"] is False and body["services"] is None
            assert body["clock"] == "wall" and body["error"] is None
            assert body["seed"] == 7 and body["reached_goal"] is False and body["planner_stats"]["cycles"] == 0
            assert plot.stat().st_size > 1000
            assert proc.poll() is None  # keeps serving after the end
        finally:
            _stop(proc)
        assert proc.returncode == 0


class Stages:
    """Stand-ins for the five stages under the sim clock: each ready (its status says so); together they answer
    every frame with a scene, partition, corridor and path of its cycle, and every step with a command —
    except the stage named in `silent_at` from that frame on. The commands accelerate at 1 m/s²."""

    NAMES = ("perception_proc", "decision", "bounds", "optimizer", "tracker")

    def __init__(self, settings, silent: str | None = None, silent_at: int = 10**9, once: bool = False):
        self.rts = [ServiceRuntime(n, settings) for n in self.NAMES]
        self.silent, self.silent_at, self.once = silent, silent_at, once
        self.kept_quiet = 0  # answers not sent
        self.states: list[VehicleStateMsg] = []
        self.frames: list[ObjectListMsg] = []
        v = settings.namespace
        pp, dg, bg, po, tr = self.rts
        self.pubs = {"scene": pp.publisher(topics.frenet_obstacles(v), FrenetObstaclesMsg),
                     "partition": dg.publisher(topics.partition(v), PartitionMsg),
                     "corridor": bg.publisher(topics.corridor(v), CorridorMsg),
                     "path": po.publisher(topics.local_path(v), LocalPathMsg),
                     "command": tr.publisher(topics.command(v), CommandMsg)}
        pp.subscribe_queue(topics.objects(v), ObjectListMsg, self.on_frame, maxlen=1000)
        tr.subscribe_queue(topics.vehicle_state(v), VehicleStateMsg, self.on_state, maxlen=1000)
        for rt in self.rts:
            rt.set_stats(ready=True)
            rt.start()

    def quiet(self, stage: str, cycle: int) -> bool:
        """Whether `stage` does not answer `cycle`: from silent_at on, or (`once`) only the first time."""
        if self.silent != stage or cycle < self.silent_at or (self.once and self.kept_quiet):
            return False
        self.kept_quiet += 1
        return True

    def on_frame(self, msg: ObjectListMsg) -> None:
        self.frames.append(msg)
        c, h = msg.header.cycle, Header.after(msg.header)
        s, z = np.arange(5.0), np.zeros(5)
        out = [("perception_proc", "scene", FrenetObstaclesMsg(
                    header=h, ego=FrenetEgoMsg(s=0, d=0, phi=0, speed=1, x=0, y=0, yaw=0),
                    grid=GridMsg(s0=0.0, ds=1.0, n=5), road=RoadMsg(right=-1.0, left=1.0), static=[], dynamic=[])),
               ("decision", "partition", PartitionMsg(header=h, lower=[], upper=[], risk=[], blocked=[],
                                                      policy="cost", governor="g", epoch=1)),
               ("bounds", "corridor", CorridorMsg(header=h, s=s, d_lb=-np.ones(5), d_ub=np.ones(5),
                                                  blocked=[False] * 5, governor="g", epoch=1)),
               ("optimizer", "path", LocalPathMsg(header=h, status="optimal", s=s, d=z, phi=z, u=z[:-1], x=s, y=z,
                                                  yaw=z, kappa=z, cost=1.0, iterations=1, solve_ms=1.0,
                                                  max_slack=0.0, solver="sqp", message="", stop_s=None,
                                                  governor="g", epoch=1))]
        for stage, key, m in out:
            if not self.quiet(stage, c):
                self.pubs[key].put(m)

    def on_state(self, msg: VehicleStateMsg) -> None:
        self.states.append(msg)
        if msg.step is not None and not self.quiet("tracker", msg.step // 5):
            self.pubs["command"].put(CommandMsg(header=Header.for_cycle(0, sim_time=msg.header.sim_time), speed=1.0,
                                                accel=1.0, steer=0.0, stop=False, reason="", path_cycle=0,
                                                step=msg.step))

    def close(self) -> None:
        for rt in self.rts:
            rt.close()


def test_lockstep_steps_once_every_stage_answered_on_simulated_time(zenoh_endpoint, zenoh_settings, tmp_path,
                                                                    wait_for):
    v = zenoh_settings.namespace
    scenario = tmp_path / "short.json"
    scenario.write_text(json.dumps(json.loads(SCENARIO.read_text()) | {"time_limit": 1.0}))
    report = tmp_path / "r.json"
    stages = Stages(zenoh_settings)
    try:
        proc = _bridge(zenoh_endpoint, v, "--scenario", str(scenario), "--report", str(report))
        try:
            assert proc.stdout.readline().strip() == "ready vehicle_bridge b1"
            assert proc.stdout.readline().strip() == "scenario_end passed=False"  # 1 s: the goal is out of reach
            body = json.loads(report.read_text())
        finally:
            _stop(proc)
    finally:
        stages.close()
    steps = unique_steps(stages.states)
    assert [s.step for s in steps] == list(range(50))  # 1 s at 50 Hz, one step at a time
    assert all(s.header.sim_time == s.stamp for s in stages.states)
    assert [s.stamp for s in steps] == sorted({s.stamp for s in steps}) and steps[0].stamp == 0.0
    assert [s.frame for s in steps if s.frame is not None] == list(range(10))  # a frame every 5 steps, from 0
    frames = unique_frames(stages.frames)
    assert [f.header.cycle for f in frames] == list(range(10))  # no preview frames under the sim clock
    assert [f.header.sim_time for f in frames] == [s.stamp for s in steps if s.frame is not None]
    speeds = [s.speed for s in steps]
    assert speeds[0] == 0.0 and all(b > a for a, b in itertools.pairwise(speeds))  # every command applied
    assert body["clock"] == "sim" and body["error"] is None and body["planner_stats"]["cycles"] == 10
    assert body["planner_stats"]["fallbacks"] == 0


def unique_steps(states: list[VehicleStateMsg]) -> list[VehicleStateMsg]:
    """The lockstep's steps in the order sent, a step sent again dropped: a step waits for its answer and is
    sent again after 1 s without one (`lockstep.Resend`), which a loaded machine may take for a healthy answer."""
    out: list[VehicleStateMsg] = []
    for s in states:
        if s.step is not None and (not out or s.step != out[-1].step):
            assert not out or s.step == out[-1].step + 1, (out[-1].step, s.step)  # no step skipped, none back
            out.append(s)
    return out


def unique_frames(frames: list[ObjectListMsg]) -> list[ObjectListMsg]:
    """The perception frames in the order sent, a frame sent again with its step dropped."""
    out: list[ObjectListMsg] = []
    for f in frames:
        if not out or f.header.cycle != out[-1].header.cycle:
            out.append(f)
    return out


@pytest.mark.parametrize("stage", ["decision", "optimizer", "tracker"])
def test_a_stage_that_does_not_answer_ends_the_lockstep_drive_with_an_error_naming_it(
        zenoh_endpoint, zenoh_settings, tmp_path, stage):
    v = zenoh_settings.namespace
    report = tmp_path / "r.json"
    stages = Stages(zenoh_settings, silent=stage, silent_at=2)
    try:
        proc = _bridge(zenoh_endpoint, v, "--scenario", str(SCENARIO), "--report", str(report), "--guard", "5")
        try:
            assert proc.stdout.readline().strip() == "ready vehicle_bridge b1"
            line = proc.stdout.readline().strip()
        finally:
            _stop(proc)
    finally:
        stages.close()
    why = f"{stage} did not answer step 10 (t = 0.20 s, frame 2) within 5 s (--guard)"
    assert line == f"scenario_end passed=False error={why}"
    body = json.loads(report.read_text())
    assert body["error"] == why and body["passed"] is False and body["planner_stats"]["cycles"] == 2


def test_the_clock_pauses_between_two_cycles_and_resumes(zenoh_endpoint, zenoh_settings, tmp_path, wait_for):
    v = zenoh_settings.namespace
    stages = Stages(zenoh_settings)
    rt = stages.rts[0]
    try:
        proc = _bridge(zenoh_endpoint, v, "--scenario", str(SCENARIO), "--pause-at", "0.5")

        def clock(**params: str) -> dict:
            replies = [r.ok for r in query_admin(rt.session, topics.admin(v, "vehicle_bridge", "clock"),
                                                 parameters=params, timeout=2.0, expect=1) if r.ok is not None]
            return json.loads(replies[0].payload.to_bytes()) if replies else {}

        try:
            assert proc.stdout.readline().strip() == "ready vehicle_bridge b1"
            state = wait_for(lambda: (c := clock()) and c.get("paused") and c, timeout=30.0, what="the pause")
            assert state["clock"] == "sim" and state["t"] == pytest.approx(0.5) and state["frame"] == 5
            n = len(stages.states)
            time.sleep(0.5)
            assert len(stages.states) == n  # it stands
            assert clock(resume="", pause="1.0")["paused"] is False
            state = wait_for(lambda: (c := clock()) and c.get("paused") and c, timeout=30.0, what="the next pause")
            assert state["t"] == pytest.approx(1.0) and state["frame"] == 10
            assert [s.step for s in stages.states if s.step is not None] == list(range(50))
        finally:
            _stop(proc)
    finally:
        stages.close()


@pytest.mark.parametrize("stage", ["perception_proc", "bounds", "tracker"])
def test_a_step_whose_answer_was_lost_is_sent_again_and_the_drive_goes_on(zenoh_endpoint, zenoh_settings, tmp_path,
                                                                       stage):
    v = zenoh_settings.namespace
    scenario = tmp_path / "short.json"
    scenario.write_text(json.dumps(json.loads(SCENARIO.read_text()) | {"time_limit": 1.0}))
    report = tmp_path / "r.json"
    stages = Stages(zenoh_settings, silent=stage, silent_at=3, once=True)  # one answer of cycle 3 lost
    try:
        proc = _bridge(zenoh_endpoint, v, "--scenario", str(scenario), "--report", str(report), "--guard", "20")
        try:
            assert proc.stdout.readline().strip() == "ready vehicle_bridge b1"
            assert proc.stdout.readline().strip() == "scenario_end passed=False"
            body = json.loads(report.read_text())
        finally:
            _stop(proc)
    finally:
        stages.close()
    assert stages.kept_quiet == 1 and body["error"] is None and body["planner_stats"]["cycles"] == 10
    steps = [s.step for s in stages.states if s.step is not None]
    assert [s.step for s in unique_steps(stages.states)] == list(range(50)) and steps.count(15) >= 2  # frame 3's
    cycles = [f.header.cycle for f in stages.frames]
    assert [f.header.cycle for f in unique_frames(stages.frames)] == list(range(10)) and cycles.count(3) >= 2
