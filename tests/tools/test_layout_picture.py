"""tools/layout_picture.py: the layout's mosaic cut into panels, and a picture drawn from a recorded log."""

import sys
from pathlib import Path

import pytest

from common import topics
from common.codec import encode
from common.messages import (
    AdminEventMsg,
    CorridorMsg,
    FrenetObstaclesMsg,
    Header,
    LocalPathMsg,
    PartitionMsg,
)
from services.recorder.core import RecorderCore
from services.recorder.log import LogWriter
from tools.layout_picture import LAYOUT, panels, picture

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "services"))
from node_helpers import scenario_inputs


def test_the_mosaic_is_cut_into_panels_that_tile_the_figure():
    layout = {"direction": "row", "splitPercentage": 25, "first": "A",
              "second": {"direction": "column", "first": "B", "second": {"direction": "row", "splitPercentage": 40,
                                                                         "first": "C", "second": "D"}}}
    cut = dict(panels(layout))
    assert cut["A"] == (0.0, 0.0, 0.25, 1.0)
    assert cut["B"] == (0.25, 0.5, 0.75, 0.5)  # a column's first child on top
    assert cut["C"] == (0.25, 0.0, pytest.approx(0.3), 0.5) and cut["D"][0] == pytest.approx(0.55)
    assert sum(w * h for _, _, w, h in cut.values()) == pytest.approx(1.0)


def test_a_picture_of_the_layout_from_a_log_shows_the_runs_answers(tmp_path):
    inp = scenario_inputs(cycle=3)
    cycle = inp.expected
    ns, h = topics.DEFAULT_NAMESPACE, Header.for_cycle(3)
    ego = inp.objects.to_ego()
    messages = [
        (topics.reference(ns), inp.route), (topics.vehicle_state(ns), inp.state),
        (topics.partition(ns), PartitionMsg.from_partition(cycle.partition, h, governor="dg-1", epoch=1)),
        (topics.frenet_obstacles(ns), FrenetObstaclesMsg.from_scene(cycle.scene, h, ego)),
        (topics.corridor(ns), CorridorMsg.from_corridor(cycle.corridor, h, governor="dg-1", epoch=1)),
        (topics.local_path(ns), LocalPathMsg.from_result(cycle.result, h, None, "dg-1", 1)),
        (topics.events(ns, "recorder"), AdminEventMsg(header=h, service="recorder", instance="rec", event="swap_policy",
                                                      detail={"ok": "true", "text": "decision dg-1: cost → risk"})),
    ]
    log = tmp_path / "L.mcap"
    core = RecorderCore()
    with open(log, "wb") as f:
        writer = LogWriter(f, run={"run_id": "r-42", "namespace": ns})
        for i, (key, msg) in enumerate(messages):
            for e in core.ingest(key, encode(msg.model_copy(update={"header": h.model_copy(
                    update={"stamp_ns": 10 + i, "source": "t"})})), 1_000 + i):
                writer.write(e)
        writer.finish()
    fig = picture(log, LAYOUT)
    texts = " ".join(t.get_text() for ax in fig.axes for t in ax.texts) + " ".join(t.get_text() for t in fig.texts)
    texts = texts.replace("\n", " ")  # the panels' text is wrapped to their width
    assert "r-42" in texts and "decision dg-1: cost → risk" in texts  # the parameters, the swap_policy answer
    assert "CallService  hand_over" in texts and "3D" in texts
    fig.savefig(tmp_path / "P.png")
    assert (tmp_path / "P.png").stat().st_size > 10_000
