"""deploy/foxglove/fcp-layout.json: every topic and telemetry field it shows is one the recorder writes."""

import json
import re
from pathlib import Path

from services.recorder.scene import telemetry_schema, view_channels

LAYOUT = Path(__file__).resolve().parents[2] / "deploy" / "foxglove" / "fcp-layout.json"
PATH = re.compile(r'^"(?P<topic>[^"]+)"(?:\.(?P<field>[\w.]+))?$')  # a quoted topic, then a field path


def _paths(layout: dict) -> list[str]:
    cfg = layout["configById"]
    out = [p["value"] for c in cfg.values() for p in c.get("paths", [])]
    return out + [c["topicPath"] for c in cfg.values() if "topicPath" in c]


def test_layout_panels_show_what_the_recorder_writes():
    layout = json.loads(LAYOUT.read_text())
    written = {m.topic for m in view_channels("ego")}
    assert {k.split("!")[0] for k in layout["configById"]} >= {"3D", "Plot", "StateTransitions"}
    three_d = next(c for k, c in layout["configById"].items() if k.startswith("3D!"))
    assert set(three_d["topics"]) <= written and {"scene/ego/obstacles", "scene/ego/path"} <= set(three_d["topics"])
    assert three_d["layers"]["grid"]["frameId"] == "map"
    schema = telemetry_schema()
    for path in _paths(layout):
        m = PATH.match(path)
        assert m and m["topic"] in written, path
        node = schema
        for part in (m["field"] or "").split(".") if m["field"] else []:
            node = node["properties"][part]  # KeyError: the layout plots a field the telemetry lacks
    # every leaf of the mosaic is a configured panel
    def leaves(n):
        return [n] if isinstance(n, str) else leaves(n["first"]) + leaves(n["second"])
    assert sorted(leaves(layout["layout"])) == sorted(layout["configById"])


def test_layout_drives_the_run_with_the_services_and_parameters_the_live_view_serves():
    """The service-call panels name the live server's services with a request it accepts; a parameters panel
    shows the run's parameters (services/recorder/control.py)."""
    from services.recorder.control import POLICY_NAMES, SERVICES, policy_request

    cfg = json.loads(LAYOUT.read_text())["configById"]
    calls = {c["serviceName"]: c for k, c in cfg.items() if k.startswith("CallService!")}
    assert set(calls) == set(SERVICES)
    for name, c in calls.items():
        assert policy_request(c["requestPayload"].encode()) in POLICY_NAMES, name
        assert c["buttonText"] and c["buttonTooltip"], name
    assert [k for k in cfg if k.startswith("Parameters!")] == ["Parameters!run"]
