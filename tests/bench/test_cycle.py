"""`fcp bench cycle --drive wall`'s drive (bench.cycle.drive): a road blocked wall to wall, driven in the closed
loop, its cycles counted by status with their wall and CPU times, and the car at rest short of the block."""

from __future__ import annotations

from bench.cycle import drive, wall_road


def test_the_wall_drive_stops_short_of_the_block_on_drivable_paths():
    scenario = wall_road(at=30.0).model_copy(update={"time_limit": 12.0})  # the block 30 m ahead, seen at once
    out = drive(scenario, seeds=1)
    assert out["collisions"] == 0
    assert out["cycles"].get("blocked", 0) > 0 and sum(out["cycles"].values()) == out["paths"]
    assert set(out["cpu_by_status"]) == set(out["by_status"])  # every cycle timed on both clocks
    for status, times in out["cpu_by_status"].items():
        assert 0 < times["p50_ms"] <= times["max_ms"], status
    assert out["max_abs_kappa"] <= out["kappa_limit"] * (1 + 1e-6)  # every path the tracker received
    [stop] = out["stops"]
    assert stop["first_blocked_s"] <= 30.0 and stop["rest_s"] < stop["first_blocked_s"]
    assert "cpu_blocked_p50_over_open_p50" in out or not out["cycles"].get("optimal")
