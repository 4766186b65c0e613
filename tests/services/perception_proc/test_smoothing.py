"""What the Data Processor keeps across frames: static obstacles smoothed, lateral speeds measured
(services/perception_proc/smoothing.py)."""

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


def test_lateral_rates_measure_a_lane_change_and_not_position_noise():
    from common.frenet import ReferencePath
    from services.perception_proc.smoothing import LateralRates

    ref = ReferencePath([[0.0, 0.0], [1000.0, 0.0]])
    rng = np.random.default_rng(1)
    rates = LateralRates(CFG)
    quiet = []
    for k in range(200):  # 20 s of a car keeping its lane, σ = 0.1 m on its position
        ex, ey = rng.normal(0.0, 0.1, 2)
        out = rates.update([seen("car", 10.0 + 25.0 * k * DT + ex, 3.5 + ey, yaw=0.0, speed=25.0)], ref, k * DT)
        if k < 10:
            assert out == {}  # seen over less than the window: no rate yet
        else:
            quiet.append(abs(out["car"]))
    assert max(quiet) < CFG.lateral_speed_threshold
    change = LateralRates(CFG)
    for k in range(15):  # moving over at 1 m/s
        out = change.update([seen("car", 10.0 + 25.0 * k * DT, 3.5 - 1.0 * k * DT, yaw=0.0, speed=25.0)], ref, k * DT)
    assert out["car"] == pytest.approx(-1.0)
    # pedestrians and static objects get none
    assert change.update([seen("p", 5.0, 1.0, speed=1.0, kind=ObjectKind.PEDESTRIAN), seen("s", 5.0, 1.0)], ref,
                         2.0) == {}
