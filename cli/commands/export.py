"""`fcp export L.mcap --foxglove OUT.mcap`: a copy of a recorded log in which every channel decodes in Foxglove."""

from __future__ import annotations

import argparse
from pathlib import Path

from cli.commands import UsageError
from services.recorder.export import SchemaError, export_foxglove
from services.recorder.log import LogError


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("export", help="copy an MCAP log into a form other tools decode (every channel as json "
                       "with Foxglove-parsable schemas; the scene as recorded)")
    p.add_argument("log", type=Path, metavar="L.mcap")
    p.add_argument("--foxglove", type=Path, metavar="OUT.mcap", required=True,
                   help="write the Foxglove-viewable copy here (replaced if it exists)")
    p.set_defaults(run=run_export)


def run_export(args: argparse.Namespace) -> int:
    if args.foxglove.resolve() == args.log.resolve():
        raise UsageError(f"{args.foxglove}: would overwrite the log it copies")
    if not args.foxglove.parent.is_dir():
        raise UsageError(f"{args.foxglove}: folder {args.foxglove.parent} does not exist")
    try:
        result = export_foxglove(args.log, args.foxglove)
    except (LogError, SchemaError) as err:
        args.foxglove.unlink(missing_ok=True)
        raise UsageError(str(err)) from None
    print(result.describe())
    print(f"wrote {args.foxglove}")
    return 0
