"""Issue 5 acceptance with real processes: live governor swaps during a distributed run, and a dead governor.

Both keep a per-cycle log (bench/swap.py's SwapLog): a run observer's feeds of the ObjectList, scene, Partition,
Corridor, LocalPath, VehicleState and AdminEvent keys (what the MCAP recorder stores of them).
"""

import json
import os
import signal
import socket
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

from bench.swap import SWAP_ORDER, SwapLog, drive_with_swaps
from common.messages import CorridorMsg, LocalPathMsg, PartitionMsg, VehicleStateMsg
from common.transport import query_status
from launch.supervisor import PIPELINE, ServiceSpec, Supervisor
from remote.sim_clock import clock_state, wait_paused
from remote.swap import governor_states

pytestmark = pytest.mark.integration

ROOT = Path(__file__).parents[2]
SWAPS = 20 if os.environ.get("FCP_SLOW") == "1" else 2  # process hand-overs, each followed by a policy switch (2: every policy met)


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def scenario_20hz(tmp_path: Path, time_limit: float) -> Path:
    """paper_comparative with perception at 20 Hz."""
    d = json.loads((ROOT / "scenarios" / "paper_comparative.json").read_text())
    d["perception"]["rate_hz"] = 20.0
    d["time_limit"] = time_limit
    path = tmp_path / "paper_comparative_20hz.json"
    path.write_text(json.dumps(d))
    return path


def wait(pred, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = pred()
        if value:
            return value
        time.sleep(0.02)
    pytest.fail(f"timed out after {timeout} s waiting for {what}")


@pytest.mark.timeout(900)
def test_live_swaps_under_the_sim_clock_take_effect_at_their_cycle_and_miss_none(tmp_path):
    """SWAPS hand-overs and SWAPS policy switches alternating (20 + 20 with FCP_SLOW=1) during `fcp run`: the
    drive of `fcp bench swap` (bench/swap.py), whose checks these are. Under the sim clock each swap is made
    with the clock paused before a frame, so it takes effect exactly there: swap i at SIM_FIRST_S + i·EVERY s."""
    every = 0.5
    drive = drive_with_swaps(2 * SWAPS, tmp_path, every=every)
    assert drive.error is None, f"{drive.error}\n{drive.run_output[-3000:]}"
    assert len(drive.hand_overs) == len(drive.switches) == SWAPS
    for i, out in enumerate(drive.hand_overs):
        assert out["old_stopped"] == "shutdown" and out["new"]["epoch"] == i + 2
        assert out["new"]["supervised"]  # started by the run's supervisor, ends with the run
    for i, out in enumerate(drive.switches):
        assert (out["old"], out["new"]) == (SWAP_ORDER[i % 3], SWAP_ORDER[(i + 1) % 3])
    assert drive.run_rc == 0, drive.run_output
    assert drive.left == [], "processes of the run outlived it"  # the replacement governors included
    assert drive.during_run, "the swaps did not all happen during the run"
    r = drive.report
    assert r["passed"] and not r["collision"] and r["run_id"] == drive.run_id and r["clock"] == "sim"
    # the governors' final counters, summed: each one's last Diagnostics, sent as it closed
    gov = r["services"]["decision"]
    assert gov["instances"] == SWAPS + 1 and gov["final"]
    assert gov["published"] >= len({(p.governor, p.header.cycle) for p in drive.log.get(PartitionMsg)})

    check = drive.check
    assert len(check.scenes) > 100
    # every scene gets exactly one corridor, of one governor's partition, and a path that follows it
    assert not check.without_corridor and not check.without_path and not check.closed
    assert not check.violations, check.violations[:20]
    # each swap lands on the frame it was paused before: swap i at the first frame at t ≥ SIM_FIRST_S + i·every
    at = [s["from_cycle"] for s in drive.swaps]
    assert at == sorted(set(at)) and all(isinstance(a, int) for a in at), at
    for c, corridor in check.corridors.items():
        assert corridor.epoch == 1 + sum(c >= a for a in at[0::2]), (c, corridor.epoch)
    used = {m.header.cycle: m.policy for m in drive.log.get(PartitionMsg)
            if (m.governor, m.epoch) == (check.corridors[m.header.cycle].governor,
                                         check.corridors[m.header.cycle].epoch)
            if m.header.cycle in check.corridors}
    policy = ["cost"]  # the first governor's; a hand-over starts SWAP_ORDER[pair % 3], the switch after it the next
    for i in range(2 * SWAPS):
        policy.append(SWAP_ORDER[(i // 2) % 3] if i % 2 == 0 else SWAP_ORDER[(i // 2 + 1) % 3])
    for c, p in used.items():
        assert p == policy[sum(c >= a for a in at)], (c, p)
    assert check.epochs_in_order and len({g for g, _, _ in check.governors}) == SWAPS + 1
    assert {p for _, _, p in check.governors} == set(SWAP_ORDER)
    # every swap is an admin event; the old governors stepped down and exited
    log = drive.log
    assert len(log.events("policy", "decision")) == SWAPS
    assert len(log.events("take_over", "decision")) == SWAPS + 1
    assert len(log.events("handed_over", "decision")) == SWAPS
    assert len(log.events("shutdown", "decision")) == SWAPS


def test_dead_governor_closes_the_corridor_and_a_new_one_resumes_the_drive(tmp_path):
    endpoint, ns = f"tcp/127.0.0.1:{free_port()}", f"kg{uuid.uuid4().hex[:8]}"
    scenario = scenario_20hz(tmp_path, time_limit=180.0)  # the stop, the detection and a new governor's start
    report = tmp_path / "report.json"
    timeout = 1.0
    specs = [ServiceSpec(n) for n in PIPELINE]
    for s in specs:
        if s.name == "bounds":
            s.args = ["--governor-timeout", str(timeout)]
        if s.name == "vehicle_bridge":  # a governor's silence, bounds' timeout: the real-time fault path
            s.args = ["--scenario", str(scenario), "--report", str(report), "--clock", "wall"]
    gov = None
    with Supervisor(specs, endpoint=endpoint, namespace=ns, log_dir=tmp_path / "logs", restart=False) as sup:
        log = SwapLog(sup.session, ns, sup.run_id)
        try:
            assert sup.wait_alive(timeout=90.0)
            wait(lambda: any(m.stamp > 3.0 for m in log.get(VehicleStateMsg)), 90.0, "the car drives for 3 s")
            os.kill(sup.pids()["decision"], signal.SIGKILL)
            killed = time.time_ns()
            closed = wait(lambda: [c for c in log.get(CorridorMsg) if c.governor == ""], 30.0, "a closed corridor")[0]
            last_partition = max(m.header.stamp_ns for m in log.get(PartitionMsg))
            assert last_partition < killed
            held = [c for c in log.get(CorridorMsg) if c.partition_cycle is not None]
            assert held, "bounds did not hold the last partition"
            assert all(c.header.cycle < closed.header.cycle for c in held)  # held, then closed
            assert closed.header.stamp_ns - last_partition > timeout * 1e9 and all(closed.blocked)
            notes = wait(lambda: [d.notes for d in query_status(sup.session, ns, "bounds")
                                  if d.notes and "corridor closed" in d.notes[0]], 10.0, "bounds notes")
            assert notes
            # the optimizer plans a stop at the first knot; the tracker stops the car
            stop = wait(lambda: [p for p in log.get(LocalPathMsg) if p.header.cycle >= closed.header.cycle
                                 and p.stop_s is not None and p.governor == ""], 10.0, "a stop path")[0]
            [own] = [c for c in log.get(CorridorMsg) if c.header.cycle == stop.header.cycle]
            assert stop.stop_s == own.s[0]
            stopped_after = wait(lambda: [m for m in log.get(VehicleStateMsg) if m.header.stamp_ns > killed
                                          and abs(m.speed) < 0.05], 30.0, "the car stops")[0]
            assert not report.exists()

            # a governor started later for this run (its run id) resumes the drive
            with open(tmp_path / "gov.log", "wb") as out:
                gov = subprocess.Popen([sys.executable, "-m", "services.decision", "--connect", endpoint,
                                        "--namespace", ns, "--instance", "dg-late", "--run-id", sup.run_id], cwd=ROOT,
                                       stdout=out, stderr=subprocess.STDOUT)
            wait(lambda: [c for c in log.get(CorridorMsg) if c.governor == "dg-late"], 60.0, "corridors of dg-late")
            wait(lambda: any(m.speed > 2.0 and m.header.stamp_ns > stopped_after.header.stamp_ns
                             for m in log.get(VehicleStateMsg)), 60.0, "the car drives again")
            wait(lambda: log.events("scenario_end", "vehicle_bridge"), 120.0, "the scenario's end")
            wait(report.exists, 30.0, "the report")  # written atomically
            r = json.loads(report.read_text())
            assert r["passed"] and not r["collision"], r
            # it took the sides of the closed corridor, the bounds of the partition bounds held last
            took = [line for line in (tmp_path / "gov.log").read_text().splitlines() if "holding the sides of" in line]
            assert took and "the corridor bounds closed" in took[0] and "parked_2 lower" in took[0], took
            partitions = [m for m in log.get(PartitionMsg) if m.governor == "dg-late"]
            assert partitions and partitions[0].epoch >= 2  # above the epoch the corridors carried
        finally:
            log.close()
            if gov is not None:
                gov.terminate()
                gov.wait(timeout=10)


def test_a_governor_killed_as_the_car_passes_a_parked_car_comes_back_holding_its_side(tmp_path):
    """The governor SIGKILLed as the car passes parked_1 on its left, parked_2 8 m ahead (s 30.5–35.5, d −1), the
    sim clock paused there (t = 4.1 s, x ≈ 24 m): the supervisor restarts it. Deciding parked_2 afresh from 2 m
    short of it, neither gap was drivable (the S-manoeuvre bound), so it was BLOCKED and the car, stopped that
    close, never started again (a `fcp chaos` run on a loaded machine). The new governor takes the sides of the
    newest corridor bounds built (asked for at its join, SideKeeper.adopt) and the drive reaches its goal.
    (Whether a fresh decision would have blocked depends on the car's speed and place at the restart;
    tests/services/decision/test_cycle.py pins that case. A governor started after bounds closed the corridor:
    test_dead_governor_closes_the_corridor_and_a_new_one_resumes_the_drive.)"""
    endpoint, ns = f"tcp/127.0.0.1:{free_port()}", f"kp{uuid.uuid4().hex[:8]}"
    scenario = scenario_20hz(tmp_path, time_limit=60.0)
    report = tmp_path / "report.json"
    specs = [ServiceSpec(n) for n in PIPELINE]
    for s in specs:
        if s.name == "vehicle_bridge":
            s.args = ["--scenario", str(scenario), "--report", str(report), "--pause-at", "4.1"]
    with Supervisor(specs, endpoint=endpoint, namespace=ns, log_dir=tmp_path / "logs", restart=True) as sup:
        log = SwapLog(sup.session, ns, sup.run_id)
        try:
            assert sup.wait_alive(timeout=90.0)
            paused = wait_paused(sup.session, ns, sup.run_id, timeout=120.0)
            assert paused is not None
            x = max(m.x for m in log.get(VehicleStateMsg))
            assert 22.0 < x < 26.0, x  # beside parked_1
            killed = sup.pids()["decision"]
            os.kill(killed, signal.SIGKILL)
            # it governs (its vehicle params come with the next state, once the clock runs)
            wait(lambda: [g for g in governor_states(sup.session, ns, run_id=sup.run_id)[0]
                          if g["pid"] != killed and g["role"] == "active"], 60.0, "the restarted governor governing")
            clock_state(sup.session, ns, sup.run_id, resume="")
            wait(report.exists, 300.0, "the report")  # written atomically at the scenario's end
            r = json.loads(report.read_text())
            assert r["passed"] and r["reached_goal"] and not r["collision"] and r["error"] is None, r
            assert len({p.governor for p in log.get(PartitionMsg)}) == 2  # the killed governor and its restart
            held = [line for line in (tmp_path / "logs" / "decision.log").read_text().splitlines()
                    if "holding the sides of" in line]
            assert held and "parked_2 lower" in held[0], held  # passed on its left, as the old governor had it
        finally:
            log.close()
