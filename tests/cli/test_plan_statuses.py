"""`fcp plan` prints every path status — optimal, slacked, fallback (no cost), blocked (a stop s) — as text and
as strict JSON, from a real cycle whose result carries that status."""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from cli.commands import fmt_num
from cli.commands.plan import cycle_json, describe
from common.model import PathStatus
from common.scenario import load_scenario
from composition.pipeline import Planner
from simulation.world import World

ROOT = Path(__file__).parents[2]


@pytest.fixture(scope="module")
def planned():
    sc = load_scenario(ROOT / "scenarios" / "paper_comparative.json")
    world = World(sc)
    cycle = Planner.for_scenario(sc).step(world.perceive(np.random.default_rng(0), noise=False), world.ego_state())
    return sc, world, cycle


CASES = {
    PathStatus.OPTIMAL: {},
    PathStatus.SLACKED: {"max_slack": 0.2},
    PathStatus.FALLBACK: {"cost": None, "message": "solver error: RuntimeError: boom"},
    PathStatus.BLOCKED: {"stop_s": 31.5, "message": "closed by parked_1"},
}


@pytest.mark.parametrize("status", list(PathStatus), ids=str)
def test_every_status_prints_as_text_and_strict_json(planned, status):
    sc, world, cycle = planned
    result = dataclasses.replace(cycle.result, status=status, **CASES[status])
    out = cycle_json(dataclasses.replace(cycle, result=result), sc, world)
    back = json.loads(json.dumps(out, allow_nan=False))
    assert back["status"] == status.value
    text = describe(back)
    assert text[0].startswith(f"paper_comparative: {status.value} ")
    if status is PathStatus.FALLBACK:
        assert back["cost"] is None and "cost=—" in text[0]
        assert any(line.startswith("fallback:") and "boom" in line for line in text)
    elif status is PathStatus.BLOCKED:
        assert back["stop_s"] == 31.5
        assert any("s = 31.50 m" in line for line in text)
    else:
        assert np.isfinite(back["cost"]) and back["stop_s"] is None


def test_a_nan_cost_is_null_in_json(planned):
    sc, world, cycle = planned
    result = dataclasses.replace(cycle.result, status=PathStatus.FALLBACK, cost=float("nan"), max_slack=float("nan"))
    out = cycle_json(dataclasses.replace(cycle, result=result), sc, world)
    assert out["cost"] is None and out["max_slack"] is None
    assert "cost=—" in describe(out)[0]


def test_fmt_num():
    assert fmt_num(None, ".2f") == "—" and fmt_num(1.234, ".2f") == "1.23"
