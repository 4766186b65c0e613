"""Vehicle bridge node: the simulated car and world on Zenoh (backend `sim`), or a MuSHR car (`mushr`).

Publishes the route, the vehicle state and perception frames, applies Commands. The `sim` backend drives the
scenario under `--clock sim` (lockstep: the bridge owns simulated time, each step once every stage answered)
or `--clock wall` (real time × `--time-scale`): services/vehicle_bridge/sim_node.py. The `mushr` backend,
always on the wall clock, is services/vehicle_bridge/mushr_node.py.
"""

from __future__ import annotations

from collections.abc import Callable

from common.transport import ServiceRuntime
from nodekit.serving import serve
from nodekit.threads import start_loop
from services.vehicle_bridge import flags
from services.vehicle_bridge.config import MushrConfig
from services.vehicle_bridge.mushr_node import serve_mushr
from services.vehicle_bridge.outputs import SERVICE
from services.vehicle_bridge.profiles import MUSHR
from services.vehicle_bridge.sim_node import LockstepBridge, WallBridge
from simulation.drive import Drive, DriveConfig


def main(argv: list[str] | None = None) -> int:
    parser = flags.parser(__doc__.splitlines()[0])
    args = parser.parse_args(argv)
    config, scenario = flags.load(args, parser)
    if isinstance(config, MushrConfig):
        return serve_mushr(parser, args, scenario, MUSHR, config)
    bridge = LockstepBridge if args.clock == "sim" else WallBridge

    def build(rt: ServiceRuntime, _: dict[str, object]) -> LockstepBridge | WallBridge:
        return bridge(rt, Drive(scenario, seed=args.seed, sim=config, config=DriveConfig(prediction=args.prediction)),
                      args)

    def start(rt: ServiceRuntime, node: LockstepBridge | WallBridge) -> Callable[[], None]:
        return start_loop(node.loop, f"{SERVICE}-loop", then=node.wait_end)

    return serve(SERVICE, parser, args, build, on_start=start, config=config)
