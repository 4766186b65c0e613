"""`--foxglove` on `fcp up`, `fcp run` and `fcp demo`: the recorder is started with the live view."""

from pathlib import Path

import pytest

from cli.commands.run import FOXGLOVE_PORT, run_request
from cli.main import build_parser
from launch.run import service_specs
from launch.supervisor import RECORDER


def _recorder_args(argv: list[str], record: Path | None = None) -> list[str] | None:
    args = build_parser().parse_args(argv)
    specs = {s.name: s for s in service_specs(run_request(args, Path("s.json")), None, None, record)}
    return list(specs[RECORDER].args) if RECORDER in specs else None


def test_up_with_foxglove_starts_a_live_only_recorder_first():
    assert _recorder_args(["up", "--foxglove", "9001"]) == ["--foxglove", "9001"]
    args = build_parser().parse_args(["up", "--foxglove", "9001"])
    [rec] = [s for s in service_specs(run_request(args, Path("s.json")), None, None) if s.name == RECORDER]
    assert rec.first and not rec.restart
    assert _recorder_args(["up"]) is None  # nothing asked: no recorder


def test_run_records_and_serves_with_one_recorder(tmp_path):
    log = tmp_path / "L.mcap"
    argv = ["run", "--scenario", "s.json", "--report", "R.json", "--foxglove", "9002"]
    assert _recorder_args(argv, log) == [str(log), "--foxglove", "9002"]


def test_demo_foxglove_port_is_optional():
    assert build_parser().parse_args(["demo", "--foxglove"]).foxglove == FOXGLOVE_PORT == 8765
    assert build_parser().parse_args(["demo", "--foxglove", "9003"]).foxglove == 9003
    assert build_parser().parse_args(["demo"]).foxglove is None
    with pytest.raises(SystemExit):
        build_parser().parse_args(["run", "--scenario", "s.json", "--report", "R.json", "--foxglove"])
