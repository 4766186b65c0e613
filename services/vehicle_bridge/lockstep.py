"""The sim clock's lockstep rules (pure: messages in, no transport, times passed in).

A lockstep bridge moves the world one control step on only when that step's command has come, and at a
step that takes a perception frame only once every message of the frame's cycle is in — scene, partition,
corridor, path: the cycle completes before the next step, as in process. `StepWait` holds what one step
waits for and names the stage that keeps it waiting; `Gate` is the pause a swap holds the clock at;
`Pacing` keeps the simulated time at most `scale` × the wall clock's (none: as fast as the stages answer);
`Resend` says when a step that still waits is sent again: every stage answers a repeated input of the cycle it
handled last with the output it sent for it (no state changes), so a message lost on the way — a restarted
stage, a router that came back — costs time, not the drive.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from common.messages import CommandMsg, CorridorMsg, FrenetObstaclesMsg, LocalPathMsg, PartitionMsg
from common.model import PathStatus
from simulation.drive import Planned

STAGES = ("perception_proc", "decision", "bounds", "optimizer", "tracker")
"""The stages a lockstep drive waits for, in a frame's order through the pipeline."""

StepMsg = FrenetObstaclesMsg | PartitionMsg | CorridorMsg | LocalPathMsg | CommandMsg
"""What a step waits for: a frame's messages through the pipeline and the step's command."""


@dataclass
class StepWait:
    """One control step `step` at simulated time `t` [s]: its command, and when it took perception frame
    `frame` every message of that cycle."""

    step: int
    t: float
    frame: int | None
    scene: FrenetObstaclesMsg | None = None
    partitions: dict[tuple[str, int], PartitionMsg] = field(default_factory=dict)  # by (governor, epoch)
    corridor: CorridorMsg | None = None
    path: LocalPathMsg | None = None
    command: CommandMsg | None = None

    def offer(self, msg: StepMsg) -> bool:
        """Keep `msg` when it belongs to this step (True); another step's or cycle's is not for it."""
        if isinstance(msg, CommandMsg):
            if msg.step != self.step:
                return False
            self.command = msg
            return True
        if self.frame is None or msg.header.cycle != self.frame:
            return False
        if isinstance(msg, FrenetObstaclesMsg):
            self.scene = msg
        elif isinstance(msg, PartitionMsg):
            self.partitions[(msg.governor, msg.epoch)] = msg
        elif isinstance(msg, CorridorMsg):
            self.corridor = msg
        else:
            self.path = msg
        return True

    def partition(self) -> PartitionMsg | None:
        """The partition the cycle's corridor was built from (None for a closed or held corridor)."""
        c = self.corridor
        if c is None or not c.governor or c.partition_cycle is not None:
            return None
        return self.partitions.get((c.governor, c.epoch))

    def missing(self) -> str | None:
        """The stage whose message this step still waits for, first in the pipeline's order; None: complete."""
        if self.frame is not None:
            if self.scene is None:
                return "perception_proc"
            if self.corridor is None:
                return "bounds" if self.partitions else "decision"
            c = self.corridor
            if c.governor and c.partition_cycle is None and (c.governor, c.epoch) not in self.partitions:
                return "decision"
            if self.path is None:
                return "optimizer"
        return "tracker" if self.command is None else None

    def planned(self, plan_ms: float) -> Planned:
        """The cycle for `Drive.planned` (a complete frame step's); `plan_ms` its perception → path latency."""
        assert self.scene is not None and self.corridor is not None and self.path is not None
        partition = self.partition()
        return Planned(PathStatus(self.path.status), None if partition is None else partition.to_partition(),
                       self.corridor.to_corridor(), self.path.to_path(), self.scene.to_scene(), plan_ms)


class Gate:
    """Where the simulated clock pauses: at the first frame step at or after `pause_at` [s] (a swap done there
    is done between two cycles, so the same in every run), until resumed."""

    def __init__(self, pause_at: float | None = None):
        self.pause_at = pause_at
        self.paused_at: float | None = None  # [s] the clock stands at; None while it runs

    def pause(self, at: float) -> None:
        """Pause at the first frame step at or after `at` [s] of simulated time (0: the next one)."""
        if not math.isfinite(at) or at < 0:
            raise ValueError(f"pause time must be a finite number ≥ 0 [s], got {at}")
        self.pause_at = at

    def reached(self, t: float, frame_due: bool) -> bool:
        """Whether the step at `t` [s] waits here (and if so the gate is paused)."""
        if self.paused_at is None and self.pause_at is not None and frame_due and t >= self.pause_at - 1e-9:
            self.paused_at, self.pause_at = t, None
        return self.paused_at is not None

    def resume(self, pause_at: float | None = None) -> None:
        """Run on, pausing next at `pause_at` [s] when given."""
        if self.paused_at is None:
            raise ValueError("the clock is not paused")
        self.paused_at = None
        if pause_at is not None:
            self.pause(pause_at)


class Pacing:
    """At most `scale` simulated seconds per wall second (None: as fast as the stages answer); a pause or a
    slow step re-bases, so the clock never runs ahead to catch up."""

    def __init__(self, scale: float | None):
        self.scale = scale
        self.base: tuple[float, float] | None = None  # (wall [s], simulated [s])

    def delay(self, t: float, now: float) -> float:
        """[s] of wall time to wait before the step at simulated time `t` [s], at wall time `now` [s]."""
        if self.scale is None:
            return 0.0
        if self.base is None:
            self.base = (now, t)
        due = self.base[0] + (t - self.base[1]) / self.scale
        if due < now:  # behind: from here on, not a burst to catch up
            self.base = (now, t)
            return 0.0
        return due - now

    def rebase(self) -> None:
        self.base = None


class Resend:
    """When a waiting step is sent again: `first` [s] after it went out, then at doubling intervals up to `most`."""

    def __init__(self, start: float, first: float = 1.0, most: float = 8.0):
        self.interval, self.most = first, most
        self.at = start + first  # [s] wall time of the next send
        self.count = 0

    def due(self, now: float) -> bool:
        """Whether to send again at `now` [s] (if so, the next time is set)."""
        if now < self.at:
            return False
        self.count += 1
        self.interval = min(2.0 * self.interval, self.most)
        self.at = now + self.interval
        return True
