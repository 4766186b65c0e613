"""What a recorded log holds (`fcp inspect`): channels, counts and rates, time span, cycles, and
the end-to-end latency of each cycle — its perception frame published (ObjectList header stamp)
to its local path received (LocalPath receipt at the recorder), matched by cycle id — and a figure.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path as FilePath
from typing import Any

import msgpack
import numpy as np

from common import topics
from common.messages import (
    CorridorMsg,
    DiagnosticsMsg,
    LocalPathMsg,
    ObjectListMsg,
    ReferencePathMsg,
    VehicleStateMsg,
    message_for_key,
)
from services.recorder.core import REJECTED_PREFIX
from services.recorder.log import LogMessage, RecordedLog


@dataclass(frozen=True)
class ChannelStats:
    topic: str
    count: int
    rate_hz: float  # (count − 1) / (last − first) by log time
    first_s: float  # [s] after the log's first message
    last_s: float
    schema: str | None
    encoding: str


@dataclass(frozen=True)
class Latency:
    samples_ms: np.ndarray

    def to_json(self) -> dict[str, float | int | None]:
        x = self.samples_ms
        if len(x) == 0:
            return {"count": 0, "min": None, "p50": None, "p90": None, "p99": None, "max": None, "mean": None}
        p50, p90, p99 = np.percentile(x, [50, 90, 99])
        return {"count": len(x), "min": float(x.min()), "p50": float(p50), "p90": float(p90),
                "p99": float(p99), "max": float(x.max()), "mean": float(x.mean())}


@dataclass(frozen=True)
class NamespaceSummary:
    namespace: str
    frames: int  # perception frames (ObjectList)
    paths: int  # local paths
    cycles_with_path: int  # frames whose cycle has a local path
    first_cycle: int | None
    last_cycle: int | None
    latency: Latency
    latency_cycles: np.ndarray  # cycle id of each latency sample

    def cycles_json(self) -> dict[str, Any]:
        return {"frames": self.frames, "paths": self.paths, "with_path": self.cycles_with_path,
                "without_path": self.frames - self.cycles_with_path,
                "first": self.first_cycle, "last": self.last_cycle}

    def to_json(self) -> dict[str, Any]:
        return {"cycles": self.cycles_json(), "latency_ms": self.latency.to_json()}


@dataclass(frozen=True)
class LogSummary:
    file: str
    complete: bool
    problem: str | None
    messages: int
    start_ns: int | None
    end_ns: int | None
    channels: dict[str, ChannelStats]
    namespaces: dict[str, NamespaceSummary] = field(default_factory=dict)
    warnings: tuple[str, ...] = ()  # RecordedLog.warnings(): damage, an unfinished file, undecodable messages

    @property
    def duration_s(self) -> float:
        return 0.0 if self.start_ns is None or self.end_ns is None else (self.end_ns - self.start_ns) / 1e9

    @property
    def primary(self) -> NamespaceSummary | None:
        """The namespace with the most perception frames."""
        return max(self.namespaces.values(), key=lambda n: n.frames, default=None)

    def to_json(self) -> dict[str, Any]:
        p = self.primary
        return {
            "file": self.file, "complete": self.complete, "problem": self.problem, "messages": self.messages,
            "start_ns": self.start_ns, "end_ns": self.end_ns, "duration_s": self.duration_s,
            "channels": {t: {"count": c.count, "rate_hz": c.rate_hz, "first_s": c.first_s, "last_s": c.last_s,
                             "schema": c.schema, "encoding": c.encoding} for t, c in self.channels.items()},
            "namespace": None if p is None else p.namespace,
            "cycles": None if p is None else p.cycles_json(),
            "latency_ms": None if p is None else p.latency.to_json(),
            "namespaces": {n: s.to_json() for n, s in self.namespaces.items()},
            "warnings": list(self.warnings),
        }


def _namespace(log: RecordedLog, ns: str) -> NamespaceSummary:
    frames = {msg.header.cycle: msg.header.stamp_ns for _, msg in log.decoded(topics.objects(ns), ObjectListMsg)}
    arrivals: dict[int, int] = {}
    paths = 0
    for m, msg in log.decoded(topics.local_path(ns), LocalPathMsg):
        paths += 1
        arrivals.setdefault(msg.header.cycle, m.log_time)  # the first path of a cycle ends it
    cycles = sorted(c for c in arrivals if c in frames)
    lat = np.array([(arrivals[c] - frames[c]) / 1e6 for c in cycles], dtype=float)
    return NamespaceSummary(
        namespace=ns, frames=len(frames), paths=paths, cycles_with_path=len(cycles),
        first_cycle=min(frames, default=None), last_cycle=max(frames, default=None),
        latency=Latency(lat), latency_cycles=np.array(cycles, dtype=int),
    )


def summarize(log: RecordedLog) -> LogSummary:
    by_topic: dict[str, list[LogMessage]] = {}
    for m in log.messages:
        by_topic.setdefault(m.topic, []).append(m)
    start = min((m.log_time for m in log.messages), default=None)
    end = max((m.log_time for m in log.messages), default=None)
    channels: dict[str, ChannelStats] = {}
    t0 = start or 0  # None only without messages, hence without topics
    for t in sorted(by_topic):
        ms = by_topic[t]
        first, last = ms[0].log_time, ms[-1].log_time
        rate = (len(ms) - 1) / ((last - first) / 1e9) if last > first else 0.0
        channels[t] = ChannelStats(t, len(ms), rate, (first - t0) / 1e9, (last - t0) / 1e9, ms[0].schema,
                                   ms[0].encoding)
    spaces = sorted({c.namespace for c in map(topics.parse_channel, by_topic) if c is not None})
    return LogSummary(str(log.path), log.complete, log.problem, len(log.messages), start, end, channels,
                      {ns: _namespace(log, ns) for ns in spaces}, tuple(log.warnings()))


@dataclass(frozen=True)
class RecordedCounts:
    """Messages of the log per key (every `fcp/**` key recorded), and per publishing service
    (header.source) of the messages its counted publishers sent: all but Diagnostics."""

    by_key: dict[str, int]
    by_source: dict[str, int]
    rejected: int  # payloads that failed validation (kept on the rejected channels)
    # Per service, the messages that never reached the recorder although a later one of the same key did:
    # the gaps in each key's header.seq below the highest recorded (Zenoh drops a sample on a congested
    # link by design). None where a key's seqs repeat (a restarted or second instance): gaps cannot be
    # told there. The lost tail of a key (after its last recorded message) is no gap and is not counted.
    missing_by_source: dict[str, int | None] = field(default_factory=dict)


def recorded_counts(log: RecordedLog) -> RecordedCounts:
    by_key: dict[str, int] = {}
    by_source: dict[str, int] = {}
    seqs: dict[tuple[str, str], list[int]] = {}
    rejected = 0
    for m in log.messages:
        if not m.topic.startswith(f"{topics.ROOT}/"):
            rejected += m.topic.startswith(REJECTED_PREFIX)
            continue  # scene and rejected channels: the recorder's own
        by_key[m.topic] = by_key.get(m.topic, 0) + 1
        if message_for_key(m.topic) in (None, DiagnosticsMsg):
            continue
        try:
            header = msgpack.unpackb(m.data, raw=False)["header"]
            source, seq = header["source"], int(header["seq"])
        except Exception:  # noqa: BLE001, S112 — a valid message always has one; the log may not be ours
            continue
        by_source[source] = by_source.get(source, 0) + 1
        seqs.setdefault((source, m.topic), []).append(seq)
    missing: dict[str, int | None] = {}
    for (source, _), seen in sorted(seqs.items()):
        distinct = set(seen)
        gaps = max(distinct) + 1 - len(distinct) if len(distinct) == len(seen) else None
        before = missing.get(source, 0)
        missing[source] = None if before is None or gaps is None else before + gaps
    return RecordedCounts(dict(sorted(by_key.items())), dict(sorted(by_source.items())), rejected, missing)


def describe(s: LogSummary) -> str:
    """The human-readable form of a summary."""
    lines = [f"{s.file}: {s.messages} messages on {len(s.channels)} channels over {s.duration_s:.2f} s"
             + ("" if s.complete else f"  [incomplete file, recovered: {s.problem or 'no summary'}]")]
    width = max((len(t) for t in s.channels), default=10)
    for t, c in s.channels.items():
        lines.append(f"  {t:{width}s}  {c.count:7d}  {c.rate_hz:7.2f} Hz  {c.schema or '-'}")
    for ns, n in s.namespaces.items():
        lat = n.latency.to_json()
        lines.append(f"namespace {ns}: {n.frames} perception frames (cycles {n.first_cycle}..{n.last_cycle}), "
                     f"{n.paths} local paths, {n.frames - n.cycles_with_path} frames without a path")
        if lat["count"]:
            lines.append(f"  perception frame → local path: p50 {lat['p50']:.2f} ms  p90 {lat['p90']:.2f} ms  "
                         f"p99 {lat['p99']:.2f} ms  max {lat['max']:.2f} ms  (n={lat['count']})")
    return "\n".join(lines)


def plot_summary(log: RecordedLog, s: LogSummary, out: str | FilePath, every: int | None = None) -> None:
    """Map view (route, road, local paths and corridors coloured by time, executed trajectory),
    corridor bounds and path in the Frenet frame over time, and the latency histogram."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import Normalize

    p = s.primary
    fig, (ax_map, ax_sd, ax_lat) = plt.subplots(3, 1, figsize=(11, 12), gridspec_kw={"height_ratios": [2, 2, 1]})
    if p is None:
        for ax in (ax_map, ax_sd, ax_lat):
            ax.text(0.5, 0.5, "no planner data in this log", ha="center", va="center", transform=ax.transAxes)
        fig.savefig(out, dpi=110)
        plt.close(fig)
        return
    ns = p.namespace
    t0 = s.start_ns or 0
    routes = [msg for _, msg in log.decoded(topics.reference(ns), ReferencePathMsg)]
    paths = list(log.decoded(topics.local_path(ns), LocalPathMsg))
    corridors = list(log.decoded(topics.corridor(ns), CorridorMsg))
    states = np.array([(msg.x, msg.y) for _, msg in log.decoded(topics.vehicle_state(ns), VehicleStateMsg)])
    span = max(s.duration_s, 1e-9)
    cmap = plt.get_cmap("viridis")
    step = every or max(1, len(paths) // 40)
    ref = routes[-1].to_reference_path() if routes else None

    if ref is not None:
        r = routes[-1]
        sl = np.linspace(0.0, ref.length, 400)
        for d, style in ((r.right_limit, "k-"), (r.left_limit, "k-"), (0.0, "g:")):
            ax_map.plot(*ref.to_cartesian(sl, np.full_like(sl, d)).T, style, lw=1)
    for m, corridor in corridors[::step]:
        if ref is None:
            break
        c = cmap((m.log_time - t0) / 1e9 / span)
        for bound in (corridor.d_lb, corridor.d_ub):
            ax_map.plot(*ref.to_cartesian(corridor.s, np.clip(bound, -50, 50)).T, "--", color=c, lw=0.6, alpha=0.6)
        ax_sd.plot(corridor.s, corridor.d_lb, "--", color=c, lw=0.7, alpha=0.7)
        ax_sd.plot(corridor.s, corridor.d_ub, ":", color=c, lw=0.7, alpha=0.7)
    for m, path in paths[::step]:
        c = cmap((m.log_time - t0) / 1e9 / span)
        ax_map.plot(path.x, path.y, color=c, lw=1.2)
        ax_sd.plot(path.s, path.d, color=c, lw=1.5)
    if len(states):
        ax_map.plot(states[:, 0], states[:, 1], color="tab:orange", lw=2.0, label="executed")
        ax_map.legend(loc="upper right", fontsize=8)
    xy = np.vstack([np.c_[m.x, m.y] for _, m in paths] + ([states] if len(states) else [])) if paths else states
    if len(xy) and np.ptp(xy[:, 0]) < 6 * max(np.ptp(xy[:, 1]), 1e-9):
        ax_map.set_aspect("equal", adjustable="datalim")  # true shape, unless it is a long straight road
    ax_map.set_title(f"{FilePath(s.file).name}: local paths and corridors (colour: time, 0–{span:.1f} s)")
    ax_map.set_xlabel("x [m]")
    ax_map.set_ylabel("y [m]")
    if routes:
        ax_sd.set_ylim(routes[-1].right_limit - 0.5, routes[-1].left_limit + 0.5)
    ax_sd.set_xlabel("s [m]")
    ax_sd.set_ylabel("d [m]")
    ax_sd.set_title("corridor bounds (d_lb dashed, d_ub dotted) and local path d(s), over time")
    fig.colorbar(plt.cm.ScalarMappable(cmap=cmap, norm=Normalize(0, span)), ax=ax_sd, label="t [s]")
    lat = p.latency.samples_ms
    if len(lat):
        ax_lat.hist(lat, bins=min(60, max(10, len(lat) // 5)), color="tab:blue", alpha=0.8)
        for q, style in zip(np.percentile(lat, [50, 99]), ("-", "--"), strict=True):
            ax_lat.axvline(q, color="k", ls=style, lw=1)
    ax_lat.set_xlabel("perception frame published → local path received [ms]")
    ax_lat.set_ylabel("cycles")
    lj = p.latency.to_json()
    ax_lat.set_title("end-to-end latency" + (f": p50 {lj['p50']:.1f} ms, p99 {lj['p99']:.1f} ms (n={lj['count']})"
                                            if lj["count"] else ": no cycle with both a frame and a path"))
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


__all__: Sequence[str] = ("ChannelStats", "LogSummary", "RecordedCounts", "describe", "plot_summary",
                          "recorded_counts", "summarize")
