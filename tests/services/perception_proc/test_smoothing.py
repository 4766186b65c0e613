"""Static obstacles associated and smoothed across frames (services/perception_proc/smoothing.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.model import ObjectKind, PerceivedObject
from services.perception_proc.config import PerceptionConfig
from services.perception_proc.smoothing import StaticSmoother

CFG = PerceptionConfig()
DT = 0.1  # [s] one perception frame


def seen(oid: str, x: float, y: float, yaw: float = 0.2, speed: float = 0.0,
         kind: ObjectKind = ObjectKind.VEHICLE) -> PerceivedObject:
    return PerceivedObject(id=oid, kind=kind, x=x, y=y, yaw=yaw, speed=speed, length=4.6, width=1.9)


def test_static_pose_noise_shrinks_with_the_frames_averaged():
    rng = np.random.default_rng(0)
    smoother = StaticSmoother(CFG)
    out = []
    for k in range(200):
        ex, ey, eyaw = rng.normal(0.0, 1.0, 3) * (0.3, 0.3, 0.05)
        out.append(smoother.smooth([seen("car", 40.0 + ex, 1.4 + ey, 0.2 + eyaw)], now=k * DT)[0])
    late = out[CFG.static_window:]
    # a running mean over 50 frames: σ/√50 ≈ 0.04 m, against 0.3 m per raw frame
    assert np.std([o.y for o in late]) < 0.1
    assert abs(np.mean([o.x for o in late]) - 40.0) < 0.05
    assert np.std([o.yaw for o in late]) < 0.02
    assert out[0].length == 4.6 and out[0].id == "car"


def test_a_moving_object_passes_through_unchanged():
    smoother = StaticSmoother(CFG)
    frames = [[seen("car", 10.0 + 0.8 * k, 0.1 * (-1) ** k, speed=8.0)] for k in range(10)]
    for k, frame in enumerate(frames):
        assert smoother.smooth(frame, now=k * DT) == frame
    assert smoother.tracks == {}


def test_a_creeping_static_object_is_predicted_not_lagged():
    smoother = StaticSmoother(CFG)
    speed = 0.4  # under the static threshold
    for k in range(60):
        last = smoother.smooth([seen("car", 10.0 + speed * k * DT, 0.0, yaw=0.0, speed=speed)], now=k * DT)[0]
    assert last.x == pytest.approx(10.0 + speed * 59 * DT, abs=1e-6)


def test_a_jump_beyond_the_gate_restarts_the_track():
    smoother = StaticSmoother(CFG)
    for k in range(20):
        smoother.smooth([seen("car", 40.0, 1.0)], now=k * DT)
    moved = smoother.smooth([seen("car", 40.0, 1.0 + 2 * CFG.static_gate)], now=2.0)[0]
    assert moved.y == pytest.approx(1.0 + 2 * CFG.static_gate)


def test_a_new_id_near_a_vanished_track_takes_it_over_and_old_tracks_are_dropped():
    smoother = StaticSmoother(CFG)
    for k in range(20):
        smoother.smooth([seen("a", 40.0, 1.0)], now=k * DT)
    b = smoother.smooth([seen("b", 40.0, 1.6)], now=2.0)[0]
    assert b.id == "b" and b.y == pytest.approx(1.0 + 0.6 / 21)  # one frame more in the mean
    assert set(smoother.tracks) == {"b"}
    smoother.smooth([seen("c", 90.0, -1.0, kind=ObjectKind.PEDESTRIAN)], now=2.1)
    smoother.smooth([seen("c", 90.0, -1.0, kind=ObjectKind.PEDESTRIAN)], now=2.1 + CFG.static_forget + DT)
    assert set(smoother.tracks) == {"c"}


def test_heading_is_averaged_across_the_wrap():
    smoother = StaticSmoother(CFG)
    for k in range(40):
        out = smoother.smooth([seen("car", 0.0, 0.0, yaw=math.pi - 0.02 if k % 2 else -math.pi + 0.02)], now=k * DT)
    assert abs(abs(out[0].yaw) - math.pi) < 0.03


def test_window_of_one_turns_smoothing_off():
    smoother = StaticSmoother(CFG.model_copy(update={"static_window": 1}))
    frames = [[seen("car", 40.0 + 0.3 * (-1) ** k, 1.0)] for k in range(5)]
    assert [smoother.smooth(f, now=k * DT) for k, f in enumerate(frames)] == frames
