"""The recorder's own command line (shared by `fcp service recorder` and `fcp record`) and its output name."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from services.recorder.live import LiveView


def add_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The recorder's own arguments (besides the Zenoh flags, --instance and --config)."""
    p.add_argument("output", type=Path, metavar="L.mcap", nargs="?", default=None,
                   help="MCAP file to write (replaced if it exists); optional with --foxglove")
    p.add_argument("--foxglove", type=int, metavar="PORT", default=None,
                   help="also serve the scene and telemetry live over the Foxglove WebSocket protocol on PORT "
                   "(0: any free port), with the run's decision controls (services swap_policy, hand_over; "
                   "parameters)")
    p.add_argument("--foxglove-host", default="127.0.0.1", metavar="HOST",
                   help="interface of the live view (default localhost only)")
    p.add_argument("--numbered", action="store_true",
                   help="if L.mcap exists, write the first free L.1.mcap, L.2.mcap, … instead: a restarted "
                   "recorder keeps what its predecessor wrote")
    return p


def check_output(args: argparse.Namespace, p: argparse.ArgumentParser) -> None:
    """A file, a live view or both; the file's folder must exist; `--numbered` picks a free name."""
    if args.output is None and args.foxglove is None:
        p.error("give L.mcap, --foxglove PORT, or both")
    if args.output is not None and not args.output.parent.is_dir():
        p.error(f"{args.output}: folder {args.output.parent} does not exist")
    if args.output is not None and getattr(args, "numbered", False):
        args.output = numbered(args.output)


def numbered(path: Path) -> Path:
    """`path` if free, else the first free `<stem>.<i><suffix>`, i = 1, 2, …"""
    i = 0
    out = path
    while out.exists():
        i += 1
        out = path.with_name(f"{path.stem}.{i}{path.suffix}")
    return out


def live_view(args: argparse.Namespace, p: argparse.ArgumentParser) -> LiveView | None:
    """The live view `--foxglove PORT` asks for (its address printed), None without it; a port in use is `p.error`."""
    if args.foxglove is None:
        return None
    try:
        live = LiveView(args.foxglove_host, args.foxglove)
    except OSError as err:  # the port is taken, or the host is none of this machine's
        p.error(f"--foxglove {args.foxglove}: {os.strerror(err.errno) if err.errno else err}")
    print(f"foxglove live view on ws://{args.foxglove_host}:{live.port}", flush=True)
    return live
