"""The vehicle bridge's command line (both backends) and its backend config: flags, then `--config FILE`."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from pydantic import ValidationError

from common.scenario import Scenario, ScenarioError, load_scenario
from runtime.node_common import node_parser, positive
from services.vehicle_bridge.config import MushrConfig, SimConfig
from services.vehicle_bridge.mushr import PoseSource, RosVersion, ros_name
from services.vehicle_bridge.outputs import SERVICE
from services.vehicle_bridge.profiles import MUSHR


def parser(description: str) -> argparse.ArgumentParser:
    p = node_parser(SERVICE, description)
    p.add_argument("--bridge", choices=("sim", "mushr"), default="sim", help="backend (default: sim)")
    p.add_argument("--scenario", type=Path, required=True, metavar="FILE", help="scenario JSON")
    p.add_argument("--time-scale", type=positive, default=1.0, metavar="X",
                   help="simulated seconds per wall second (default 1.0)")
    p.add_argument("--seed", type=int, default=None, help="seed of the world and perception noise "
                   "(default: the scenario's)")
    p.add_argument("--report", type=Path, default=None, metavar="R.json", help="write the run report here")
    p.add_argument("--plot", type=Path, default=None, metavar="P.png", help="write the run figure here")
    p.add_argument("--start-timeout", type=positive, default=30.0, metavar="S",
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


def load(args: argparse.Namespace, p: argparse.ArgumentParser) -> tuple[SimConfig | MushrConfig, Scenario]:
    """The backend's config — its defaults (the MuSHR's scaled to the car), then the fields `--config` sets —
    and the scenario; a bad file or flag combination exits 2 with one line."""
    model: type[SimConfig | MushrConfig] = MushrConfig if args.bridge == "mushr" else SimConfig
    config = model() if args.bridge == "sim" else MushrConfig().scaled(MUSHR.vehicle.scale)
    if args.config is not None:
        try:
            config = model.model_validate({**config.model_dump(), **json.loads(args.config.read_text())})
        except (OSError, ValueError, TypeError, ValidationError) as err:
            p.error(f"--config {args.config}: {str(err).splitlines()[0]}")
    if args.bridge == "mushr" and args.car_name in args.obstacle_cars:
        p.error(f"--obstacle-cars lists the ego car {args.car_name!r}")
    try:
        return config, load_scenario(args.scenario)
    except ScenarioError as err:
        p.exit(2, f"fcp service {SERVICE}: {err}\n")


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
