"""`fcp replay L.mcap --stage S [--json]`: re-run a stage on logged inputs and diff with its logged outputs;
`fcp replay L.mcap --publish [--stage S]`: put the logged messages back onto Zenoh at their recorded timing."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import zenoh

from cli.commands import UsageError, warn_damage
from common import strict_json, topics
from common.codec import ENCODING
from common.transport import TransportError, ZenohSettings, add_zenoh_args, open_session
from composition.config import PlannerConfig
from nodekit.flags import load_overrides, positive_number
from services.recorder.log import LogError, RecordedLog, read_log
from tools.replay import DEFAULT_TOLERANCE, ReplayError, Stage, recorded_messages, replay


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("replay", help="re-run a stage on logged inputs and diff (or --publish the log onto Zenoh)")
    p.add_argument("log", type=Path, metavar="L.mcap")
    p.add_argument("--stage", choices=[s.value for s in Stage],
                   help="the stage to re-run (with --publish: the stage whose outputs are left out)")
    p.add_argument("--json", action="store_true", help="print the comparison as JSON")
    p.add_argument("--tolerance", type=float, default=DEFAULT_TOLERANCE,
                   help=f"largest |Δ| of any field that still matches (default {DEFAULT_TOLERANCE:g})")
    p.add_argument("--config", type=Path, metavar="FILE",
                   help="JSON of the stage's config, as given to its node with --config")
    p.add_argument("--publish", action="store_true",
                   help="publish the logged data-channel messages at their recorded timing instead")
    p.add_argument("--speed", type=positive_number, default=1.0, help="with --publish: playback speed factor (default 1)")
    add_zenoh_args(p)
    p.set_defaults(namespace=None, run=run_replay)  # namespace: the log's unless given


def run_replay(args: argparse.Namespace) -> int:
    try:
        log = read_log(args.log)
    except LogError as err:
        raise UsageError(str(err)) from None
    if args.publish:
        return _publish(args, log)
    if args.stage is None:
        raise UsageError("--stage is required (or --publish)")
    stage = Stage(args.stage)
    overrides = None
    if args.config is not None:
        model = type(getattr(PlannerConfig(), _CONFIG_FIELD[stage]))
        try:
            overrides = {_CONFIG_FIELD[stage]: load_overrides(args.config, model)}
        except (ValueError, OSError) as err:
            raise UsageError(str(err).splitlines()[0]) from None
    tty = sys.stderr.isatty()

    def progress(i: int, n: int) -> None:
        if tty and (i == n or i % 10 == 0):
            print(f"\rreplay {stage.value}: {i}/{n} cycles", end="\n" if i == n else "", file=sys.stderr, flush=True)

    try:
        result = replay(log, stage, namespace=args.namespace, tolerance=args.tolerance, overrides=overrides,
                        progress=progress)
    except ReplayError as err:
        raise UsageError(str(err)) from None
    warn_damage(args.log, log.warnings())  # after the errors: an exit 2 is one line
    out = result.to_json() | {"file": str(args.log), "complete_file": log.complete, "warnings": log.warnings()}
    if args.json:
        print(strict_json.dumps(out))
    else:
        worst = ", ".join(f"{k} {v:.3g}" for k, v in result.max_abs.items() if v > 0) or "all 0"
        verdict = "match" if result.passed else f"MISMATCH in {len(result.mismatching)} cycles"
        print(f"replay {stage.value} on {args.log}: {result.cycles} cycles compared, {len(result.skipped)} skipped "
              f"(inputs not in the log): {verdict} (tolerance {args.tolerance:g})")
        print(f"  max |Δ| per field: {worst}")
        if result.mismatching:
            print(f"  mismatching cycles: {result.mismatching[:20]}{' …' if len(result.mismatching) > 20 else ''}")
    return 0 if result.passed else 1


_CONFIG_FIELD = {Stage.PERCEPTION: "perception", Stage.DECISION: "decision", Stage.BOUNDS: "bounds",
                 Stage.OPTIMIZER: "optimizer"}


def _publish(args: argparse.Namespace, log: RecordedLog) -> int:
    msgs = list(recorded_messages(log, exclude=args.stage))
    if not msgs:
        raise UsageError(f"{args.log}: no data-channel messages to publish")
    warn_damage(args.log, log.warnings())
    settings = ZenohSettings.from_args(argparse.Namespace(**{**vars(args), "namespace": args.namespace or "ego"}))
    try:
        session = open_session(settings)
    except TransportError as err:
        raise UsageError(str(err)) from None
    encoding, tty = zenoh.Encoding(ENCODING), sys.stderr.isatty()
    keys: set[str] = set()
    sent = 0
    try:
        start, t0 = time.monotonic(), msgs[0].log_time
        for i, m in enumerate(msgs):
            delay = start + (m.log_time - t0) / 1e9 / args.speed - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            key = m.topic
            if args.namespace is not None:  # onto another vehicle namespace
                ch = topics.parse_channel(key)
                assert ch is not None  # recorded_messages yields data-channel messages only
                key = topics.channel(args.namespace, ch.channel)
            session.put(key, m.data, encoding=encoding)
            keys.add(key)
            sent += 1
            if tty and i % 200 == 0:
                print(f"\rpublished {i + 1}/{len(msgs)}", end="", file=sys.stderr, flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        session.close()
    if tty:
        print(file=sys.stderr)
    print(f"published {sent} of {len(msgs)} messages on {len(keys)} keys in {time.monotonic() - start:.1f} s"
          + (f" (without the {args.stage} outputs)" if args.stage else ""))
    return 0
