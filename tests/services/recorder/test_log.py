"""Reading a log back: every CRC the writer put in is checked, and any damage is an error or a named warning."""

from __future__ import annotations

import io
import struct
from pathlib import Path

import numpy as np
import pytest
from mcap.records import DataEnd
from mcap.stream_reader import StreamReader

from common import topics
from common.codec import WIRE_VERSION, encode
from common.messages import Header, ObjectListMsg, ReferencePathMsg, VehicleStateMsg
from common.scenario import load_scenario
from services.recorder.core import MESSAGE_ENCODING, WIRE_METADATA, ChannelSpec, Entry, RecorderCore
from services.recorder.log import LogError, LogWriter, read_log
from simulation.world import World

ROOT = Path(__file__).resolve().parents[3]
T0 = 1_700_000_000_000_000_000
MS = 1_000_000
RUN = {"run_id": "run-under-test", "namespace": "ego"}


@pytest.fixture(scope="module")
def log_bytes() -> bytes:
    """A finished log of 5 perception frames (the recorder's core and writer), in chunks of 2 kB."""
    sc = load_scenario(ROOT / "scenarios" / "paper_comparative.json")
    world = World(sc)
    objs, ego = world.perceive(np.random.default_rng(0), noise=False), world.ego_state()
    items = [(topics.reference(), encode(ReferencePathMsg.from_scenario(sc, Header(stamp_ns=T0, seq=0, source="vb",
                                                                                   cycle=0))), T0)]
    for c in range(5):
        h = Header(stamp_ns=T0 + c * 100 * MS, seq=c, source="vb", cycle=c)
        items.append((topics.objects(), encode(ObjectListMsg.from_perception(objs, ego, h)), h.stamp_ns + MS))
        items.append((topics.vehicle_state(), encode(VehicleStateMsg.from_ego(ego, sc.ego.vehicle, h)),
                      h.stamp_ns + MS))
    core, buf = RecorderCore(), io.BytesIO()
    w = LogWriter(buf, chunk_size=2048, run=RUN)
    for key, payload, log_time in items:
        for e in core.ingest(key, payload, log_time):
            w.write(e)
    w.finish()
    return buf.getvalue()


def records(data: bytes) -> list[tuple[int, int, int]]:
    """(opcode, offset, length) of every top-level record of an MCAP file, walked by its framing."""
    out, at = [], 8
    while at + 9 <= len(data) - 8:
        opcode, length = data[at], struct.unpack_from("<Q", data, at + 1)[0]
        out.append((opcode, at, length))
        at += 9 + length
    return out


def _read(tmp_path: Path, data: bytes, name: str = "L.mcap"):
    f = tmp_path / name
    f.write_bytes(data)
    return read_log(f)


def _flip(data: bytes, at: int) -> bytes:
    out = bytearray(data)
    out[at] ^= 0x5A
    return bytes(out)


def test_an_intact_log_reads_whole_with_no_warning_and_carries_a_data_section_crc(log_bytes, tmp_path):
    log = _read(tmp_path, log_bytes)
    assert log.complete and log.problem is None and log.warnings() == []
    assert len(log.on(topics.objects())) == 5
    end = next(r for r in StreamReader(io.BytesIO(log_bytes)).records if isinstance(r, DataEnd))
    assert end.data_section_crc != 0  # written: damage outside the chunks is found too


def test_a_byte_changed_outside_the_chunks_is_named_and_the_messages_kept(log_bytes, tmp_path):
    meta = next(at for op, at, _ in records(log_bytes) if op == 0x0C)  # the fcp.run metadata record
    at = log_bytes.index(RUN["run_id"].encode(), meta)
    log = _read(tmp_path, _flip(log_bytes, at))
    assert log.complete and len(log.messages) == len(read_log(_write(tmp_path, log_bytes)).messages)
    assert log.warnings() and log.warnings()[0].startswith("damaged log: the data section's CRC fails")


def _write(tmp_path: Path, data: bytes) -> Path:
    f = tmp_path / "intact.mcap"
    f.write_bytes(data)
    return f


def test_a_damaged_summary_is_not_trusted_and_the_records_are_read_in_order(log_bytes, tmp_path):
    summary_start = struct.unpack_from("<Q", log_bytes, len(log_bytes) - 8 - 29 + 9)[0]
    assert summary_start > 0
    log = _read(tmp_path, _flip(log_bytes, summary_start + 20))
    intact = read_log(_write(tmp_path, log_bytes))
    assert not log.complete and "the summary's CRC fails" in (log.problem or "")
    assert [m.data for m in log.messages] == [m.data for m in intact.messages]
    assert log.warnings()[0].startswith("incomplete log: the summary's CRC fails")


def test_a_damaged_chunk_is_an_error_or_read_up_to(log_bytes, tmp_path):
    _, at, length = next(r for r in records(log_bytes) if r[0] == 0x06)  # the first chunk
    # its CRC field (after the start time, end time and uncompressed size): the records no longer match it
    with pytest.raises(LogError, match="(?i)crc"):
        _read(tmp_path, _flip(log_bytes, at + 9 + 24))
    # its compressed records: they no longer decompress (the file read in order up to there) or fail the CRC
    try:
        log = _read(tmp_path, _flip(log_bytes, at + 9 + length - 5))
    except LogError as err:
        assert "crc" in str(err).lower()
    else:
        assert not log.complete and log.warnings()[0].startswith("incomplete log: torn or damaged at a record")


def test_a_cut_log_is_incomplete_and_says_how_much_it_recovered(log_bytes, tmp_path):
    _, last_chunk, _ = [r for r in records(log_bytes) if r[0] == 0x06][-1]
    log = _read(tmp_path, log_bytes[: last_chunk + 20])  # the recorder killed while writing its last chunk
    assert not log.complete
    assert 0 < len(log.messages) < len(read_log(_write(tmp_path, log_bytes)).messages)
    (warning,) = log.warnings()
    assert warning.startswith("incomplete log: ") and warning.endswith(f"; {len(log.messages)} messages recovered")


def test_messages_that_do_not_decode_as_their_keys_type_are_counted_per_key(tmp_path):
    # written past the recorder's core (which keeps what does not validate on a _rejected/ channel): a log of
    # another writer, or of a wire format this version cannot read
    sc = load_scenario(ROOT / "scenarios" / "paper_comparative.json")
    buf = io.BytesIO()
    w = LogWriter(buf)
    ch = ChannelSpec(topic=topics.objects(), message_encoding=MESSAGE_ENCODING, schema=None)
    good = encode(VehicleStateMsg.from_ego(World(sc).ego_state(), sc.ego.vehicle,
                                           Header(stamp_ns=T0, seq=0, source="vb", cycle=0)))
    w.write(Entry(ChannelSpec(topics.vehicle_state(), MESSAGE_ENCODING, None), T0, T0, 0, good))
    for i, payload in enumerate((b"\xc1 not msgpack", encode(Header(stamp_ns=T0, seq=0, source="x", cycle=0)))):
        w.write(Entry(ch, T0 + i, T0 + i, i, payload))  # garbage, and a Header where an ObjectListMsg belongs
    w.finish()
    log = _read(tmp_path, buf.getvalue())
    assert log.complete and log.problem is None
    assert set(log.undecodable) == {topics.objects()} and log.undecodable[topics.objects()][0] == 2
    (warning,) = log.warnings()
    assert warning.startswith(f"2 messages on {topics.objects()} do not decode (the first: ObjectListMsg: not msgpack")


def test_every_single_byte_change_is_an_error_or_a_named_warning(log_bytes, tmp_path):
    # every 29th byte, every byte of the file's first and last 64 (magic, header, footer) and of each record's
    # framing (opcode, length, the first fields); every byte of a 69 kB log once took 70 s: none read as intact
    n = len(log_bytes)
    framing = {at + i for _, at, _ in records(log_bytes) for i in range(17)}
    positions = sorted(set(range(0, n, 29)) | set(range(64)) | set(range(n - 64, n)) | framing)
    silent = []
    for at in positions:
        try:
            log = _read(tmp_path, _flip(log_bytes, at))
        except LogError:
            continue
        if not log.warnings():
            silent.append(at)
    assert not silent, f"{len(silent)} of {len(positions)} changed bytes read as an intact log: {silent[:10]}"


def test_channels_name_their_wire_format_and_a_newer_one_is_warned_of(log_bytes, tmp_path):
    log = _read(tmp_path, log_bytes)
    assert log.wire and set(log.wire.values()) == {WIRE_VERSION}  # every message channel names it
    assert set(log.wire) == {m.topic for m in log.messages if m.topic.startswith("fcp/")}
    buf = io.BytesIO()
    w = LogWriter(buf)
    ch = ChannelSpec(topics.objects(), MESSAGE_ENCODING, None, {WIRE_METADATA: str(WIRE_VERSION + 1)})
    w.write(Entry(ch, T0, T0, 0, b"\x80"))
    w.finish()
    warnings = _read(tmp_path, buf.getvalue(), "newer.mcap").warnings()
    assert warnings[0] == (f"1 channel (e.g. {topics.objects()}) of wire format {WIRE_VERSION + 1}, newer than "
                           f"this version's {WIRE_VERSION}: their messages may not decode")
