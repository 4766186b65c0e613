"""services/vehicle_bridge/lockstep.py: what a lockstep step waits for, the pause, the pacing (pure)."""

from __future__ import annotations

import numpy as np
import pytest

from common.messages import (
    CommandMsg,
    CorridorMsg,
    FrenetEgoMsg,
    FrenetObstaclesMsg,
    GridMsg,
    Header,
    LocalPathMsg,
    PartitionMsg,
    RoadMsg,
)
from common.model import PathStatus
from services.vehicle_bridge.lockstep import Gate, Pacing, StepWait


def _h(cycle: int) -> Header:
    return Header.for_cycle(cycle, sim_time=0.1 * cycle)


def scene(cycle: int) -> FrenetObstaclesMsg:
    return FrenetObstaclesMsg(header=_h(cycle), ego=FrenetEgoMsg(s=0, d=0, phi=0, speed=1, x=0, y=0, yaw=0),
                              grid=GridMsg(s0=0.0, ds=1.0, n=5), road=RoadMsg(right=-1.0, left=1.0), static=[],
                              dynamic=[])


def partition(cycle: int, governor: str = "g", epoch: int = 1) -> PartitionMsg:
    return PartitionMsg(header=_h(cycle), lower=["a"], upper=[], risk=[], blocked=[], policy="cost",
                        governor=governor, epoch=epoch)


def corridor(cycle: int, governor: str = "g", epoch: int = 1, partition_cycle: int | None = None) -> CorridorMsg:
    s = np.arange(5.0)
    return CorridorMsg(header=_h(cycle), s=s, d_lb=-np.ones(5), d_ub=np.ones(5), blocked=[False] * 5,
                       governor=governor, epoch=epoch, partition_cycle=partition_cycle)


def path(cycle: int) -> LocalPathMsg:
    z = np.zeros(5)
    return LocalPathMsg(header=_h(cycle), status="optimal", s=np.arange(5.0), d=z, phi=z, u=z[:-1], x=z, y=z, yaw=z,
                        kappa=z, cost=1.0, iterations=3, solve_ms=1.0, max_slack=0.0, solver="sqp", message="",
                        stop_s=None, governor="g", epoch=1)


def command(step: int | None) -> CommandMsg:
    return CommandMsg(header=_h(0), speed=1.0, accel=0.5, steer=0.0, stop=False, reason="", path_cycle=0, step=step)


def test_a_step_without_a_frame_waits_for_its_command_only():
    wait = StepWait(step=7, t=0.14, frame=None)
    assert wait.missing() == "tracker"
    assert not wait.offer(scene(3)) and not wait.offer(command(6)) and not wait.offer(command(None))
    assert wait.offer(command(7)) and wait.missing() is None


def test_a_frame_step_names_the_first_stage_still_missing_in_pipeline_order():
    wait = StepWait(step=10, t=0.2, frame=2)
    assert wait.offer(command(10)) and wait.missing() == "perception_proc"  # the command alone is not enough
    assert not wait.offer(scene(1)) and wait.offer(scene(2))
    assert wait.missing() == "decision"
    assert wait.offer(partition(2, "other", 2))  # a governor bounds does not follow (yet)
    assert wait.missing() == "bounds"
    assert wait.offer(corridor(2))
    assert wait.missing() == "decision"  # the corridor's own governor's partition is not in
    assert wait.offer(partition(2))
    assert wait.missing() == "optimizer"
    assert not wait.offer(path(3)) and wait.offer(path(2))
    assert wait.missing() is None
    planned = wait.planned(12.5)
    assert planned.status is PathStatus.OPTIMAL and planned.partition.lower == ("a",) and planned.plan_ms == 12.5
    assert np.array_equal(planned.path.s, np.arange(5.0))


def test_a_held_or_closed_corridor_counts_no_partition():
    held = StepWait(step=0, t=0.0, frame=4)
    for msg in (scene(4), corridor(4, partition_cycle=3), path(4), command(0)):
        held.offer(msg)
    assert held.missing() is None and held.partition() is None
    closed = StepWait(step=0, t=0.0, frame=4)
    for msg in (scene(4), corridor(4, governor=""), path(4), command(0)):
        closed.offer(msg)
    assert closed.missing() is None and closed.planned(1.0).partition is None


def test_the_gate_pauses_at_the_first_frame_step_at_or_after_its_time_until_resumed():
    gate = Gate(pause_at=1.0)
    assert not gate.reached(0.98, frame_due=True)
    assert not gate.reached(1.0, frame_due=False)  # not between two cycles
    assert gate.reached(1.02 - 1e-12, frame_due=True) and gate.paused_at == pytest.approx(1.02)
    assert gate.reached(1.02, frame_due=True)  # stays paused
    gate.resume(pause_at=2.0)
    assert not gate.reached(1.02, frame_due=True) and gate.pause_at == 2.0
    with pytest.raises(ValueError, match="not paused"):
        gate.resume()
    with pytest.raises(ValueError, match="finite"):
        gate.pause(float("nan"))


def test_pacing_holds_the_simulated_time_to_the_scale_and_never_bursts_to_catch_up():
    assert Pacing(None).delay(5.0, 0.0) == 0.0  # as fast as the stages answer
    pace = Pacing(2.0)
    assert pace.delay(0.0, 100.0) == 0.0
    assert pace.delay(1.0, 100.1) == pytest.approx(0.4)  # 1 s simulated is due 0.5 s of wall time in
    assert pace.delay(2.0, 103.0) == 0.0  # 2 s late: re-based here
    assert pace.delay(2.2, 103.0) == pytest.approx(0.1)
    pace.rebase()
    assert pace.delay(9.0, 200.0) == 0.0
