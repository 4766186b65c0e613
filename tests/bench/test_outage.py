"""`fcp bench outage`: the sweep's starts, and one drive of it through the CLI (JSON, plot, bad input)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from bench.outage import starts_for

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = str(ROOT / "scenarios" / "paper_comparative.json")


def fcp(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cli.main", *argv], capture_output=True, check=False, text=True,
                          timeout=300, cwd=ROOT)


def test_starts_run_from_the_first_to_the_last_or_up_to_the_completion():
    assert starts_for(2.0, 0.5, 0.5) == [0.5, 1.0, 1.5]  # not at the completion: the drive is over
    assert starts_for(20.0, 3.0, 0.5, last=4.0) == [3.0, 3.5, 4.0]
    assert starts_for(3.2, 3.0, 0.5, last=4.0) == [3.0]
    assert starts_for(20.0, 3.5, 0.5, last=3.5) == [3.5]


def test_one_outage_beside_the_parked_cars_is_driven_through_and_plotted(tmp_path):
    png = tmp_path / "outage.png"
    done = fcp("bench", "outage", "--scenario", SCENARIO, "--from", "3.5", "--to", "3.5", "--duration", "2.2",
               "--json", "--plot", str(png), "--quiet")
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout[: done.stdout.rindex("}") + 1])
    row = out["scenarios"]["paper_comparative"]
    assert out["duration"] == 2.2 and row["drives"] == 1 and [d["start"] for d in row["sweep"]] == [3.5]
    assert row["passed"] == 1 and row["collisions"] == 0 and row["stopped_short"] == 0 and row["failed"] == []
    # the minimal-risk stop brakes along the last path (to rest past the parked cars, clear of the oncoming car's
    # band): the paths come back before it is at rest, the outage costs a little time
    assert row["reference"]["passed"] and row["delay_p50"] > 0.0
    assert row["band_rests"] == row["avoidable_band_rests"] == 0 and sum(row["way_out"].values()) == 1
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("argv, message", [
    (("--every", "0"), "--every must be above 0 s"),
    (("--from", "4", "--to", "3"), "--to must be at least --from"),
    (("--duration", "nan"), "--duration must be above 0 s"),
])
def test_bad_values_are_one_line_errors(argv, message):
    done = fcp("bench", "outage", "--scenario", SCENARIO, *argv)
    assert done.returncode == 2 and message in done.stderr and done.stderr.count("\n") <= 2, done.stderr
