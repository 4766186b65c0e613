"""What the Data Processor keeps across frames: static obstacles associated and smoothed (issue 13),
moving vehicles' lateral speeds measured (`LateralRates`), both around `process` (`FrameMemory`).

Pure and clock-injected. `StaticSmoother`: perceived objects and the time in, the same objects out with the pose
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
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from common.frenet import ReferencePath, wrap_angle
from common.model import EgoState, FrenetScene, ObjectKind, PerceivedObject, RoadLimits
from services.perception_proc.config import PerceptionConfig
from services.perception_proc.core import process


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


class LateralRates:
    """Each moving vehicle's lateral speed ḋ [m/s] on the reference path, measured over frames.

    One frame's heading is no measure of ḋ: its noise σ_θ reads as v·σ_θ (1.25 m/s for 0.05 rad at
    25 m/s). ḋ is the least-squares slope of the vehicle's d over its most recent k frames instead, k as
    small as the position noise allows, since the slope lags the present by half their span:
    - k frames Δt apart give σ_ḋ = σ / (Δt·√(k(k²−1)/12)) for position noise σ (0.11 m/s for 0.1 m over
      10 frames at 10 Hz);
    - σ is estimated from the second differences of d over the last 2·`lateral_window` (white noise
      gives them variance 6σ²; a lane change's own curvature adds only a·Δt², 0.015 m at 1.5 m/s²);
    - k is the least (at least 3, at most the frames of the last `lateral_window`) with
      σ_ḋ ≤ lateral_speed_threshold / 6: 3 with clean positions (CommonRoad's recorded traffic), the
      whole window at σ = 0.1 m;
    - a slope within 4·σ_ḋ of 0 is reported as 0 (σ = 0.3 m gives σ_ḋ ≈ 0.29 m/s over the window).
    A vehicle seen over less than the window has no rate yet. Pedestrians and static objects have none:
    their motion comes from heading and speed.
    """

    def __init__(self, config: PerceptionConfig):
        self.config = config
        self.history: dict[str, deque[tuple[float, float]]] = {}

    def update(self, objects: Sequence[PerceivedObject], ref: ReferencePath, now: float) -> dict[str, float]:
        """Add the frame at time `now` [s]; the rates of the vehicles it holds, by id [m/s]."""
        cfg = self.config
        movers = [o for o in objects if o.kind != ObjectKind.PEDESTRIAN and o.speed >= cfg.static_speed_threshold]
        oldest = now - 2.0 * cfg.lateral_window - 1e-9
        self.history = {oid: h for oid, h in self.history.items() if h[-1][0] >= oldest}
        if not movers:
            return {}
        _, d = ref.to_frenet(np.array([(o.x, o.y) for o in movers], dtype=float))
        rates = {}
        for o, d_now in zip(movers, d.tolist(), strict=True):
            h = self.history.setdefault(o.id, deque())
            if not h or h[-1][0] < now:  # a frame repeated or out of order is not added twice
                h.append((now, d_now))
            while h[0][0] < oldest:
                h.popleft()
            if h[-1][0] - h[0][0] >= cfg.lateral_window - 1e-9 and len(h) >= 4:
                rates[o.id] = self._rate(np.array(h), now)
        return rates

    def _rate(self, h: np.ndarray, now: float) -> float:
        t, d = h.T
        dt = (t[-1] - t[0]) / (len(t) - 1)
        sigma = math.sqrt(float(np.mean(np.diff(d, 2) ** 2)) / 6.0)
        n = int(np.count_nonzero(t >= now - self.config.lateral_window - 1e-9))

        def noise(k: int) -> float:  # σ_ḋ of a slope over the last k frames [m/s]
            return sigma / (dt * math.sqrt(k * (k * k - 1) / 12.0))

        k = 3
        while k < n and noise(k) > self.config.lateral_speed_threshold / 6.0:
            k += 1
        t, d = t[-k:] - t[-k:].mean(), d[-k:]
        slope = float(np.dot(t, d - d.mean()) / np.dot(t, t))
        return slope if abs(slope) >= 4.0 * noise(k) else 0.0


class FrameMemory:
    """What the Data Processor keeps across frames, around one pure `process` call per frame:
    static objects' poses averaged (`StaticSmoother`), vehicles' lateral speeds measured (`LateralRates`)."""

    def __init__(self, config: PerceptionConfig):
        self.config = config
        self.smoother = StaticSmoother(config)
        self.lateral = LateralRates(config)

    def process(self, objects: Sequence[PerceivedObject], ego: EgoState, ref: ReferencePath,
                road: RoadLimits) -> FrenetScene:
        """The Frenet scene of the frame at ego.stamp [s] (`perception_proc.core.process`)."""
        smoothed = self.smoother.smooth(objects, ego.stamp)
        rates = self.lateral.update(smoothed, ref, ego.stamp)
        return process(smoothed, ego, ref, road, self.config, lateral_rates=rates)
