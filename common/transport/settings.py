"""Zenoh settings shared by every command and service (flags, endpoints, TLS), sessions and routers."""

from __future__ import annotations

import argparse
import json
import logging
import os
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, Self, TypeVar

import zenoh
from pydantic import BaseModel, ConfigDict, Field, field_validator

from common import topics
from common.transport.runs import RUN_ENV

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
#: Batches a link queues for data-priority samples (Zenoh's default: 2). When a process's transmit task is not
#: scheduled for a moment (a loaded machine), a sample finds no free batch, waits wait_before_drop (1 ms) and is
#: dropped; 8 measured: 0 of 16 drives missing a message at the recorder against 3 of 16 (bench/RESULTS.md).
#: Set where no --zenoh-config is given; deploy/zenoh/*.json5 set the same.
TX_QUEUE_DATA = 8
_ENDPOINT = re.compile(r"[a-z][a-z0-9+]*/\S+")

M = TypeVar("M", bound=BaseModel)


class TransportError(RuntimeError):
    """A Zenoh session that cannot be opened; str() is a one-line reason."""


# -- settings and sessions -------------------------------------------------------------
class ZenohSettings(BaseModel):
    """Where and how a process joins the Zenoh network (the shared `--mode/--connect/...` flags)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    mode: Literal["peer", "client", "router"] | None = Field(
        None, description="session mode; None: the config file's, else client"
    )
    connect: tuple[str, ...] = Field(
        (), description=f"endpoints to connect to; empty: the config file's, else {DEFAULT_ENDPOINT} (not for a router)"
    )
    listen: tuple[str, ...] = Field(
        (), description=f"endpoints to listen on; empty: the config file's, else {DEFAULT_ENDPOINT} for a router, "
        "tcp/127.0.0.1:0 for a peer, none for a client"
    )
    config_file: Path | None = Field(None, description="Zenoh JSON5 config; the other flags override it")
    namespace: str = Field(topics.DEFAULT_NAMESPACE, description="vehicle namespace <v> of the keys")
    run_id: str = Field(
        "", description="the run this process belongs to (no unit): stamped on every message it publishes, and "
        "a message of another run is rejected; '' outside any run (a hand-started service), which accepts every run"
    )

    @field_validator("connect", "listen")
    @classmethod
    def _endpoints(cls, eps: tuple[str, ...]) -> tuple[str, ...]:
        for ep in eps:
            if not _ENDPOINT.fullmatch(ep):
                raise ValueError(f"endpoint {ep!r} is not <protocol>/<address>, e.g. {DEFAULT_ENDPOINT}")
        return eps

    @field_validator("namespace")
    @classmethod
    def _namespace(cls, v: str) -> str:
        return topics.chunk(v, "namespace")

    @field_validator("run_id")
    @classmethod
    def _run_id(cls, v: str) -> str:
        return v if v == "" else topics.chunk(v, "run id")

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> Self:
        """From the flags `add_zenoh_args` declared; the run id from `--run-id`, else $FCP_RUN_ID, else none."""
        run_id = getattr(args, "run_id", None)
        return cls(
            mode=args.mode,
            connect=tuple(args.connect or ()),
            listen=tuple(args.listen or ()),
            config_file=args.zenoh_config,
            namespace=args.namespace,
            run_id=os.environ.get(RUN_ENV, "") if run_id is None else run_id,
        )

    def resolved(self) -> ResolvedSettings:
        """Mode and endpoints after defaults: what the flags set; the config file's or ours for the rest."""
        has_file = self.config_file is not None
        mode = self.mode or (None if has_file else "client")
        connect = self.connect or (() if has_file or mode == "router" else (DEFAULT_ENDPOINT,))
        listen = self.listen
        if not listen and not has_file:
            listen = {"router": (DEFAULT_ENDPOINT,), "peer": ("tcp/127.0.0.1:0",)}.get(mode or "", ())
        return ResolvedSettings(mode=mode, connect=connect, listen=listen)

    def zenoh_config(self) -> zenoh.Config:
        """The session config: the file (if any), then the flags; multicast scouting always off."""
        if self.config_file is not None:
            if not self.config_file.is_file():
                raise TransportError(f"zenoh config {self.config_file}: no such file")
            try:
                cfg = zenoh.Config.from_file(str(self.config_file))
            except zenoh.ZError as err:
                raise TransportError(f"zenoh config {self.config_file}: {_first_line(err)}") from None
        else:
            cfg = zenoh.Config()
        r = self.resolved()
        if r.mode:
            cfg.insert_json5("mode", json.dumps(r.mode))
        if r.connect:
            cfg.insert_json5("connect/endpoints", json.dumps(list(r.connect)))
        if r.listen:
            cfg.insert_json5("listen/endpoints", json.dumps(list(r.listen)))
        cfg.insert_json5("scouting/multicast/enabled", "false")
        if self.config_file is None:
            cfg.insert_json5("transport/link/tx/queue/size/data", str(TX_QUEUE_DATA))
        if r.mode == "router" and self.config_file is None:
            # The open delay only serves scouting; a router needs none and would stall 0.5 s.
            cfg.insert_json5("scouting/delay", "0")
        return cfg

    def describe(self) -> str:
        r = self.resolved()
        return " ".join(
            [r.mode or "mode from file"]
            + ([f"connect={','.join(r.connect)}"] if r.connect else [])
            + ([f"listen={','.join(r.listen)}"] if r.listen else [])
            + ([f"config={self.config_file}"] if self.config_file else [])
        )


@dataclass(frozen=True)
class ResolvedSettings:
    mode: str | None  # None: the config file's
    connect: tuple[str, ...]
    listen: tuple[str, ...]


def _first_line(err: BaseException) -> str:
    lines = str(err).strip().splitlines()
    text = lines[0] if lines else type(err).__name__
    return re.sub(r"\s+at /\S+$", "", text).strip()[:200]  # drop zenoh's Rust source location


def add_zenoh_args(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Declare the shared Zenoh flags; read them back with `ZenohSettings.from_args`."""
    g = parser.add_argument_group("zenoh")
    g.add_argument("--mode", choices=("peer", "client", "router"), default=None, help="session mode (default: client)")
    g.add_argument("--connect", action="append", metavar="EP", default=None,
                   help=f"endpoint to connect to, repeatable (default: {DEFAULT_ENDPOINT})")
    g.add_argument("--listen", action="append", metavar="EP", default=None, help="endpoint to listen on, repeatable")
    g.add_argument("--zenoh-config", type=Path, metavar="FILE", default=None, help="Zenoh JSON5 config file")
    g.add_argument("--namespace", default=topics.DEFAULT_NAMESPACE, metavar="V",
                   help="vehicle namespace (default: ego)")
    g.add_argument("--run-id", default=None, metavar="ID",
                   help=f"the run this process belongs to: messages of another run are rejected "
                   f"(default: ${RUN_ENV}, which `fcp run/up/demo` set for their services; none: accept every run)")
    return parser


def open_session(settings: ZenohSettings) -> zenoh.Session:
    """A Zenoh session per `settings`; TransportError with a one-line reason if it cannot open."""
    cfg = settings.zenoh_config()
    try:
        return zenoh.open(cfg)
    except zenoh.ZError as err:
        raise TransportError(f"cannot open zenoh session ({settings.describe()}): {_first_line(err)}") from None


def open_router(listen: Sequence[str] = (DEFAULT_ENDPOINT,), config_file: Path | None = None) -> zenoh.Session:
    """A router-mode session listening on `listen` (what `fcp router` and the supervisor hold)."""
    return open_session(ZenohSettings(mode="router", listen=tuple(listen), config_file=config_file))


def quietly(fn: Callable[[], Any]) -> None:
    """Call `fn`, a step of closing (an undeclare, a query's drop): a failure is logged at debug level, never raised."""
    try:
        fn()
    except Exception as err:  # noqa: BLE001 — best effort while closing
        logging.getLogger("fcp.transport").debug("during close: %s", err)

