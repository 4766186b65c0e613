"""The summary line `fcp run` and `fcp demo` print from the bridge's run report."""

from cli.commands.run import summary_line


def _report(completion: float | None, first_collision: dict | None = None) -> dict:
    return {"scenario": "paper_comparative", "planner": "fcp", "passed": first_collision is None and completion is not None,
            "collision": first_collision is not None, "first_collision": first_collision, "left_road": False,
            "completion_time": completion, "metrics": {"max_delta_yaw": 0.0191, "min_obstacle_distance": 0.5512},
            "planner_stats": {"cycles": 205, "plan_ms_p50": 12.04, "plan_ms_max": 219.2}}


def test_the_completion_time_is_printed_to_the_hundredth_and_a_missing_one_as_a_dash():
    assert "completion=20.20 s " in summary_line(_report(20.200000000000358))
    line = summary_line(_report(None))
    assert "completion=— s " in line and line.startswith("paper_comparative [fcp, distributed]: FAILED")


def test_a_collision_is_described_on_a_second_line():
    hit = {"t": 7.25, "obstacle": "parked_2", "kind": "static", "s": 31.04, "d": 0.8, "speed": 2.5}
    first, second = summary_line(_report(None, hit)).split("\n")
    assert "collision=True" in first
    assert second == "  first collision at t=7.25 s with parked_2 (static): ego at s=31.0 m d=+0.80 m, 2.50 m/s"


def test_the_logs_of_a_run_that_keeps_them_are_named_last():
    kept = {**_report(None), "logs": "/tmp/fcp-logs-x"}
    assert summary_line(kept).split("\n")[-1] == "  the services' logs: /tmp/fcp-logs-x"
    assert "logs" not in summary_line({**_report(20.2), "logs": None})
