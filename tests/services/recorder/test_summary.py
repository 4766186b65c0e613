"""recorded_counts: what a finished log holds per key and per publisher, and what never reached it."""

from __future__ import annotations

from pathlib import Path

from common import topics
from common.codec import encode
from common.messages import CommandMsg, Header
from services.recorder.config import RecorderConfig
from services.recorder.core import RecorderCore
from services.recorder.log import LogWriter, read_log
from services.recorder.summary import recorded_counts

NS = "ego"


def _command(seq: int, source: str = "tracker") -> bytes:
    header = Header(stamp_ns=1_000_000 + seq, seq=seq, source=source, cycle=seq)
    return encode(CommandMsg(header=header, speed=1.0, accel=0.0, steer=0.0, stop=False, reason="",
                             path_cycle=None))


def _log(tmp_path: Path, payloads: list[tuple[str, bytes]]) -> Path:
    core = RecorderCore(RecorderConfig(scene=False, telemetry=False))
    path = tmp_path / "log.mcap"
    with path.open("wb") as f:
        writer = LogWriter(f)
        for i, (key, payload) in enumerate(payloads):
            for entry in core.ingest(key, payload, 2_000_000 + i):
                writer.write(entry)
        writer.finish()
    return path


def test_the_seqs_a_publisher_skipped_count_as_missing_and_its_lost_tail_does_not(tmp_path):
    key = topics.command(NS)
    # seq 2 and 5 never arrived; whatever came after 7 (the tail) is not seen as a gap
    log = _log(tmp_path, [(key, _command(s)) for s in (0, 1, 3, 4, 6, 7)])
    counts = recorded_counts(read_log(log))
    assert counts.by_source == {"tracker": 6}
    assert counts.missing_by_source == {"tracker": 2}


def test_nothing_is_missing_from_a_complete_log(tmp_path):
    key = topics.command(NS)
    counts = recorded_counts(read_log(_log(tmp_path, [(key, _command(s)) for s in range(5)])))
    assert counts.by_source == {"tracker": 5}
    assert counts.missing_by_source == {"tracker": 0}


def test_repeated_seqs_of_a_restarted_publisher_leave_its_gaps_unknown(tmp_path):
    key = topics.command(NS)
    # a tracker restarted counts from 0 again: 0, 1, 2, then 0, 1 — gaps cannot be told apart
    payloads = [(key, _command(s)) for s in (0, 1, 2, 0, 1)] + [(key, _command(s, "other")) for s in (0, 2)]
    counts = recorded_counts(read_log(_log(tmp_path, payloads)))
    assert counts.missing_by_source == {"tracker": None, "other": 1}
