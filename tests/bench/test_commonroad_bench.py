"""`fcp bench commonroad` on the small CommonRoad scenario of tests/common/test_commonroad.py (FCP only:
the reactive planner takes seconds a cycle on this machine; bench/RESULTS.md has both)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

pytest.importorskip("commonroad")
pytest.importorskip("commonroad_dc")

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "common"))
from commonroad_helpers import write_scenario

from bench import commonroad as bench_cr
from cli.main import main


def test_the_bench_scores_fcp_with_commonroads_checker(tmp_path, capsys):
    write_scenario(tmp_path / "ZAM_Fcp-1_4_T-1.xml", goal_x=60.0, parked_x=150.0)
    assert main(["bench", "commonroad", "--scenarios", str(tmp_path), "--planners", "fcp", "--json",
                 "--out", str(tmp_path / "solutions")]) == 0
    result = bench_cr.BenchResult.model_validate(json.loads(capsys.readouterr().out))
    (row,) = result.rows
    assert (row.planner, row.goal_reached, row.valid, row.collision) == ("fcp", True, True, False)
    assert row.cycles > 10 and 0 < row.plan_ms_p50 <= row.plan_ms_max
    assert (tmp_path / "solutions" / "ZAM_Fcp-1_4_T-1.fcp.xml").is_file()
    assert result.summary[0].goals == 1 and result.p50_ratio is None
    assert "| fcp | 1/1 | 1/1 | 0 |" in bench_cr.markdown(result)


def test_an_unknown_planner_or_an_empty_folder_is_one_line(tmp_path, capsys):
    with pytest.raises(SystemExit) as empty:
        main(["bench", "commonroad", "--scenarios", str(tmp_path)])
    assert empty.value.code == 2 and "no CommonRoad file" in capsys.readouterr().err
    write_scenario(tmp_path / "ZAM_Fcp-1_5_T-1.xml")
    with pytest.raises(SystemExit) as unknown:
        main(["bench", "commonroad", "--scenarios", str(tmp_path), "--planners", "astar"])
    assert unknown.value.code == 2 and "unknown ['astar']" in capsys.readouterr().err
