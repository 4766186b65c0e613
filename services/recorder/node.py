"""Recorder node: every message on `fcp/**` into an MCAP file (DESIGN §3, §4 `fcp record`), and/or
the viewer channels (scene, telemetry) live over the Foxglove WebSocket protocol (`--foxglove PORT`).

Samples are queued, never superseded (`subscribe_raw`), each stamped at receipt; the core maps
them to channels and scene updates, this module writes them. Chunks are zstd-compressed and
closed and flushed at least every `flush_period` (0.5 s), so a SIGKILL loses at most about that
much; SIGINT/SIGTERM drain the queue and finish the file (summary, indexes, statistics).
The admin queryable `recorded` answers the per-key counts.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from pathlib import Path

from common import topics
from common.transport import AdminRequest, RawSample, ServiceRuntime
from runtime.node_common import node_parser, serve
from services.recorder.config import RecorderConfig
from services.recorder.core import RecorderCore
from services.recorder.live import LiveView
from services.recorder.log import LogWriter
from services.recorder.scene import SCENE_ROOT, view_channels

NAME = "recorder"


class RecorderNode:
    def __init__(self, rt: ServiceRuntime, out: Path | None, config: RecorderConfig, live: LiveView | None = None):
        self.rt, self.out, self.config, self.live = rt, out, config, live
        self.core = RecorderCore(config)
        self.file = None if out is None else open(out, "wb")  # noqa: SIM115 — closed by finish()
        self.writer = None if self.file is None else LogWriter(self.file, chunk_size=config.chunk_size,
                                                               compression=config.compression,
                                                               run={"run_id": rt.run_id, "namespace": rt.namespace})
        self.dirty = False
        self.flushed = time.monotonic()
        self.finished = False
        rt.config = config
        rt.subscribe_raw(topics.ALL_FCP, self.on_sample, maxlen=config.queue)
        rt.add_admin("recorded", self.on_recorded)
        notes = [] if out is None else [f"recording {out}"]
        if live is not None:
            for m in view_channels(rt.namespace):
                live.advertise(self.core.channels.view(m))
            notes.append(f"foxglove live view on port {live.port}")
        rt.set_stats(notes=notes)

    # -- worker thread ----------------------------------------------------------------------
    def on_sample(self, raw: RawSample) -> None:
        if self.finished:
            return
        for entry in self.core.ingest(raw.key, raw.payload, raw.arrival_ns):
            if self.writer is not None:
                self.writer.write(entry)
            if self.live is not None and entry.channel.topic.startswith(SCENE_ROOT + "/"):
                self.live.log(entry)
        self.dirty = self.writer is not None
        if time.monotonic() - self.flushed >= self.config.flush_period:
            self.flush()

    def flush(self) -> None:
        """Close the chunk in progress and hand everything to the OS (survives a killed process)."""
        if self.dirty and not self.finished and self.writer is not None:
            self.writer.flush()
            self.dirty = False
        self.flushed = time.monotonic()

    def finish(self) -> None:
        if self.finished:
            return
        self.finished = True
        if self.live is not None:
            self.live.close()
        if self.writer is not None:
            self.writer.finish()
            self.file.close()

    def on_recorded(self, _: AdminRequest) -> dict:
        t = self.core.tally
        return {"file": None if self.out is None else str(self.out), "recorded": dict(t.recorded),
                "rejected": dict(t.rejected), "scene": t.scene,
                "finished": self.finished}

    def summary(self) -> str:
        t = self.core.tally
        where = f"to {self.out}" if self.out is not None else "live only, no file"
        return (f"recorded {sum(t.recorded.values())} messages on {len(t.recorded)} keys "
                f"({sum(t.rejected.values())} rejected, {t.scene} viewer messages) {where}")


def _start(rt: ServiceRuntime, node: RecorderNode):
    """Flush timer; at shutdown drain the queue, then finish the file on the worker."""
    stop = threading.Event()
    progress = sys.stderr.isatty()

    def timer() -> None:
        last_report = time.monotonic()
        while not stop.wait(node.config.flush_period / 2):
            rt.call_soon(lambda: node.flush() if time.monotonic() - node.flushed >= node.config.flush_period / 2
                         else None)
            if progress and time.monotonic() - last_report >= 2.0:
                last_report = time.monotonic()
                print(f"\r{node.summary()}", end="", file=sys.stderr, flush=True)

    thread = threading.Thread(target=timer, name=f"{NAME}-flush", daemon=True)
    thread.start()

    def cleanup() -> None:
        stop.set()
        thread.join(timeout=2.0)
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and any(s.parked for s in rt.subscription_stats().values()):
            time.sleep(0.01)
        done = threading.Event()
        rt.call_soon(lambda: (node.finish(), done.set()))
        if not done.wait(10.0):
            rt.log.warning("worker busy at shutdown: finishing %s from the main thread", node.out)
            node.finish()
        if progress:
            print(file=sys.stderr)
        print(node.summary(), flush=True)

    return cleanup


def add_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The recorder's own arguments (besides the Zenoh flags, --instance and --config)."""
    p.add_argument("output", type=Path, metavar="L.mcap", nargs="?", default=None,
                   help="MCAP file to write (replaced if it exists); optional with --foxglove")
    p.add_argument("--foxglove", type=int, metavar="PORT", default=None,
                   help="also serve the scene and telemetry live over the Foxglove WebSocket protocol on PORT "
                   "(0: any free port)")
    p.add_argument("--foxglove-host", default="127.0.0.1", metavar="HOST",
                   help="interface of the live view (default localhost only)")
    p.add_argument("--numbered", action="store_true",
                   help="if L.mcap exists, write the first free L.1.mcap, L.2.mcap, … instead: a restarted "
                   "recorder keeps what its predecessor wrote")
    return p


def numbered(path: Path) -> Path:
    """`path` if free, else the first free `<stem>.<i><suffix>`, i = 1, 2, …"""
    i = 0
    out = path
    while out.exists():
        i += 1
        out = path.with_name(f"{path.stem}.{i}{path.suffix}")
    return out


def run(args: argparse.Namespace, p: argparse.ArgumentParser) -> int:
    """Record until SIGINT/SIGTERM (what `fcp service recorder` and `fcp record` run)."""
    if args.output is None and args.foxglove is None:
        p.error("give L.mcap, --foxglove PORT, or both")
    if args.output is not None and not args.output.parent.is_dir():
        p.error(f"{args.output}: folder {args.output.parent} does not exist")
    if args.output is not None and getattr(args, "numbered", False):
        args.output = numbered(args.output)

    def build(rt: ServiceRuntime, overrides: dict[str, object]) -> RecorderNode:
        config = RecorderConfig.model_validate(overrides)
        live = None
        if args.foxglove is not None:
            try:
                live = LiveView(args.foxglove_host, args.foxglove)
            except RuntimeError as err:  # the SDK's error for a port in use
                p.error(f"--foxglove {args.foxglove}: {err}")
            print(f"foxglove live view on ws://{args.foxglove_host}:{live.port}", flush=True)
        return RecorderNode(rt, args.output, config, live)

    return serve(NAME, p, args, build, RecorderConfig, on_start=_start)


def main(argv: list[str] | None = None) -> int:
    p = add_arguments(node_parser(NAME, "FCP recorder: every fcp/** message into an MCAP file", RecorderConfig))
    return run(p.parse_args(argv), p)
