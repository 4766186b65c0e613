"""The chaos figures from timelines: stale-path stop latency, recovery to full rate, recorder loss."""

from pathlib import Path

import msgpack
import numpy as np
import pytest

from common import topics
from common.codec import DecodeError, decode, encode
from common.messages import CommandMsg, Header
from services.recorder.flags import numbered
from services.recorder.log import LogMessage
from tools.chaos import Fault, excused_windows, garbage_payloads
from tools.chaos_figures import (
    StreamMessage,
    full_rate_since,
    last_run,
    numbered_logs,
    recorder_loss,
    rest_spells,
    stop_latency_ms,
    stream_messages,
)
from tools.chaos_timelines import CommandEvent, StateEvent

MS = 1_000_000


def test_full_rate_needs_a_run_of_short_gaps_after_the_restart():
    arrivals = [0, 100, 200] + [900, 1300, 1400, 1500, 1600, 1700, 1800]
    t = full_rate_since([a * MS for a in arrivals], 500 * MS, period_s=0.1, run=5, slack=1.5)
    assert t == 1300 * MS  # 900 → 1300 is a gap; the run starts at 1300
    assert full_rate_since([a * MS for a in [0, 100, 200]], 50 * MS, 0.1, 5, 1.5) is None


def test_a_gap_longer_than_the_stale_limit_is_a_stale_event_ended_by_the_first_stop():
    paths = [0, 100, 200, 1500]
    commands = [CommandEvent(t * MS, stop, "stale path" if stop else "", 1) for t, stop in
                [(220, False), (440, False), (470, True), (490, True)]]
    stale, ms = stop_latency_ms([p * MS for p in paths], 250 * MS, commands, [], 0.25, 4.0)
    assert stale and ms == pytest.approx(270.0)


def test_braking_or_rest_counts_as_the_stop_and_short_gaps_are_no_event():
    paths = [p * MS for p in (0, 100, 200, 300)]
    assert stop_latency_ms(paths, 150 * MS, [], [], 0.25, 4.0) == (False, None)
    states = [StateEvent(300 * MS, 5.0, 1.0), StateEvent(460 * MS, 4.9, -4.0)]
    assert stop_latency_ms(paths[:3], 150 * MS, [], states, 0.25, 4.0) == (True, pytest.approx(260.0))
    at_rest = [StateEvent(230 * MS, 0.0, 0.0)]
    assert stop_latency_ms(paths[:3], 150 * MS, [], at_rest, 0.25, 4.0) == (True, pytest.approx(30.0))
    assert stop_latency_ms(paths[:3], 150 * MS, [], [StateEvent(300 * MS, 5.0, 0.0)], 0.25, 4.0) == (True, None)


def _msg(key: str, source: str, seq: int, stamp_ns: int) -> StreamMessage:
    return StreamMessage(key, Header(stamp_ns=stamp_ns, seq=seq, source=source, cycle=0))


def _stream(key, source, seqs, t0=0, dt=10):
    return [_msg(key, source, s, (t0 + i * dt) * MS) for i, s in enumerate(seqs)]


def test_recorder_loss_counts_gaps_and_the_unrecorded_tail():
    recorded = _stream("k", "a", [0, 1, 2, 4, 5]) + _stream("k", "b", [0, 1, 2])
    loss = recorder_loss(recorded, [], {"a": 6, "b": 5})
    assert loss.lost == 1 + 2 and loss.excused == 0  # a: seq 3; b: 2 sent after its last recorded


def test_a_gap_in_a_killed_window_is_excused_and_a_restart_starts_a_new_segment():
    old = _stream("k", "a", [0, 1, 2, 5, 6], dt=10)  # 3, 4 sent while the recorder was down (t 30..40 ms)
    new = _stream("k", "a", [0, 1], t0=100)  # the publisher restarted: seq from 0, newer stamps
    loss = recorder_loss(old + new, [(25 * MS, 45 * MS)], {"a": 2})
    assert loss.lost == 0 and loss.excused == 2
    assert recorder_loss(old + new, [], {"a": 2}).lost == 2


def test_a_recorder_kill_and_a_garbage_burst_excuse_their_windows_and_nothing_else_does():
    kill = Fault(kind="kill", target="recorder", t=1.0, t_ns=1000 * MS, t_back_ns=1100 * MS, t_recovered_ns=1200 * MS)
    burst = Fault(kind="garbage", target="all keys", t=2.0, t_ns=2000 * MS, t_back_ns=2050 * MS,
                  t_recovered_ns=2100 * MS)
    other = Fault(kind="kill", target="tracker", t=3.0, t_ns=3000 * MS, t_back_ns=3100 * MS)
    windows = excused_windows([kill, burst, other], flush_period=0.1)
    assert windows == [(800 * MS, 1200 * MS), (2000 * MS, 2300 * MS)]
    # a tracker command dropped 150 ms into the burst is excused; the same gap outside every window is lost
    s = [_msg("k", "a", 0, 2000 * MS), _msg("k", "a", 2, 2200 * MS)]
    assert recorder_loss(s, windows, {"a": 3}).lost == 0
    late = [_msg("k", "a", 0, 2400 * MS), _msg("k", "a", 2, 2500 * MS)]
    assert recorder_loss(late, windows, {"a": 3}).lost == 1


def test_duplicates_across_the_two_files_are_not_segments():
    s = _stream("k", "a", [0, 1, 2])
    assert recorder_loss(s + s[1:2], [], {"a": 3}).lost == 0


def test_the_recorded_stream_is_every_counted_message_with_its_header():
    v = "ego"
    command = CommandMsg(header=Header(stamp_ns=5, seq=3, source="tracker", cycle=7), speed=1.0, accel=0.0,
                         steer=0.0, stop=False, reason="", path_cycle=None)
    diag = msgpack.packb({"header": {"stamp_ns": 6, "seq": 0, "source": "tracker", "cycle": 0}})
    recorded = [(topics.command(v), encode(command)), (topics.diag(v, "tracker"), diag),  # Diagnostics: not counted
                (topics.command(v), b"\x00garbage"), (topics.command(v), msgpack.packb({"header": {"seq": 1}})),
                ("scene/frame", encode(command))]  # the recorder's own channel
    messages = [LogMessage(key, 0, 0, 0, data, None, "msgpack") for key, data in recorded]
    assert stream_messages(messages) == [StreamMessage(topics.command(v), command.header)]


def test_garbage_never_validates():
    for p in garbage_payloads(50, np.random.default_rng(0)):
        with pytest.raises(DecodeError):
            decode(p, CommandMsg)
    assert msgpack.unpackb(garbage_payloads(2, np.random.default_rng(0))[1]) == 1


def test_a_restarted_recorder_numbers_its_file_and_both_are_found(tmp_path: Path):
    log = tmp_path / "L.mcap"
    assert numbered(log) == log
    log.write_bytes(b"x")
    assert numbered(log) == tmp_path / "L.1.mcap"
    (tmp_path / "L.1.mcap").write_bytes(b"x")
    assert numbered(log) == tmp_path / "L.2.mcap"
    assert numbered_logs(log) == [log, tmp_path / "L.1.mcap"]


def test_the_last_run_starts_where_the_bridge_world_clock_went_back():
    states = [StateEvent(i * MS, 5.0, 0.0, stamp=st) for i, st in enumerate([0.0, 0.02, 0.04, 0.0, 0.02, 0.04])]
    assert [s.t_ns for s in last_run(states)] == [3 * MS, 4 * MS, 5 * MS]
    assert last_run(states[:3]) == states[:3]  # no restart: the whole run


def test_rest_spells_are_the_runs_below_the_at_rest_speed():
    speeds = [3.0, 0.01, 0.0, 2.0, 0.0, 0.04, 0.06]
    states = [StateEvent(i * MS, v, 0.0) for i, v in enumerate(speeds)]
    assert [[s.t_ns // MS for s in spell] for spell in rest_spells(states, 0.05)] == [[1, 2], [4, 5]]
