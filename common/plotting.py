"""Figures (PNG) of planning cycles and runs, in the style of the paper's Fig. 4 and 5."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path as FilePath
from typing import Any, Protocol

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes

from common.frenet import ReferencePath
from common.geometry import box_corners
from common.model import Corridor, CycleResult, FrenetObstacle, ObstacleKind, Path, RoadLimits
from common.scenario import Scenario

LB, UB, PATH, EGO = "tab:red", "tab:blue", "deepskyblue", "royalblue"


def _closed(a: np.ndarray) -> np.ndarray:
    return np.vstack([a, a[:1]])


class _Footprint(Protocol):
    @property
    def kind(self) -> Any: ...  # an ObstacleKind (a str enum)

    @property
    def footprint(self) -> np.ndarray: ...


class _World(Protocol):
    """What the map view draws from the simulated world: its obstacles' true footprints."""

    def true_obstacles(self) -> Sequence[_Footprint]: ...


def _frenet_panel(ax: Axes, obstacles: Sequence[FrenetObstacle], corridor: Corridor, path: Path,
                  road: RoadLimits) -> None:
    for ob in obstacles:
        colour = "tab:gray" if ob.kind == ObstacleKind.VEHICLE else "tab:blue"
        if ob.dynamic:
            colour = "tab:red"
        ax.fill(*_closed(ob.footprint).T, color=colour, alpha=0.6, lw=0)
        ax.plot(*_closed(ob.outline).T, color=colour, lw=1.0)
        ax.plot(ob.points[:, 0], ob.points[:, 1], ".", color="tab:green" if ob.kind == ObstacleKind.VEHICLE
                else "tab:blue", ms=2)
        if ob.prediction is not None:
            ax.plot(ob.prediction[:, 1], ob.prediction[:, 2], color="salmon", lw=3, alpha=0.4)
    ax.axhline(road.right, color="k", lw=1.5)
    ax.axhline(road.left, color="k", lw=1.5)
    ax.plot(corridor.s, corridor.d_lb, "--", color=LB, label="d_lb")
    ax.plot(corridor.s, corridor.d_ub, "--", color=UB, label="d_ub")
    if corridor.blocked.any():
        ax.plot(corridor.s[corridor.blocked], corridor.d_lb[corridor.blocked], "x", color="k", label="blocked")
    ax.plot(path.s, path.d, color=PATH, lw=2.5, label="path")
    ax.set_xlabel("s [m]")
    ax.set_ylabel("d [m]")
    ax.legend(loc="upper right", fontsize=7)


def _road_lines(scenario: Scenario, s_line: np.ndarray) -> tuple[tuple[np.ndarray, str], ...]:
    """The road's right and left edges along s_line (varying along s with a profile) [m]."""
    right, left = scenario.road.limits().at(s_line)
    return ((right, "k-"), (left, "k-"))


def plot_cycle(cycle: CycleResult, scenario: Scenario, ref: ReferencePath, world: _World,
               out: str | FilePath) -> None:
    """Frenet view (obstacle points, boxes, hulls, bounds, path) above a map view (footprints, path)."""
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(11, 7.5), gridspec_kw={"height_ratios": [2, 1]})
    scene, path = cycle.scene, cycle.result.path
    _frenet_panel(top, scene.obstacles, cycle.corridor, path, scene.road)
    top.set_title(f"{scenario.name}: FCP cycle at t=0 — {cycle.result.status.value}, "
                  f"{cycle.timings.total:.1f} ms (optimizer {cycle.timings.optimizer:.1f} ms)")
    s_line = np.linspace(min(0.0, path.s[0] - 5), max(ref.length, path.s[-1]), 400)
    for d, style in (*_road_lines(scenario, s_line), (np.zeros_like(s_line), "g:")):
        bottom.plot(*ref.to_cartesian(s_line, d).T, style, lw=1)
    for ob in world.true_obstacles():
        bottom.fill(*_closed(ob.footprint).T, color="tab:gray" if ob.kind == "vehicle" else "tab:blue", alpha=0.7)
    v = scenario.ego.vehicle
    for k in range(0, len(path.x), max(1, len(path.x) // 12)):
        bottom.plot(*_closed(box_corners(path.x[k], path.y[k], path.yaw[k], v.length, v.width)).T,
                    color=EGO, lw=0.6, alpha=0.5)
    bottom.plot(path.x, path.y, color=PATH, lw=2)
    bottom.set_aspect("equal", adjustable="datalim")
    bottom.set_xlabel("x [m]")
    bottom.set_ylabel("y [m]")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


@dataclass(frozen=True)
class RunFrame:
    """What one frame of a run figure shows (map frame)."""

    t: float
    ego: np.ndarray  # (4, 2) corners
    obstacles: list[tuple[str, np.ndarray]]  # (kind, corners)
    perceived: list[np.ndarray]  # (4, 2) Frenet outlines of perceived obstacles → mapped
    path_xy: np.ndarray
    lb_xy: np.ndarray
    ub_xy: np.ndarray


def plot_run(frames: Sequence[RunFrame], trajectory: np.ndarray, scenario: Scenario, ref: ReferencePath,
             title: str, out: str | FilePath) -> None:
    """Scenario progression like the paper's Fig. 5: frames top to bottom, executed trajectory in each."""
    n = max(1, len(frames))
    s_line = np.linspace(0.0, ref.length, 400)
    xy_all = np.vstack([trajectory] + [f.path_xy for f in frames] + [ref.point(s_line)])
    lo, hi = xy_all.min(axis=0) - 5.0, xy_all.max(axis=0) + 5.0
    aspect = (hi[1] - lo[1]) / (hi[0] - lo[0])
    wide = aspect < 0.35
    cols = 1 if wide else min(n, 4)
    rows = -(-n // cols)
    panel_w = 12.0 / cols
    # a long straight road drawn to scale is a hairline: stretch d (×3 at most) like the paper's Fig. 5
    panel_h = max(1.2, min(panel_w * aspect * 2.0, 1.6)) if wide else min(panel_w * aspect, 8.0)
    fig, axes = plt.subplots(rows, cols, figsize=(12.0, panel_h * rows + 0.8), squeeze=False)
    for ax in axes.flat[n:]:
        ax.set_visible(False)
    for ax, f in zip(axes.flat, frames):
        for d, style in (*_road_lines(scenario, s_line), (np.zeros_like(s_line), "g:")):
            ax.plot(*ref.to_cartesian(s_line, d).T, style, lw=1)
        for outline in f.perceived:
            ax.fill(*_closed(outline).T, color="salmon", alpha=0.35, lw=0)
        for kind, corners in f.obstacles:
            ax.fill(*_closed(corners).T, color="tab:gray" if kind == "vehicle" else "tab:purple", alpha=0.9)
        ax.plot(*f.lb_xy.T, "--", color=LB, lw=1)
        ax.plot(*f.ub_xy.T, "--", color=UB, lw=1)
        ax.plot(*f.path_xy.T, color=PATH, lw=2.5, alpha=0.8)
        if len(trajectory):
            ax.plot(*trajectory.T, color=EGO, lw=0.8, alpha=0.6)
        ax.fill(*_closed(f.ego).T, color=EGO)
        if not wide:
            ax.set_aspect("equal")
        ax.text(0.005, 0.97, f"t = {f.t:.1f} s", transform=ax.transAxes, fontsize=8, va="top",
                bbox={"facecolor": "white", "alpha": 0.7, "lw": 0, "pad": 1})
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)
