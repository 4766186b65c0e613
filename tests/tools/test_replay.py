"""tools.replay: field diffs, and a log of in-process pipeline cycles replays to its numbers
(the optimizer's warm start rebuilt from the recorded previous path)."""

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from common import topics
from common.codec import encode
from common.messages import (
    CorridorMsg,
    FrenetObstaclesMsg,
    Header,
    LocalPathMsg,
    ObjectListMsg,
    PartitionMsg,
    ReferencePathMsg,
    VehicleStateMsg,
)
from common.scenario import load_scenario
from composition.pipeline import Planner
from services.recorder.core import RecorderCore
from services.recorder.log import LogWriter, read_log
from simulation.drive import Drive
from tools.replay import ReplayError, Stage, field_deltas, recorded_messages, replay

ROOT = Path(__file__).parents[2]
CYCLES = 12


@settings(max_examples=40, deadline=None)
@given(hnp.arrays(np.float64, st.integers(0, 20), elements=st.floats(-1e6, 1e6)), st.data())
def test_array_delta_is_the_largest_elementwise_difference(a, data):
    b = data.draw(hnp.arrays(np.float64, a.shape, elements=st.floats(-1e6, 1e6)))
    got = field_deltas({"x": a, "nested": [{"y": a}, {"y": a}]}, {"x": b, "nested": [{"y": b}, {"y": a}]})
    want = float(np.max(np.abs(a - b), initial=0.0))
    assert got["x"] == want and got["nested[].y"] == want


def test_non_numeric_and_shape_differences_are_infinite_and_header_is_ignored():
    d = field_deltas({"header": 1, "s": "a", "n": 3, "f": True, "arr": np.zeros(3), "l": [1, 2]},
                     {"header": 2, "s": "b", "n": 5, "f": True, "arr": np.zeros(4), "l": [1]})
    assert "header" not in d
    assert d["s"] == math.inf and d["arr"] == math.inf and d["l"] == math.inf
    assert d["n"] == 2.0 and d["f"] == 0.0


def _h(c: int, source: str, seq: int, t: int) -> Header:
    return Header(stamp_ns=t, seq=seq, source=source, cycle=c)


@pytest.fixture(scope="module")
def pipeline_log(tmp_path_factory) -> Path:
    """CYCLES cycles of Planner.step (the in-process pipeline) recorded as the nodes would publish them."""
    sc = load_scenario(ROOT / "scenarios" / "paper_comparative.json")
    planner = Planner.for_scenario(sc)
    drive = Drive(sc, seed=1)
    t = 1_700_000_000_000_000_000
    items = [(topics.reference(), ReferencePathMsg.from_scenario(sc, _h(0, "vehicle_bridge", 0, t)), t)]
    frames = 0
    while frames < CYCLES:
        step = drive.observe()
        drive.advance(None)
        t += 20_000_000
        items.append((topics.vehicle_state(), VehicleStateMsg.from_ego(
            step.ego, sc.ego.vehicle, _h(frames, "vehicle_bridge", len(items), t)), t))
        if step.frame is None:
            continue
        ego, objects, c = step.ego, step.frame.objects, step.frame.id
        res = planner.step(objects, ego)
        items += [
            (topics.objects(), ObjectListMsg.from_perception(objects, ego, _h(c, "vehicle_bridge", c, t)), t + 1),
            (topics.frenet_obstacles(), FrenetObstaclesMsg.from_scene(res.scene, _h(c, "perception_proc", c, t),
                                                                      ego), t + 2),
            (topics.partition(), PartitionMsg.from_partition(res.partition, _h(c, "decision", c, t), "g", 1), t + 3),
            (topics.corridor(), CorridorMsg.from_corridor(res.corridor, _h(c, "bounds", c, t), "g", 1), t + 4),
            (topics.local_path(), LocalPathMsg.from_result(res.result, _h(c, "optimizer", c, t),
                                                           res.corridor.first_blocked_s, "g", 1), t + 5),
        ]
        frames += 1
    core = RecorderCore()
    out = tmp_path_factory.mktemp("replay") / "L.mcap"
    with open(out, "wb") as f:
        w = LogWriter(f)
        for key, msg, log_time in items:
            for e in core.ingest(key, encode(msg), log_time):
                w.write(e)
        w.finish()
    return out


@pytest.mark.parametrize("stage", list(Stage))
def test_pipeline_cycles_replay_to_the_same_numbers(pipeline_log, stage):
    result = replay(read_log(pipeline_log), stage)
    assert result.cycles == CYCLES and not result.skipped
    assert result.passed, result.to_json()["mismatches"]
    assert max(result.max_abs.values()) <= 1e-9


def test_replay_with_another_config_is_a_mismatch(pipeline_log):
    """`overrides` reach the stage: without the consistency term against the previous path the optimum moves."""
    cold = replay(read_log(pipeline_log), Stage.OPTIMIZER, overrides={"optimizer": {"lambda_consistency": 0.0}})
    assert not cold.passed and cold.max_abs["d"] > 1e-6


def test_replay_reports_what_it_cannot_do(pipeline_log):
    log = read_log(pipeline_log)
    with pytest.raises(ReplayError, match="namespace"):
        replay(log, Stage.BOUNDS, namespace="other")
    kept = list(recorded_messages(log, exclude=Stage.OPTIMIZER))
    assert kept and all(m.topic != topics.local_path() for m in kept)
    assert all(m.topic.startswith("fcp/ego/") and "/diag/" not in m.topic for m in kept)
