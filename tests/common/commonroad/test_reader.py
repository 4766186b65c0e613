"""Reading CommonRoad files (`common/commonroad/reader.py`): a missing or broken file names itself, a 2018b file
reads as a 2020a one does. Runs in the CommonRoad venv (`.ci/run`)."""

from __future__ import annotations

from pathlib import Path

import pytest

from cli.main import main
from common import commonroad
from common.scenario import ScenarioError


def test_a_missing_or_broken_file_names_the_file(tmp_path):
    with pytest.raises(ScenarioError, match=r"nothere\.xml: cannot read"):
        commonroad.convert(tmp_path / "nothere.xml")
    bad = tmp_path / "bad.xml"
    bad.write_text("<commonRoad><garbage")
    with pytest.raises(ScenarioError, match=r"bad\.xml: not a CommonRoad scenario"):
        commonroad.convert(bad)
    assert main(["plan", "--scenario", str(bad)]) == 2


SHARED = Path(__file__).resolve().parents[4] / "shared" / "commonroad"


@pytest.mark.parametrize("name", ["RUS_Bicycle-1_1_T-1.xml", "USA_Lanker-1_1_T-1.xml", "ZAM_Over-1_1.xml"])
def test_a_2018b_file_reads_as_a_2020a_one_does(name):
    # the reader of commonroad-io reads both versions into the same objects
    head = (SHARED / name).read_text()[:400]
    assert 'commonRoadVersion="2018b"' in head
    conversion = commonroad.convert(SHARED / name)
    assert conversion.scenario.obstacles and conversion.scenario.goal.time is not None
