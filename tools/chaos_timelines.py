"""What `fcp chaos` watches of its run (wall clock, ns): the timelines of paths, perception frames, commands,
vehicle states and liveliness changes, through a `RunObserver` of the run on a Zenoh session of its own."""

from __future__ import annotations

import threading
from collections.abc import Sequence
from dataclasses import dataclass, field

import zenoh

from common import topics
from common.codec import ENCODING
from common.messages import CommandMsg, DiagnosticsMsg, LocalPathMsg, ObjectListMsg, VehicleStateMsg
from common.transport import AliveChange, DiagnosticsWatch, RunObserver, ZenohSettings, query_json

AliveEvent = AliveChange
"""A liveliness token of a service instance appeared (`up`) or went."""


@dataclass(frozen=True)
class CommandEvent:
    t_ns: int
    stop: bool
    reason: str
    path_cycle: int | None


@dataclass(frozen=True)
class StateEvent:
    t_ns: int
    speed: float
    accel: float
    x: float = 0.0  # [m]
    y: float = 0.0  # [m]
    stamp: float = 0.0  # the bridge's world time [s]


@dataclass
class Timelines:
    """What the observer saw, by arrival time (time.time_ns())."""

    paths: list[tuple[int, int]] = field(default_factory=list)  # (t_ns, cycle)
    frames: list[tuple[int, int]] = field(default_factory=list)
    commands: list[CommandEvent] = field(default_factory=list)
    states: list[StateEvent] = field(default_factory=list)
    alive: list[AliveChange] = field(default_factory=list)
    max_decel: float | None = None


class Observer:
    """The run's paths, frames, commands, states, liveliness and diagnostics, watched from a session of its own
    (`settings` name the run: another run's messages on the same router are not taken). The feeds park what
    arrives; each query first takes what arrived since into the timelines."""

    def __init__(self, settings: ZenohSettings):
        self.settings = settings
        self.v = v = settings.namespace
        self.run = RunObserver.open(settings)
        self.session = self.run.session
        self.lock = threading.Lock()
        self.tl = Timelines()
        try:
            self._paths = self.run.feed(topics.local_path(v), LocalPathMsg)
            self._frames = self.run.feed(topics.objects(v), ObjectListMsg)
            self._commands = self.run.feed(topics.command(v), CommandMsg)
            self._states = self.run.feed(topics.vehicle_state(v), VehicleStateMsg)
            self.diagnostics = DiagnosticsWatch(self.run, v)
            self._alive = self.run.alive(v)
        except BaseException:
            self.run.close()
            raise

    def _take(self) -> None:
        """Under `lock`: what arrived since the last query, onto the timelines."""
        tl = self.tl
        tl.paths += [(o.arrival_ns, o.message.header.cycle) for o in self._paths.take()]
        tl.frames += [(o.arrival_ns, o.message.header.cycle) for o in self._frames.take()]
        tl.commands += [CommandEvent(o.arrival_ns, o.message.stop, o.message.reason, o.message.path_cycle)
                        for o in self._commands.take()]
        for o in self._states.take():
            m = o.message
            tl.max_decel = m.vehicle.max_decel
            tl.states.append(StateEvent(o.arrival_ns, m.speed, m.accel, m.x, m.y, m.stamp))
        tl.alive += self._alive.take()

    # -- queries -------------------------------------------------------------------------
    def snapshot(self) -> Timelines:
        with self.lock:
            self._take()
            tl = self.tl
            return Timelines(list(tl.paths), list(tl.frames), list(tl.commands), list(tl.states), list(tl.alive),
                             tl.max_decel)

    def up_since(self, service: str, t_ns: int, not_instance: str | None = None) -> AliveEvent | None:
        """The first liveliness token of `service` declared after `t_ns` (by another instance)."""
        with self.lock:
            self._take()
            for a in self.tl.alive:
                if a.up and a.service == service and a.t_ns >= t_ns and a.instance != not_instance:
                    return a
        return None

    def instance_of(self, service: str) -> str | None:
        """The instance of `service` whose token is up now."""
        live: dict[str, bool] = {}
        with self.lock:
            self._take()
            for a in self.tl.alive:
                if a.service == service:
                    live[a.instance] = a.up
        up = [i for i, u in live.items() if u]
        return up[-1] if up else None

    def rejected(self) -> dict[str, int]:
        """Rejected payloads per service, summed over its instances' newest diagnostics."""
        out: dict[str, int] = {}
        for (svc, _), d in self.diagnostics.latest().items():
            out[svc] = out.get(svc, 0) + d.rejected
        return out

    def closing(self, names: Sequence[str], timeout: float) -> dict[str, DiagnosticsMsg]:
        """The final (state "closing") diagnostics of the newest instance of each of `names`."""
        return {name: ds[-1] for name, ds in self.diagnostics.closed(names, timeout).items()}

    def put_raw(self, key: str, payload: bytes) -> None:
        self.session.put(key, payload, encoding=zenoh.Encoding(ENCODING))

    def recorded_total(self, timeout: float = 0.5) -> int | None:
        """Messages the live recorder has recorded (its admin `recorded`), None without an answer."""
        key = topics.admin(self.v, "recorder", "recorded")
        for reply in query_json(self.session, key, run_id=self.run.run_id, timeout=timeout):
            try:
                return sum(reply["recorded"].values())
            except (KeyError, TypeError, AttributeError):
                continue
        return None

    def close(self) -> None:
        self.run.close()
