"""`fcp record L.mcap`: every fcp/** message into an MCAP file until Ctrl-C (the recorder service, in process)."""

from __future__ import annotations

import argparse
from pathlib import Path

from common.transport import add_zenoh_args
from services.recorder import node as recorder
from services.recorder.config import RecorderConfig
from services.recorder.flags import add_arguments


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("record", help="record every fcp/** message into an MCAP file (Ctrl-C finishes it)")
    add_zenoh_args(p)
    p.add_argument("--instance", metavar="ID", default=None, help="instance id (default: <host>-<pid>)")
    p.add_argument("--config", type=Path, metavar="FILE", default=None,
                   help=f"JSON of {RecorderConfig.__name__} (compression, flush period, scene)")
    add_arguments(p)
    p.set_defaults(run=lambda args: recorder.run(args, p))
