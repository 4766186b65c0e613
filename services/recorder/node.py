"""Recorder node: every message on `fcp/**` into an MCAP file (DESIGN §3, §4 `fcp record`), and/or the viewer
channels (scene, telemetry) live over the Foxglove WebSocket protocol (`--foxglove PORT`). Samples are queued,
never superseded, each stamped at receipt, and flushed at least every `flush_period` (services/recorder/cycle.py):
a SIGKILL loses at most about that; SIGINT/SIGTERM drain the queue and finish the file. Admin: `recorded`.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path

from common import topics
from common.transport import AdminRequest, RawSample, ServiceRuntime
from nodekit.flags import node_parser
from nodekit.serving import serve
from nodekit.threads import drain, on_worker, start_timer
from services.recorder.config import RecorderConfig
from services.recorder.core import RecorderCore
from services.recorder.cycle import FlushClock
from services.recorder.flags import add_arguments, check_output, live_view
from services.recorder.live import LiveView
from services.recorder.log import LogWriter
from services.recorder.scene import view_channels

NAME = "recorder"


class RecorderNode:
    def __init__(self, rt: ServiceRuntime, out: Path | None, config: RecorderConfig, live: LiveView | None = None):
        self.rt, self.out, self.config, self.live = rt, out, config, live
        self.core = RecorderCore(config)
        self.file = None if out is None else open(out, "wb")  # noqa: SIM115 — closed by finish()
        run = {"run_id": rt.run_id, "namespace": rt.namespace}  # the MCAP metadata record fcp.run
        self.writer = None if self.file is None else LogWriter(self.file, config.chunk_size, config.compression, run)
        self.clock = FlushClock(config.flush_period, time.monotonic())
        self.finished = False
        rt.config = config
        rt.subscribe_raw(topics.ALL_FCP, self.on_sample, maxlen=config.queue)
        rt.add_admin("recorded", self.on_recorded)
        notes = [] if out is None else [f"recording {out}"]
        if live is not None:  # its channels advertised before any data, and the run's controls
            live.attach(rt, [self.core.channels.view(m) for m in view_channels(rt.namespace)])
            notes.append(f"foxglove live view on port {live.port}")
        rt.set_stats(notes=notes, ready=True)

    def on_sample(self, raw: RawSample) -> None:
        if self.finished:
            return
        entries = self.core.ingest(raw.key, raw.payload, raw.arrival_ns)
        if self.writer is not None:
            for entry in entries:
                self.writer.write(entry)
        if self.live is not None:
            self.live.feed(raw.key, entries)
        if self.writer is not None and self.clock.wrote(time.monotonic()):
            self.flush()

    def on_timer(self, progress: bool) -> None:
        now = time.monotonic()
        if self.clock.timer_due(now):
            self.flush()
        if progress and self.clock.progress_due(now):
            print(f"\r{self.summary()}", end="", file=sys.stderr, flush=True)

    def flush(self) -> None:
        """Close the chunk in progress and hand everything to the OS (survives a killed process)."""
        if self.clock.flushed(time.monotonic()) and not self.finished and self.writer is not None:
            self.writer.flush()

    def finish(self) -> None:
        if self.finished:
            return
        self.finished = True  # the worker's last sample, if any, is dropped from here on
        if self.live is not None:
            self.live.close()
        if self.writer is not None and self.file is not None:
            self.writer.finish()
            self.file.close()

    def on_recorded(self, _: AdminRequest) -> dict[str, object]:
        return self.core.tally.answer(None if self.out is None else str(self.out), self.finished)

    def summary(self) -> str:
        return self.core.tally.summary(None if self.out is None else str(self.out))


def _start(rt: ServiceRuntime, node: RecorderNode) -> Callable[[], None]:
    """Flush timer; at shutdown drain the queue, then finish the file on the worker."""
    progress = sys.stderr.isatty()
    stop_timer = start_timer(rt, node.config.flush_period / 2, lambda: node.on_timer(progress), f"{NAME}-flush")

    def cleanup() -> None:
        stop_timer()
        drain(rt, timeout=5.0)
        if not on_worker(rt, node.finish, timeout=10.0):
            rt.log.warning("worker busy at shutdown: finishing %s from the main thread", node.out)
            node.finish()
        if progress:
            print(file=sys.stderr)
        print(node.summary(), flush=True)

    return cleanup


def run(args: argparse.Namespace, p: argparse.ArgumentParser) -> int:
    """Record until SIGINT/SIGTERM (what `fcp service recorder` and `fcp record` run)."""
    check_output(args, p)

    def build(rt: ServiceRuntime, overrides: dict[str, object]) -> RecorderNode:
        return RecorderNode(rt, args.output, RecorderConfig.model_validate(overrides), live_view(args, p))

    return serve(NAME, p, args, build, RecorderConfig, on_start=_start)


def main(argv: list[str] | None = None) -> int:
    p = add_arguments(node_parser(NAME, "FCP recorder: every fcp/** message into an MCAP file", RecorderConfig))
    return run(p.parse_args(argv), p)
