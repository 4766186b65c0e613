"""CommonRoad traffic scenarios on real maps: routes through a given map's lanelet network, with traffic along them.

The six shared scenarios and `tools.traffic_scenarios` drive few road shapes. This tool takes any CommonRoad
map (e.g. the INTERACTION, inD, exiD, rounD, MONA and SinD maps that commonroad-dataset-converter ships) and
writes, for up to `--routes` routes per map (a lanelet and its successors, 60-160 m of centre line), the
ego starting on the route at `--speed` m/s with its goal near the route's end within 40 s (DURATION), and one of:

- `lead`: a car 25 m ahead on the route at 5 m/s that brakes to rest at t = 4 s for 3 s, then goes on;
- `parked`: a parked car on the route 45 m ahead, 0.9 m right of the lane centre;
- `cross`: a car on another route that crosses the ego's, timed to reach the crossing when the ego would at
  its start speed (only where such a route exists).

Every car follows a given trajectory and does not react to the ego, as recorded traffic does not.

    python -m tools.map_scenarios OUT_DIR MAP.xml [MAP.xml ...]
    fcp bench commonroad --scenarios OUT_DIR --planners fcp --json
"""

from __future__ import annotations

import argparse
import re
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from common.frenet import wrap_angle
from tools.traffic_scenarios import parked_car, trajectory_obstacle, write_problem

DURATION = 40.0  # [s] scenario length: a 160 m route at 4 m/s, behind a lead car that stops
MIN_ROUTE, MAX_ROUTE = 60.0, 160.0  # [m] route length
START = 5.0  # [m] the ego's start along its route
MAX_TURN = 0.75 * np.pi  # [rad] between two segments of a route's centre line, beyond which it folds back


@dataclass(frozen=True)
class Route:
    """A chain of lanelets and its centre line `xy` [m], `arc` [m] its arc length."""

    lanelets: tuple[int, ...]
    xy: np.ndarray
    arc: np.ndarray

    def at(self, s: float) -> tuple[np.ndarray, float]:
        """Position [m] and heading [rad] at arc length `s` [m] (clamped to the route)."""
        s = float(np.clip(s, 0.0, self.arc[-1]))
        x, y = np.interp(s, self.arc, self.xy[:, 0]), np.interp(s, self.arc, self.xy[:, 1])
        k = int(np.clip(np.searchsorted(self.arc, s), 1, len(self.arc) - 1))
        d = self.xy[k] - self.xy[k - 1]
        return np.array([x, y]), float(np.arctan2(d[1], d[0]))

    def along(self, s: np.ndarray) -> np.ndarray:
        """Positions [m] at arc lengths `s` [m], beyond the end straight on."""
        _, yaw = self.at(self.arc[-1])
        inside = np.clip(s, 0.0, self.arc[-1])
        xy = np.c_[np.interp(inside, self.arc, self.xy[:, 0]), np.interp(inside, self.arc, self.xy[:, 1])]
        beyond = np.maximum(s - self.arc[-1], 0.0)
        return xy + np.c_[beyond * np.cos(yaw), beyond * np.sin(yaw)]


def routes(network: Any) -> list[Route]:
    """Every route from a lanelet along its first successors, MIN_ROUTE to MAX_ROUTE long, by start lanelet id."""
    out = []
    for start in sorted(network.lanelets, key=lambda lanelet: lanelet.lanelet_id):
        ids, pts = [start.lanelet_id], [np.asarray(start.center_vertices, dtype=float)]
        length = _length(pts[0])
        while length < MAX_ROUTE:
            nxt = [i for i in network.find_lanelet_by_id(ids[-1]).successor if i not in ids]
            if not nxt:
                break
            ids.append(min(nxt))
            pts.append(np.asarray(network.find_lanelet_by_id(ids[-1]).center_vertices, dtype=float)[1:])
            length += _length(np.vstack([pts[-2][-1:], pts[-1]]))
        if length >= MIN_ROUTE:
            xy = np.vstack(pts)
            keep = np.r_[True, np.linalg.norm(np.diff(xy, axis=0), axis=1) > 1e-6]
            xy = xy[keep]
            if _folds(xy):
                continue
            out.append(Route(tuple(ids), xy, np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))]))
    return out


def _folds(xy: np.ndarray) -> bool:
    """Whether the centre line turns back on itself somewhere (more than MAX_TURN between two segments): some
    maps chain a lanelet to a successor that starts where it ends but runs back, and a car along such a route
    would reverse on the spot into whatever follows it."""
    seg = np.diff(xy, axis=0)
    heading = np.arctan2(seg[:, 1], seg[:, 0])
    turn = np.abs(wrap_angle(np.diff(heading)))
    return bool((turn > MAX_TURN).any())


def _steps(dt: float) -> int:
    return round(DURATION / dt)


def _length(xy: np.ndarray) -> float:
    return float(np.sum(np.linalg.norm(np.diff(xy, axis=0), axis=1)))


def crossing(a: Route, b: Route) -> tuple[float, float] | None:
    """Arc lengths [m] along `a` and `b` of the first point where their centre lines cross, if they do."""
    for i in range(len(a.xy) - 1):
        p, r = a.xy[i], a.xy[i + 1] - a.xy[i]
        q, s = b.xy[:-1], b.xy[1:] - b.xy[:-1]
        den = r[0] * s[:, 1] - r[1] * s[:, 0]
        ok = np.abs(den) > 1e-9
        qp = q - p
        t = np.where(ok, (qp[:, 0] * s[:, 1] - qp[:, 1] * s[:, 0]) / np.where(ok, den, 1.0), -1.0)
        u = np.where(ok, (qp[:, 0] * r[1] - qp[:, 1] * r[0]) / np.where(ok, den, 1.0), -1.0)
        hit = np.flatnonzero(ok & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1))
        if hit.size:
            j = int(hit[0])
            return float(a.arc[i] + t[j] * np.linalg.norm(r)), float(b.arc[j] + u[j] * np.linalg.norm(s[j]))
    return None


Traffic = Callable[[Any], None]
"""Adds a variant's traffic to a CommonRoad scenario."""


def scenarios(cr: Any, n_routes: int, speed: float) -> list[tuple[str, Traffic, Route]]:
    """(variant name, how to add its traffic, the ego's route) for up to `n_routes` routes spread over the map."""
    found = routes(cr.lanelet_network)
    if not found:
        return []
    picked = [found[i] for i in sorted(set(np.linspace(0, len(found) - 1, n_routes).round().astype(int)))]
    t = cr.dt * np.arange(_steps(cr.dt) + 1)
    out: list[tuple[str, Traffic, Route]] = []
    for k, ego in enumerate(picked):
        def lead(sc: Any, ego: Route = ego) -> None:
            v = np.where(t < 4.0, 5.0, np.where(t < 5.0, 5.0 * (5.0 - t), np.where(t < 8.0, 0.0, 5.0)))
            trajectory_obstacle(sc, ego.along(25.0 + np.r_[0.0, np.cumsum(0.5 * (v[1:] + v[:-1]) * cr.dt)]))

        def parked(sc: Any, ego: Route = ego) -> None:
            xy, yaw = ego.at(45.0)
            parked_car(sc, xy + 0.9 * np.array([np.sin(yaw), -np.cos(yaw)]), yaw)

        out += [(f"R{k}lead", lead, ego), (f"R{k}parked", parked, ego)]
        for other in found:
            hit = None if set(other.lanelets) & set(ego.lanelets) else crossing(ego, other)
            if hit is not None and hit[0] > 20.0 and hit[1] > 15.0:
                s_ego, s_other = hit
                v_other = s_other / ((s_ego - START) / speed)  # [m/s] at the crossing when the ego would be
                if 3.0 <= v_other <= 15.0:
                    def cross(sc: Any, other: Route = other, v: float = v_other) -> None:
                        trajectory_obstacle(sc, other.along(v * t))
                    out.append((f"R{k}cross", cross, ego))
                    break
    return out


def write_map(path: Path, out: Path, n_routes: int, speed: float) -> list[Path]:
    """The scenarios of one map file, written into `out`; their paths."""
    from commonroad.common.file_reader import CommonRoadFileReader
    from commonroad.scenario.scenario import Scenario, ScenarioID

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        base, _ = CommonRoadFileReader(str(path)).open()
    country = (str(base.scenario_id.country_id) or "ZAM")[:3]
    map_name = re.sub(r"[^A-Za-z0-9]", "", path.stem.split("_", 1)[-1])  # the file names are unique, the ids not always
    written = []
    for name, traffic, ego in scenarios(base, n_routes, speed):
        cr = Scenario(dt=base.dt, scenario_id=ScenarioID(country_id=country, map_name=f"{map_name}{name}", map_id=1))
        cr.add_objects(base.lanelet_network)
        traffic(cr)
        start, yaw = ego.at(START)
        goal, goal_yaw = ego.at(ego.arc[-1] - 8.0)
        file = out / f"{country}_{map_name}{name}-1_1_T-1.xml"
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            write_problem(file, cr, start, yaw, speed, goal, goal_yaw, (10.0, 3.0), (0, _steps(base.dt)),
                          "fcp tools.map_scenarios")
        written.append(file)
    return written


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tools.map_scenarios", description=__doc__.split("\n")[0])
    parser.add_argument("out", type=Path, help="directory to write the CommonRoad XML files into")
    parser.add_argument("maps", type=Path, nargs="+", help="CommonRoad files whose lanelet networks to drive")
    parser.add_argument("--routes", type=int, default=2, help="routes per map (default 2)")
    parser.add_argument("--speed", type=float, default=8.0, help="the ego's start speed [m/s] (default 8)")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    n = 0
    for m in args.maps:
        n += len(write_map(m, args.out, args.routes, args.speed))
    print(f"{n} scenarios from {len(args.maps)} maps in {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
