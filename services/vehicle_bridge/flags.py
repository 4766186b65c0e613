"""The vehicle bridge's command line (both backends) and its backend config: flags, then `--config FILE`."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from pydantic import ValidationError

from common import topics
from common.scenario import Scenario, ScenarioError, load_scenario
from nodekit.flags import node_parser, positive_number
from services.vehicle_bridge.config import MushrConfig
from services.vehicle_bridge.lockstep import STAGES
from services.vehicle_bridge.mushr import PoseSource, RosVersion, ros_name
from services.vehicle_bridge.outputs import SERVICE
from services.vehicle_bridge.profiles import MUSHR
from simulation.config import SimConfig


def parser(description: str) -> argparse.ArgumentParser:
    p = node_parser(SERVICE, description)
    p.add_argument("--bridge", choices=("sim", "mushr"), default="sim", help="backend (default: sim)")
    p.add_argument("--scenario", type=Path, required=True, metavar="FILE", help="scenario JSON")
    p.add_argument("--clock", choices=("sim", "wall"), default=None,
                   help="sim: lockstep, the bridge owns simulated time and steps once every stage answered (the "
                   "drive is `fcp sim`'s, whatever the load); wall: real time, deadlines can be missed (default: sim "
                   "for the sim backend; the mushr backend is always wall)")
    p.add_argument("--time-scale", type=positive_number, default=None, metavar="X",
                   help="wall clock: simulated seconds per wall second (default 1); sim clock: at most that many "
                   "(default: as fast as the stages answer)")
    p.add_argument("--guard", type=positive_number, default=30.0, metavar="S",
                   help="sim clock: a stage that does not answer a step within this many wall seconds ends the "
                   "drive with an error naming it (default 30)")
    p.add_argument("--pause-at", type=_pause_time, default=None, metavar="T",
                   help="sim clock: pause at the first frame step at or after T [s] of simulated time, until the "
                   "admin `clock` query resumes (a swap between two cycles); empty: none (compose's default)")
    p.add_argument("--lockstep-stages", type=_service_list, default=list(STAGES), metavar="A,B",
                   help=f"sim clock: the services that must be ready before the first step (default "
                   f"{','.join(STAGES)}; add recorder so it records from the first message)")
    p.add_argument("--seed", type=int, default=None, help="seed of the world and perception noise "
                   "(default: the scenario's)")
    p.add_argument("--prediction", choices=("cv", "recorded"), default="cv",
                   help="sim: recorded sends each obstacle's given future with every frame (the Data Processor "
                   "predicts along it); cv: none, constant velocity (default cv)")
    p.add_argument("--report", type=Path, default=None, metavar="R.json", help="write the run report here")
    p.add_argument("--plot", type=Path, default=None, metavar="P.png", help="write the run figure here")
    p.add_argument("--start-timeout", type=positive_number, default=30.0, metavar="S",
                   help="start the world after this long without a command that follows a path [s] (default 30)")
    p.add_argument("--config", type=Path, default=None, metavar="FILE",
                   help="SimConfig JSON (sim), MushrConfig JSON (mushr)")
    m = p.add_argument_group("mushr backend")
    m.add_argument("--ros", choices=[v.value for v in RosVersion], default="1",
                   help="1: zenoh-bridge-ros1 keys, ROS 1 payloads; 2: zenoh-bridge-ros2dds keys, CDR (default 1)")
    m.add_argument("--car-name", type=_ros_name, default="car", help="the ego car's ROS name (default car)")
    m.add_argument("--obstacle-cars", type=_car_list, default=[], metavar="car2,car3",
                   help="other cars whose poses are the obstacles")
    m.add_argument("--pose-source", choices=[p.value for p in PoseSource], default="particle_filter",
                   help="particle_filter/inferred_pose (the car) or car_pose (mushr_sim)")
    m.add_argument("--ros-bridge-namespace", default=None, metavar="NS",
                   help="the car bridge's namespace (default: * for ROS 1, none for ROS 2)")
    return p


def load(args: argparse.Namespace, p: argparse.ArgumentParser) -> tuple[SimConfig | MushrConfig | None, Scenario]:
    """The backend's config — its defaults (the MuSHR's scaled to the car), then the fields `--config` sets;
    None for the sim backend without `--config` (the world's own defaults for the scenario) — and the scenario;
    a bad file or flag combination exits 2 with one line. Sets `args.clock` to the backend's default."""
    model: type[SimConfig | MushrConfig] = MushrConfig if args.bridge == "mushr" else SimConfig
    if args.bridge == "mushr" and args.clock == "sim":
        p.error("--clock sim: the mushr backend drives a real car, on the wall clock")
    args.clock = args.clock or ("wall" if args.bridge == "mushr" else "sim")
    if args.clock == "wall" and args.pause_at is not None:  # compose passes an empty one: none
        p.error("--pause-at: only under --clock sim")
    config: SimConfig | MushrConfig | None = None if args.bridge == "sim" else MushrConfig().scaled(MUSHR.vehicle.scale)
    if args.config is not None:
        try:
            base = config.model_dump() if config is not None else {}
            config = model.model_validate({**base, **json.loads(args.config.read_text())})
        except (OSError, ValueError, TypeError, ValidationError) as err:
            p.error(f"--config {args.config}: {str(err).splitlines()[0]}")
    if args.bridge == "mushr" and args.car_name in args.obstacle_cars:
        p.error(f"--obstacle-cars lists the ego car {args.car_name!r}")
    try:
        return config, load_scenario(args.scenario)
    except ScenarioError as err:
        p.exit(2, f"fcp service {SERVICE}: {err}\n")


def non_negative(text: str) -> float:
    """argparse type: a finite number ≥ 0."""
    v = float(text)
    if not math.isfinite(v) or v < 0.0:
        raise argparse.ArgumentTypeError(f"must be a number ≥ 0, got {text}")
    return v


def _pause_time(text: str) -> float | None:
    return None if not text.strip() else non_negative(text)


def _service_list(text: str) -> list[str]:
    try:
        return [topics.chunk(n.strip(), "service") for n in text.split(",") if n.strip()]
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def _ros_name(text: str) -> str:
    try:
        return ros_name(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def _car_list(text: str) -> list[str]:
    names = [_ros_name(n.strip()) for n in text.split(",") if n.strip()]
    if len(set(names)) != len(names):
        raise argparse.ArgumentTypeError(f"repeated car name in {text!r}")
    return names
