"""Writing the recorder's entries into an MCAP file, and reading a log back (`fcp inspect`,
`fcp replay`, tests).

A file the recorder finished is read through its summary, every CRC the writer put in checked: each
chunk's (a failing one is a `LogError`), the summary's (a failing one: the summary is not trusted, the
records are read in order instead) and the data section's (a failing one: damage outside the chunks,
whose messages still hold, named in `problem`). One whose recorder was killed has no summary: its records
are then read linearly up to the torn end (`complete` False), which loses only what the recorder had not
flushed yet. `RecordedLog.warnings()` names all of it, and the messages that do not decode as their key's
type, for the commands to print.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import BinaryIO, TypeVar, overload

from mcap.reader import NonSeekingReader, SeekingReader
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import CRCValidationError
from mcap.writer import CompressionType, Writer
from pydantic import BaseModel

from common.codec import WIRE_VERSION, DecodeError, WireModel, decode
from common.messages import message_for_key
from services.recorder.core import PROFILE, WIRE_METADATA, ChannelSpec, Entry

COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}

M = TypeVar("M", bound=BaseModel)
RUN_METADATA = "fcp.run"  # the MCAP metadata record naming the run: {"run_id", "namespace"}


class LogWriter:
    """An MCAP file of `Entry`s: channels and schemas registered on first use, one per topic / name."""

    def __init__(self, stream: BinaryIO, chunk_size: int = 4 * 1024 * 1024, compression: str = "zstd",
                 run: Mapping[str, str] | None = None):
        # the data section's CRC too (the library's default leaves it 0): damage outside the chunks is found as well
        self.writer = Writer(stream, chunk_size=chunk_size, compression=COMPRESSION[compression], enable_data_crcs=True)
        self.writer.start(profile=PROFILE, library="fcp-recorder")
        if run is not None:  # which run the file holds (its run id, namespace): the metadata record RUN_METADATA
            self.writer.add_metadata(RUN_METADATA, dict(run))
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}

    def write(self, e: Entry) -> None:
        cid = self._channels.get(e.channel.topic)
        if cid is None:
            cid = self._channels[e.channel.topic] = self._register(e.channel)
        self.writer.add_message(cid, log_time=e.log_time, data=e.data, publish_time=e.publish_time,
                                sequence=e.sequence)

    def _register(self, ch: ChannelSpec) -> int:
        sid = 0
        if ch.schema is not None:
            sid = self._schemas.get(ch.schema.name, 0)
            if not sid:
                sid = self._schemas[ch.schema.name] = self.writer.register_schema(
                    ch.schema.name, ch.schema.encoding, ch.schema.data)
        return self.writer.register_channel(ch.topic, ch.message_encoding, sid, dict(ch.metadata))

    def flush(self) -> None:
        """Close the chunk in progress and hand everything to the OS (it survives a killed process)."""
        self.writer.flush()

    def finish(self) -> None:
        """Summary, indexes and statistics; the stream stays open."""
        self.writer.finish()


class LogError(ValueError):
    """A file that is not a readable MCAP log; str() is a one-line reason."""


@dataclass(frozen=True)
class LogMessage:
    topic: str
    log_time: int  # [ns] receipt at the recorder
    publish_time: int  # [ns] the header's stamp
    sequence: int
    data: bytes
    schema: str | None  # schema name, None for a schemaless channel
    encoding: str  # message encoding

    def decode(self, model: type[M]) -> M:
        return decode(self.data, model)


@dataclass(frozen=True)
class RecordedLog:
    path: Path
    messages: list[LogMessage]  # in log-time order
    complete: bool  # False: no summary (a killed recorder) or a damaged one, the records read in order
    problem: str | None  # the damage found: why reading stopped early, or which CRC fails; None: none
    wire: dict[str, int] = field(default_factory=dict)  # per topic, its channel's wire format ("fcp.wire"), if named

    @cached_property
    def undecodable(self) -> dict[str, tuple[int, str]]:
        """Per key with a message type: how many of its messages do not decode as that type, and why the first
        did not (a damaged payload, or one of a wire format this version cannot read)."""
        out: dict[str, tuple[int, str]] = {}
        for m in self.messages:
            model = message_for_key(m.topic)
            if model is None:
                continue
            try:
                m.decode(model)
            except DecodeError as err:
                count, first = out.get(m.topic, (0, str(err)))
                out[m.topic] = (count + 1, first)
        return out

    def warnings(self) -> list[str]:
        """What is wrong with the file, one line each (empty for an intact log the recorder finished)."""
        out = []
        if not self.complete:
            out.append(f"incomplete log: {self.problem or 'no summary (the recorder did not finish the file)'}; "
                       f"{len(self.messages)} messages recovered")
        elif self.problem is not None:
            out.append(f"damaged log: {self.problem}")
        newer = sorted(t for t, v in self.wire.items() if v > WIRE_VERSION)
        if newer:
            out.append(f"{len(newer)} channel{'s' * (len(newer) != 1)} (e.g. {newer[0]}) of wire format "
                       f"{self.wire[newer[0]]}, newer than this version's {WIRE_VERSION}: their messages may not decode")
        for topic, (count, first) in sorted(self.undecodable.items()):
            out.append(f"{count} message{'s' * (count != 1)} on {topic} do not decode (the first: {first})")
        return out

    def topics(self) -> list[str]:
        return sorted({m.topic for m in self.messages})

    def on(self, topic: str) -> list[LogMessage]:
        return [m for m in self.messages if m.topic == topic]

    @overload
    def decoded(self, topic: str, model: type[M]) -> Iterator[tuple[LogMessage, M]]: ...
    @overload
    def decoded(self, topic: str, model: None = None) -> Iterator[tuple[LogMessage, WireModel]]: ...

    def decoded(self, topic: str, model: type[BaseModel] | None = None) -> Iterator[tuple[LogMessage, BaseModel]]:
        """(message, decoded value) of every valid message on `topic` (type from the key when None)."""
        chosen = model or message_for_key(topic)
        if chosen is None:
            raise LogError(f"{topic}: no message type for this key")
        for m in self.messages:
            if m.topic == topic:
                try:
                    yield m, m.decode(chosen)
                except DecodeError:
                    continue


McapRecord = tuple[Schema | None, Channel, Message]
"""One message as the mcap readers give it: its schema (None: schemaless), channel and record."""


def _wire(messages: list[McapRecord]) -> dict[str, int]:
    """Per topic, the wire format its channel names in the metadata `WIRE_METADATA` (logs before it name none)."""
    out: dict[str, int] = {}
    for _, channel, _ in messages:
        if channel.topic not in out and WIRE_METADATA in channel.metadata:
            try:
                out[channel.topic] = int(channel.metadata[WIRE_METADATA])
            except ValueError:
                out[channel.topic] = -1
    return out


def _message(schema: Schema | None, channel: Channel, msg: Message) -> LogMessage:
    return LogMessage(topic=channel.topic, log_time=msg.log_time, publish_time=msg.publish_time,
                      sequence=msg.sequence, data=bytes(msg.data), schema=None if schema is None else schema.name,
                      encoding=channel.message_encoding)


def read_log(path: str | Path, validate_crcs: bool = True) -> RecordedLog:
    """Every message of the MCAP file at `path`; LogError when it is not MCAP or a chunk's CRC fails."""
    path = Path(path)
    try:
        f = open(path, "rb")  # noqa: SIM115 — closed below
    except OSError as err:
        raise LogError(f"{path}: {err.strerror}") from None
    with f:
        # The mcap library reports damage with whatever its parsing meets (struct.error, OSError on a
        # seek before the start, MemoryError on a huge length...): every one is a damaged log here.
        try:
            reader = SeekingReader(f, validate_crcs=validate_crcs)
        except Exception as err:  # noqa: BLE001
            raise LogError(f"{path}: not an MCAP file ({type(err).__name__}: {err})"[:200]) from None
        try:
            summary = reader.get_summary()
        except Exception:  # noqa: BLE001
            summary = None  # no footer: the recorder did not finish the file
        untrusted = None
        if summary is not None and validate_crcs:
            untrusted = _summary_crc_problem(f)
        if summary is not None and summary.chunk_indexes and untrusted is None:
            try:
                read = list(reader.iter_messages(log_time_order=True))
            except CRCValidationError as err:
                raise LogError(f"{path}: {err}") from None
            except Exception:  # noqa: BLE001, S110 — a damaged index or length: read the records linearly
                pass
            else:
                return RecordedLog(path, [_message(*t) for t in read], complete=True,
                                   problem=_data_crc_problem(f) if validate_crcs else None, wire=_wire(read))
        f.seek(0)
        read, problem = [], untrusted
        try:
            for t in NonSeekingReader(f, validate_crcs=validate_crcs).iter_messages(log_time_order=False):
                read.append(t)
        except CRCValidationError as err:
            problem = "; ".join(filter(None, (untrusted, f"stopped at a record whose CRC fails: {err}")))
        except Exception as err:  # noqa: BLE001 — any damage ends the linear read where it starts
            problem = "; ".join(filter(None, (untrusted, f"torn or damaged at a record ({type(err).__name__})")))
        msgs = sorted((_message(*t) for t in read), key=lambda m: m.log_time)
        return RecordedLog(path, msgs, complete=False, problem=problem, wire=_wire(read))


# -- the whole-file CRCs of a finished file (the mcap library checks the chunks' only) ------------------------
_FOOTER = struct.Struct("<BQQQI")  # opcode, record length, summary_start, summary_offset_start, summary_crc
_DATA_END = struct.Struct("<BQI")  # opcode, record length, data_section_crc
_MAGIC = b"\x89MCAP0\r\n"
_MAGIC_LENGTH = len(_MAGIC)
_FOOTER_OPCODE, _DATA_END_OPCODE = 0x02, 0x0F


def _footer(f: BinaryIO) -> tuple[int, int, int] | None:
    """(the footer's offset, summary_start, summary_crc), None when the file does not end in a footer and the
    magic."""
    size = f.seek(0, 2)
    at = size - _MAGIC_LENGTH - _FOOTER.size
    if at < _MAGIC_LENGTH:
        return None
    f.seek(at)
    opcode, length, summary_start, _, summary_crc = _FOOTER.unpack(f.read(_FOOTER.size))
    ok = opcode == _FOOTER_OPCODE and length == 20 and f.read(_MAGIC_LENGTH) == _MAGIC
    return (at, summary_start, summary_crc) if ok else None


def _crc(f: BinaryIO, start: int, end: int) -> int:
    f.seek(start)
    crc, left = 0, end - start
    while left > 0:
        block = f.read(min(left, 1 << 20))
        if not block:
            break
        crc, left = zlib.crc32(block, crc), left - len(block)
    return crc


def _summary_crc_problem(f: BinaryIO) -> str | None:
    """Why the summary cannot be trusted (its CRC, over the summary and the footer's fields before it, fails);
    None when it holds or the writer wrote none (0)."""
    footer = _footer(f)
    if footer is None:
        return "no footer and magic at the end of the file: read in order"
    at, start, want = footer
    if start == 0 or want == 0:
        return None
    if not _MAGIC_LENGTH <= start <= at:
        return f"the footer's summary offset {start} lies outside the file"
    got = _crc(f, start, at + _FOOTER.size - 4)
    return None if got == want else f"the summary's CRC fails ({got:08x}, written {want:08x}): read in order"


def _data_crc_problem(f: BinaryIO) -> str | None:
    """Why the data section is damaged (its CRC fails: damage outside the chunks, whose own CRCs held); None when
    it holds or the writer wrote none (0)."""
    footer = _footer(f)
    if footer is None:
        return "no footer at the end of the file"
    at, start, _ = footer
    end = (start or at) - _DATA_END.size
    if end < _MAGIC_LENGTH:
        return "no data end record"
    f.seek(end)
    opcode, length, want = _DATA_END.unpack(f.read(_DATA_END.size))
    if opcode != _DATA_END_OPCODE or length != 4:
        return "no data end record before the summary"
    if want == 0:
        return None
    got = _crc(f, 0, end)
    return None if got == want else (f"the data section's CRC fails ({got:08x}, written {want:08x}): damage "
                                     "outside the chunks, whose messages hold")


def run_metadata(path: str | Path) -> dict[str, str] | None:
    """The run a finished log holds (its RUN_METADATA record: run_id, namespace), None without one."""
    with open(path, "rb") as f:
        try:
            records = list(SeekingReader(f).iter_metadata())
        except Exception:  # noqa: BLE001 — no summary (a killed recorder) or not MCAP: no record to read
            return None
    return next((dict(m.metadata) for m in records if m.name == RUN_METADATA), None)
