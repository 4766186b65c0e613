"""The Foxglove layout as a viewer shows it, drawn from a recorded run: `python -m tools.layout_picture L.mcap -o
P.png [--layout deploy/foxglove/fcp-layout.json] [--at S]`.

The layout file's mosaic (its splits and percentages) is cut into panels; each panel is drawn, with matplotlib,
from what the log holds up to `--at` seconds after its first message (default: its end), as the panel shows it:
the 3D scene around the ego (route, road edges, obstacles by the governor's side, corridor, local path, driven
trajectory), the telemetry plots and state transitions of its message paths, the newest telemetry message, the
run's parameters (run id, the newest partition's policy, governor and epoch), and each service-call panel's
request with the answer the run gave it (the recorder's AdminEvent of that call). Not a screenshot: the
README's picture of what the panels show, from a real run.
"""

from __future__ import annotations

import argparse
import json
import textwrap
from collections.abc import Iterator
from pathlib import Path
from typing import Any, TypeVar

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from pydantic import BaseModel

from common import topics
from common.geometry import box_corners
from common.messages import (
    AdminEventMsg,
    CorridorMsg,
    FrenetObstaclesMsg,
    LocalPathMsg,
    PartitionMsg,
    ReferencePathMsg,
    VehicleStateMsg,
)
from services.recorder.log import RecordedLog, read_log, run_metadata

LAYOUT = Path(__file__).resolve().parents[1] / "deploy" / "foxglove" / "fcp-layout.json"
SIDE = {"lower": "tab:red", "upper": "tab:blue", "risk": "orange", "blocked": "purple"}
Rect = tuple[float, float, float, float]  # left, bottom, width, height in figure fractions
VIEW_M = 40.0  # [m] of road across the 3D panel, a quarter of it behind the ego


def panels(node: Any, rect: Rect = (0.0, 0.0, 1.0, 1.0)) -> Iterator[tuple[str, Rect]]:
    """(panel id, rectangle) of every leaf of a layout mosaic; `splitPercentage` of the first child (50)."""
    if isinstance(node, str):
        yield node, rect
        return
    x, y, w, h = rect
    f = node.get("splitPercentage", 50) / 100
    if node["direction"] == "row":
        yield from panels(node["first"], (x, y, w * f, h))
        yield from panels(node["second"], (x + w * f, y, w * (1 - f), h))
    else:  # column: first on top
        yield from panels(node["first"], (x, y + h * (1 - f), w, h * f))
        yield from panels(node["second"], (x, y, w, h * (1 - f)))


M = TypeVar("M", bound=BaseModel)


class Run:
    """The log's messages up to `until` [ns], decoded by kind."""

    def __init__(self, log: RecordedLog, ns: str, until: int):
        self.t0 = log.messages[0].log_time
        self.until = until

        def upto(topic: str, model: type[M]) -> list[M]:
            return [m for lm, m in log.decoded(topic, model) if lm.log_time <= until]

        self.route = upto(topics.reference(ns), ReferencePathMsg)
        self.states = upto(topics.vehicle_state(ns), VehicleStateMsg)
        self.scenes = upto(topics.frenet_obstacles(ns), FrenetObstaclesMsg)
        self.partitions = upto(topics.partition(ns), PartitionMsg)
        self.corridors = upto(topics.corridor(ns), CorridorMsg)
        self.paths = upto(topics.local_path(ns), LocalPathMsg)
        self.calls = upto(topics.events(ns, "recorder"), AdminEventMsg)
        self.telemetry = [((m.log_time - self.t0) / 1e9, json.loads(m.data)) for m in log.on(f"scene/{ns}/telemetry")
                          if m.log_time <= until]


def _field(record: dict[str, Any], path: str) -> Any:
    for part in path.split("."):
        record = record.get(part, {}) if isinstance(record, dict) else {}
    return record if isinstance(record, int | float | str | bool) else None


def _message_path(value: str) -> str:
    return value.split('".', 1)[1] if '".' in value else ""


def draw_3d(ax: Axes, run: Run) -> None:
    ref = run.route[-1].to_reference_path()
    ego = run.states[-1]
    s = np.linspace(0.0, ref.length, 400)
    ax.plot(*ref.to_cartesian(s, 0 * s).T, color="tab:green", lw=1)
    for d in (run.route[-1].right_limit, run.route[-1].left_limit):
        ax.plot(*ref.to_cartesian(s, d + 0 * s).T, color="0.1", lw=1.2)
    sides = {i: side for side in SIDE for i in getattr(run.partitions[-1], side)} if run.partitions else {}
    for o in [*run.scenes[-1].static, *run.scenes[-1].dynamic]:
        xy = ref.to_cartesian(o.footprint[:, 0], o.footprint[:, 1])
        ax.fill(*xy.T, color=SIDE.get(sides.get(o.id, ""), "0.55"), alpha=0.8)
    c = run.corridors[-1]
    ax.plot(*ref.to_cartesian(c.s, c.d_lb).T, color="tab:red", lw=1.2)
    ax.plot(*ref.to_cartesian(c.s, c.d_ub).T, color="tab:blue", lw=1.2)
    ax.plot(run.paths[-1].x, run.paths[-1].y, color="deepskyblue", lw=2)
    ax.plot([m.x for m in run.states], [m.y for m in run.states], color="darkorange", lw=1.2)
    ax.fill(*box_corners(ego.x, ego.y, ego.yaw, ego.vehicle.length, ego.vehicle.width).T, color="royalblue")
    # following the ego, map frame, equal scales: the y span is the x span times the panel's height / width
    fig = ax.get_figure(root=True)
    assert fig is not None  # the panel is drawn in a figure
    pos, (fw, fh) = ax.get_position(), fig.get_size_inches()
    half = 0.5 * VIEW_M * (pos.height * fh) / (pos.width * fw)
    ax.set_xlim(ego.x - 0.25 * VIEW_M, ego.x + 0.75 * VIEW_M)
    ax.set_ylim(ego.y - half, ego.y + half)
    ax.grid(color="#248eff40")
    ax.tick_params(labelsize=6)


def draw_plot(ax: Axes, run: Run, cfg: dict[str, Any]) -> None:
    for p in cfg["paths"]:
        path = _message_path(p["value"])
        pts = [(t, v) for t, rec in run.telemetry if isinstance(v := _field(rec, path), int | float)]
        if pts:
            ax.plot(*zip(*pts, strict=True), lw=1, label=p.get("label", path))
    ax.legend(fontsize=6, loc="upper left")
    ax.tick_params(labelsize=6)
    ax.set_xlabel("time [s]", fontsize=6)


def draw_states(ax: Axes, run: Run, cfg: dict[str, Any]) -> None:
    for row, p in enumerate(cfg["paths"]):
        path = _message_path(p["value"])
        values = [(t, "" if (v := _field(rec, path)) is None else str(v)) for t, rec in run.telemetry]
        starts = [i for i in range(len(values)) if i == 0 or values[i][1] != values[i - 1][1]]
        for k, i in enumerate(starts):
            t_end = values[starts[k + 1]][0] if k + 1 < len(starts) else values[-1][0]
            ax.barh(row, t_end - values[i][0], left=values[i][0], color=f"C{k % 10}", alpha=0.7)
            ax.text(values[i][0], row, f" {values[i][1]}", va="center", fontsize=6)
    ax.set_yticks(range(len(cfg["paths"])), [p.get("label", "") for p in cfg["paths"]], fontsize=6)
    ax.invert_yaxis()
    ax.tick_params(labelsize=6)


def draw_text(ax: Axes, text: str, size: float = 6) -> None:
    ax.text(0.02, 0.98, text, va="top", ha="left", family="monospace", fontsize=size, transform=ax.transAxes)
    ax.set_xticks([])
    ax.set_yticks([])


def draw_parameters(ax: Axes, run: Run, run_id: str) -> None:
    p = run.partitions[-1] if run.partitions else None
    rows = [("run_id", run_id), ("decision.policy", p.policy if p else ""),
            ("decision.governor", p.governor if p else ""), ("decision.epoch", p.epoch if p else 0)]
    draw_text(ax, "Parameter           Value\n" + "\n".join(f"{k:19s} {v}" for k, v in rows), 7)


def draw_call(ax: Axes, run: Run, cfg: dict[str, Any]) -> None:
    calls = [e for e in run.calls if e.event == cfg["serviceName"] and e.detail.get("ok") == "true"]
    answer = {"ok": True, "text": calls[-1].detail["text"]} if calls else {}
    text = "Request\n" + cfg["requestPayload"] + "\n\nResponse\n" + "\n".join(
        textwrap.wrap(json.dumps(answer, ensure_ascii=False), 44))
    draw_text(ax, text)
    ax.text(0.97, 0.04, f" {cfg['buttonText']} ", ha="right", va="bottom", fontsize=7, color="white",
            transform=ax.transAxes, bbox={"facecolor": cfg.get("buttonColor", "tab:blue"), "edgecolor": "none"})


def picture(log_path: Path, layout_path: Path, at: float | None = None) -> Figure:
    """The figure of the layout at `layout_path` filled from the log (see the module)."""
    log = read_log(log_path)
    meta = run_metadata(log_path) or {}
    ns = meta.get("namespace", topics.DEFAULT_NAMESPACE)
    t0 = log.messages[0].log_time
    run = Run(log, ns, log.messages[-1].log_time if at is None else t0 + int(at * 1e9))
    layout = json.loads(layout_path.read_text())
    fig = plt.figure(figsize=(16, 9), dpi=110)
    for pid, (x, y, w, h) in panels(layout["layout"]):
        cfg = layout["configById"][pid]
        kind = pid.split("!")[0]
        ax = fig.add_axes((x + 0.004, y + 0.006, w - 0.008, h - 0.04))
        fig.text(x + 0.006, y + h - 0.028, f"{kind}  {cfg.get('title') or cfg.get('serviceName') or ''}",
                 fontsize=7, weight="bold")
        if kind == "3D":
            draw_3d(ax, run)
        elif kind == "Plot":
            draw_plot(ax, run, cfg)
        elif kind == "StateTransitions":
            draw_states(ax, run, cfg)
        elif kind == "RawMessages":
            newest = json.dumps(run.telemetry[-1][1] if run.telemetry else {}, indent=1).splitlines()
            draw_text(ax, "\n".join(newest[:24] + ["  ..."]))
        elif kind == "Parameters":
            draw_parameters(ax, run, meta.get("run_id", ""))
        elif kind == "CallService":
            draw_call(ax, run, cfg)
    return fig


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tools.layout_picture", description=__doc__.splitlines()[0])
    p.add_argument("log", type=Path, metavar="L.mcap", help="a recorded run (scene and fcp/* channels)")
    p.add_argument("-o", "--out", type=Path, required=True, metavar="P.png")
    p.add_argument("--layout", type=Path, default=LAYOUT, help="the Foxglove layout file")
    p.add_argument("--at", type=float, default=None, metavar="S", help="seconds after the log's first message")
    args = p.parse_args(argv)
    picture(args.log, args.layout, args.at).savefig(args.out)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
