"""A node's life: open the runtime, build the node, serve until a signal; end with the supervisor."""

from __future__ import annotations

import argparse
import ctypes
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from typing import TypeVar

from pydantic import BaseModel, ValidationError

from common import heap, topics
from common.transport import ServiceRuntime, TransportError, ZenohSettings
from nodekit.flags import load_overrides

N = TypeVar("N")  # a service's node object

#: Called after the runtime started with (runtime, node); may return a cleanup run at shutdown.
Starter = Callable[[ServiceRuntime, N], Callable[[], None] | None]


PARENT_ENV = "FCP_PARENT_PID"  # set by the supervisor for its children: they end when it dies


_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def die_with_parent(grace: float = 10.0) -> None:
    """End with the supervisor: SIGTERM when the process in $FCP_PARENT_PID dies, even by SIGKILL (Linux
    PR_SET_PDEATHSIG, so a killed `fcp run` leaves no service behind); exit at once if it is gone already.
    A watchdog thread backs the signal up (a shutdown that hangs on the dead router, a signal not seen):
    once the parent is gone it sends SIGTERM itself and, after `grace` [s], exits hard."""
    parent = os.environ.pop(PARENT_ENV, "")  # popped: not inherited by what this process starts
    if not parent.isdigit():
        return
    if sys.platform.startswith("linux"):
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
    if os.getppid() != int(parent):  # it died before prctl took effect
        sys.exit(0)

    def watch() -> None:
        while os.getppid() == int(parent):
            time.sleep(0.5)
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(grace)
        os._exit(1)

    threading.Thread(target=watch, name="parent-watchdog", daemon=True).start()


def serve(service: str, parser: argparse.ArgumentParser, args: argparse.Namespace,
          build: Callable[[ServiceRuntime, dict[str, object]], N],
          config_model: type[BaseModel] | None = None, on_start: Starter[N] | None = None,
          config: BaseModel | None = None) -> int:
    """Open the runtime, build the node, serve until SIGINT/SIGTERM.

    Bad flags or --config → parser.error (exit 2); a transport failure → one line, exit 1.
    Prints `ready <service> <instance>` once the node is live (the supervisor may read it).
    """
    die_with_parent()
    try:
        settings = ZenohSettings.from_args(args)
        if args.instance is not None:
            topics.chunk(args.instance, "instance")
        overrides = load_overrides(getattr(args, "config", None), config_model) if config_model else {}
    except (ValidationError, ValueError, OSError) as err:
        parser.error(str(err).splitlines()[0])
    try:
        with ServiceRuntime(service, settings, instance=args.instance, config=config) as rt:
            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, rt.stop_on_signal)
            node = build(rt, overrides)
            heap.settle()  # the node and its modules are built: no full collection rescans them in a cycle
            rt.start()
            cleanup = on_start(rt, node) if on_start else None
            print(f"ready {service} {rt.instance}", flush=True)
            try:
                rt.spin()
            finally:
                if cleanup:
                    cleanup()
    except TransportError as err:
        print(f"fcp service {service}: {err}", file=sys.stderr)
        return 1
    return 0
