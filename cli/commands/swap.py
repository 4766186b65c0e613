"""`fcp swap decision POLICY [--replace]`: switch the decision policy live, or hand over to a new governor.

Without --replace every running governor switches from its next cycle; with --replace the running
supervisor starts a new governor with POLICY under its supervision (detached, and said so, where none
answers), it takes over and the old one is stopped. The swaps themselves are remote/swap.py's.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from cli.commands import UsageError
from common import strict_json
from common.transport import TransportError, ZenohSettings, add_zenoh_args, open_session
from remote.swap import SERVICE, replace_governor, switch_policy
from remote.swap_report import swap_lines


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("swap", help="switch the decision policy live, or hand over to a new governor process")
    p.add_argument("service", choices=(SERVICE,), help="the service to swap (decision)")
    p.add_argument("policy", help="decision policy: cost, risk, hysteresis")
    p.add_argument("--replace", action="store_true",
                   help="start a new governor process with POLICY, hand over to it and stop the old one")
    p.add_argument("--log", type=Path, metavar="FILE",
                   help="--replace without a supervisor: the new process's log (default: a temp file)")
    p.add_argument("--timeout", type=float, default=30.0, metavar="S", help="give up after this long [s]")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    add_zenoh_args(p)
    p.set_defaults(run=run_swap)


def run_swap(args: argparse.Namespace) -> int:
    try:
        settings = ZenohSettings.from_args(args)
    except ValueError as err:
        raise UsageError(str(err).splitlines()[0]) from None
    try:
        session = open_session(settings)
    except TransportError as err:
        raise UsageError(str(err)) from None

    def progress(text: str) -> None:
        if not args.json:
            print(text, file=sys.stderr, flush=True)

    def notice(text: str) -> None:
        print(text, file=sys.stderr, flush=True)

    try:
        if args.replace:
            result = replace_governor(session, settings, args.policy, args.timeout, args.log, progress, notice)
        else:
            result = switch_policy(session, settings.namespace, args.policy, args.timeout, settings.run_id)
    finally:
        session.close()
    print(strict_json.dumps(result) if args.json else "\n".join(swap_lines(result)))
    return 0
