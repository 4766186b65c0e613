"""`fcp inspect L.mcap [--json] [--plot P.png]`: what a recorded log holds."""

from __future__ import annotations

import argparse
from pathlib import Path

from cli.commands import UsageError, warn_damage
from common import strict_json
from services.recorder.log import LogError, read_log
from services.recorder.summary import describe, plot_summary, summarize


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("inspect", help="channels, counts, rates, cycles and end-to-end latency of an MCAP log")
    p.add_argument("log", type=Path, metavar="L.mcap")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--plot", type=Path, metavar="P.png", help="figure: path and corridor over time, latency histogram")
    p.set_defaults(run=run_inspect)


def run_inspect(args: argparse.Namespace) -> int:
    try:
        log = read_log(args.log)
    except LogError as err:
        raise UsageError(str(err)) from None
    summary = summarize(log)
    warn_damage(args.log, summary.warnings)
    if args.plot:
        plot_summary(log, summary, args.plot)
    if args.json:
        print(strict_json.dumps(summary.to_json()))
    else:
        print(describe(summary))
        if args.plot:
            print(f"wrote {args.plot}")
    return 0
