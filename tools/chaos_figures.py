"""The figures of the chaos report, from the observer's timelines and the recording (pure: no Zenoh, no files
but the numbered logs' names): stale-path stop latency, recovery to full rate, recorder loss, the rests of the
bridge's last run."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np
from pydantic import ValidationError

from common.codec import header_of
from common.messages import DiagnosticsMsg, Header, message_for_key
from tools.chaos_timelines import CommandEvent, StateEvent


class Recorded(Protocol):
    """A message of a recorded log, as the log reader gives it (`services.recorder.log.LogMessage`)."""

    @property
    def topic(self) -> str: ...

    @property
    def data(self) -> bytes: ...


def _after(times: Sequence[int], t: int) -> int:
    return int(np.searchsorted(np.asarray(times, dtype=np.int64), t, side="left"))


def full_rate_since(arrivals: Sequence[int], t0_ns: int, period_s: float, run: int, slack: float) -> int | None:
    """Arrival time of the first of `run` consecutive arrivals after `t0_ns` whose gaps are each at
    most `slack` × `period_s`; None if the rate never returned."""
    t = np.asarray(arrivals, dtype=np.int64)
    i = _after(arrivals, t0_ns)
    gap_max = slack * period_s * 1e9
    ok = np.diff(t[i:]) <= gap_max
    need = run - 1
    streak = 0
    for j, good in enumerate(ok):
        streak = streak + 1 if good else 0
        if streak >= need:
            return int(t[i + j - need + 1])
    return None


def stop_latency_ms(fresh: Sequence[int], t_fault_ns: int, commands: Sequence[CommandEvent],
                    states: Sequence[StateEvent], stale_after: float, max_decel: float | None,
                    brake_fraction: float = 0.9, at_rest: float = 0.05, grace_ns: int = 50_000_000
                    ) -> tuple[bool, float | None]:
    """(stale event?, latency [ms]) of a fault at `t_fault_ns` for the `fresh` arrivals (paths, or the
    tracker's commands) the car follows: the newest before the fault ages past `stale_after` before the
    next arrives → a stale event, whose latency is that arrival's age when the car is first told to stop or
    brakes (None: it never did)."""
    # a message in flight at the fault still arrives within ms
    i = int(np.searchsorted(np.asarray(fresh, dtype=np.int64), t_fault_ns + grace_ns, side="right"))
    if i == 0:
        return False, None
    t_last = fresh[i - 1]
    t_next = fresh[i] if i < len(fresh) else None
    if t_next is not None and t_next - t_last <= stale_after * 1e9:
        return False, None
    candidates = [c.t_ns for c in commands if c.t_ns > t_last and c.stop]
    brake = -brake_fraction * max_decel if max_decel else -np.inf
    candidates += [s.t_ns for s in states if s.t_ns > t_last and (s.accel <= brake or abs(s.speed) <= at_rest)]
    if not candidates:
        return True, None
    return True, (min(candidates) - t_last) / 1e6


@dataclass(frozen=True)
class StreamMessage:
    """One recorded data-channel message: its key, and its header (its publisher's counters: source, seq, stamp)."""

    key: str
    header: Header


@dataclass(frozen=True)
class Loss:
    lost: int  # published, not recorded, outside every excused window
    excused: int  # not recorded, inside a killed window
    by_key: dict[str, int]


def recorder_loss(recorded: Iterable[StreamMessage], windows: Sequence[tuple[int, int]],
                  final_published: dict[str, int]) -> Loss:
    """Messages published but not recorded. Each publisher instance numbers its messages per key
    0, 1, 2, … (header seq), so a gap in a recorded stream is a loss; a restarted instance starts
    again at 0 with newer stamps. A gap whose time span meets a killed window [t0, t1] (ns) is
    excused. The last instance of each service must also have had all of its final `published`
    counter recorded (what it sent after its last recorded message)."""
    streams: dict[tuple[str, str], list[StreamMessage]] = {}
    for m in recorded:
        streams.setdefault((m.key, m.header.source), []).append(m)

    def excused(t0: int, t1: int) -> bool:
        return any(t0 <= w1 and w0 <= t1 for w0, w1 in windows)

    lost = exc = 0
    by_key: dict[str, int] = {}
    last_count: dict[str, int] = {}
    for (key, source), msgs in streams.items():
        msgs.sort(key=lambda m: m.header.stamp_ns)
        segments: list[list[StreamMessage]] = [[]]
        for m in msgs:
            if segments[-1] and m.header.seq <= segments[-1][-1].header.seq:
                if m.header.seq == segments[-1][-1].header.seq:
                    continue  # a duplicate delivery (the old and the new file overlapping)
                segments.append([])
            segments[-1].append(m)
        for seg in segments:
            prev_seq, prev_t = -1, seg[0].header.stamp_ns  # seq 0 is due at the instance's first message
            for m in seg:
                missing = m.header.seq - prev_seq - 1
                if missing > 0:
                    if excused(prev_t, m.header.stamp_ns):
                        exc += missing
                    else:
                        lost += missing
                        by_key[key] = by_key.get(key, 0) + missing
                prev_seq, prev_t = m.header.seq, m.header.stamp_ns
        last_count[source] = last_count.get(source, 0) + segments[-1][-1].header.seq + 1
    for source, published in final_published.items():
        tail = published - last_count.get(source, 0)
        if tail > 0:
            lost += tail
            by_key[f"(after the last recorded message of {source})"] = tail
    return Loss(lost=lost, excused=exc, by_key=by_key)


def stream_messages(messages: Iterable[Recorded]) -> list[StreamMessage]:
    """The data-channel and event messages of recorded logs, Diagnostics excluded (their publishers are not
    counted in `published`), each with its header (`header_of`: the rest of the payload is not decoded)."""
    out = []
    for m in messages:
        model = message_for_key(m.topic)
        if model is None or model is DiagnosticsMsg:
            continue
        try:
            out.append(StreamMessage(m.topic, Header.model_validate(header_of(m.data))))
        except ValidationError:  # no header: a payload the recorder kept on its rejected channel
            continue
    return out


def last_run(states: Sequence[StateEvent]) -> list[StateEvent]:
    """The states of the bridge's last run: from the last time its world's clock went back (a restarted bridge
    runs the scenario anew)."""
    start = 0
    for i in range(1, len(states)):
        if states[i].stamp < states[i - 1].stamp:
            start = i
    return list(states[start:])


def rest_spells(states: Sequence[StateEvent], at_rest: float) -> list[list[StateEvent]]:
    """The runs of consecutive states below `at_rest` [m/s]."""
    spells: list[list[StateEvent]] = []
    for prev, s in zip([None, *states[:-1]], states):
        if s.speed < at_rest:
            if prev is None or prev.speed >= at_rest:
                spells.append([])
            spells[-1].append(s)
    return spells


def numbered_logs(path: Path) -> list[Path]:
    """`L.mcap` and the files restarted recorders wrote beside it (L.1.mcap, L.2.mcap, …), in order."""
    out = [path] if path.exists() else []
    i = 1
    while (p := path.with_name(f"{path.stem}.{i}{path.suffix}")).exists():
        out.append(p)
        i += 1
    return out
