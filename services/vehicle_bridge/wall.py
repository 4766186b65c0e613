"""The drive behind a bridge on the wall clock (`--clock wall`): `Drive` stepped by `RealTimeWorld`'s ticks.

Until `start` (the first command that follows a path, or the start timeout) the world stays at t = 0 and each
frame-due tick sends a preview frame (noise of its own stream) so the pipeline warms up; from then on a tick is
one step of the drive with the newest command (none new: the last is held, until the car's watchdog brakes).
Paths come back whenever the pipeline is done: each new cycle is `Drive.planned` with its perception → path
latency. Pure of transport: times are passed in.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field

from common.model import Corridor, EgoState, FrenetScene, Partition, Path, PathStatus
from simulation.drive import Drive, Frame, Planned
from simulation.world import ActuatorCommand


@dataclass(frozen=True)
class Tick:
    """What one tick made due: the ego state to publish (with the goal's pace), a perception frame, the end."""

    state: EgoState
    pace: float | None
    frame: Frame | None
    finished: bool  # the drive ended on this tick


@dataclass
class Seen:
    """The planner's newest corridor, scene and path, for the figure."""

    corridor: Corridor | None = None
    scene: FrenetScene | None = None
    path: Path | None = None


@dataclass
class WallRun:
    """A `Drive` on real-time ticks (`services.vehicle_bridge.cycle.SteppedRun`)."""

    drive: Drive
    seen: Seen = field(default_factory=Seen)

    def __post_init__(self) -> None:
        self.dt = self.drive.dt
        self.steps = 0  # ticks so far, frozen or not
        self.started = False
        self._command: ActuatorCommand | None = None
        self._published_ns: OrderedDict[int, int] = OrderedDict()  # frame id → ObjectList publish time [ns]
        self._planned: set[int] = set()

    def start(self) -> None:
        """Unfreeze the world."""
        self.started = True

    def apply(self, command: ActuatorCommand) -> None:
        """The newest command; applied at the next tick."""
        self._command = command

    def tick(self) -> Tick:
        """One tick of dt [s]: frozen (a preview frame when one is due), a step of the drive, or after its end
        the car held braked."""
        drive = self.drive
        self.steps += 1
        if not self.started:
            frame = drive.preview() if (self.steps - 1) % drive.steps_per_frame == 0 else None
            return Tick(drive.world.ego_state(), None, frame, finished=False)
        if drive.finished:
            drive.advance(None)
            return Tick(drive.world.ego_state(), None, None, finished=False)
        step = drive.observe()
        command, self._command = self._command, None
        drive.advance(command)
        return Tick(step.ego, step.pace, step.frame, finished=drive.finished)

    def published(self, frame: int, stamp_ns: int) -> None:
        """ObjectList `frame` went out at stamp_ns (wall clock [ns])."""
        self._published_ns[frame] = stamp_ns
        while len(self._published_ns) > 256:
            self._published_ns.popitem(last=False)

    def observe_path(self, cycle: int, status: PathStatus, path: Path, partition: Partition | None,
                     received_ns: int) -> float | None:
        """A LocalPath of `cycle` arrived at received_ns (wall clock [ns]): planned (once per cycle, while the
        drive runs); returns its latency from the frame [ms], None for a cycle seen before or not sent here."""
        self.seen.path = path
        sent = self._published_ns.get(cycle)
        if cycle in self._planned or sent is None or self.drive.finished or self.seen.corridor is None \
                or self.seen.scene is None:
            return None
        self._planned.add(cycle)
        ms = max(received_ns - sent, 0) / 1e6
        self.drive.planned(Planned(status, partition, self.seen.corridor, path, self.seen.scene, ms))
        return ms
