"""Static obstacles associated and smoothed across frames (Data Processor, issue 13).

Pure and clock-injected: perceived objects and the time in, the same objects out with the pose
of every static one averaged over the last frames. White perception noise σ on a parked car's
pose shrinks to ≈ σ/√n after n frames, so a marginal gap beside it stops flickering between
fitting and not. Honest about motion:
- objects at or above `static_speed_threshold` pass through unchanged (a moving obstacle is
  never smeared) and their track is dropped;
- a static track is predicted with the object's measured speed along its heading before each
  update, so a creeping object is not lagged;
- a measurement farther than `static_gate` from its track restarts the track (it moved).
Association: by id, else the nearest track of the same kind within the gate whose id is not
in the frame (the id changed). Tracks not seen for `static_forget` are dropped.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

from common.frenet import wrap_angle
from common.model import ObjectKind, PerceivedObject
from services.perception_proc.config import PerceptionConfig


@dataclass
class _Track:
    kind: ObjectKind
    x: float  # [m]
    y: float  # [m]
    yaw: float  # [rad]
    n: int  # frames averaged, capped at the window
    seen: float  # [s]


class StaticSmoother:
    """Running mean of each static object's map pose over at most `static_window` frames."""

    def __init__(self, config: PerceptionConfig):
        self.config = config
        self.tracks: dict[str, _Track] = {}

    def smooth(self, objects: Sequence[PerceivedObject], now: float) -> list[PerceivedObject]:
        """The frame at time `now` [s] with every static object's x, y, yaw replaced by its track's."""
        cfg = self.config
        if cfg.static_window <= 1:
            return list(objects)
        current = {o.id for o in objects}
        free = {oid: t for oid, t in self.tracks.items() if oid not in current}
        out = []
        for o in objects:
            if o.speed >= cfg.static_speed_threshold:
                self.tracks.pop(o.id, None)
                out.append(o)
                continue
            track = self.tracks.pop(o.id, None)
            if track is None:
                track = self._adopt(o, free)
            out.append(self._update(o, track, now))
        for oid, t in free.items():
            if oid in self.tracks and now - t.seen > cfg.static_forget:
                del self.tracks[oid]
        return out

    def _adopt(self, o: PerceivedObject, free: dict[str, _Track]) -> _Track | None:
        """The nearest track of a vanished id within the gate, removed from `free`."""
        near = [(math.hypot(t.x - o.x, t.y - o.y), oid) for oid, t in free.items() if t.kind == o.kind]
        if not near:
            return None
        dist, oid = min(near)
        if dist > self.config.static_gate:
            return None
        del free[oid]
        return self.tracks.pop(oid)

    def _update(self, o: PerceivedObject, track: _Track | None, now: float) -> PerceivedObject:
        if track is not None:
            dt = max(now - track.seen, 0.0)
            # the measured speed is below the static threshold but not necessarily zero
            track.x += o.speed * math.cos(track.yaw) * dt
            track.y += o.speed * math.sin(track.yaw) * dt
            if math.hypot(o.x - track.x, o.y - track.y) > self.config.static_gate:
                track = None
        if track is None:
            track = _Track(kind=o.kind, x=o.x, y=o.y, yaw=o.yaw, n=1, seen=now)
        else:
            track.n = min(track.n + 1, self.config.static_window)
            a = 1.0 / track.n
            track.x += a * (o.x - track.x)
            track.y += a * (o.y - track.y)
            track.yaw = float(wrap_angle(track.yaw + a * float(wrap_angle(o.yaw - track.yaw))))
            track.seen = now
        self.tracks[o.id] = track
        return replace(o, x=track.x, y=track.y, yaw=track.yaw)
