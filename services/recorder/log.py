"""Writing the recorder's entries into an MCAP file, and reading a log back (`fcp inspect`,
`fcp replay`, tests).

A file the recorder finished is read through its summary, chunk CRCs checked. One whose
recorder was killed has no summary: its records are then read linearly up to the torn end
(`complete` False), which loses only what the recorder had not flushed yet.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO, TypeVar

from mcap.reader import NonSeekingReader, SeekingReader
from mcap.stream_reader import CRCValidationError
from mcap.writer import CompressionType, Writer
from pydantic import BaseModel

from common.codec import DecodeError, decode
from common.messages import message_for_key
from services.recorder.core import PROFILE, ChannelSpec, Entry

COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}

M = TypeVar("M", bound=BaseModel)
RUN_METADATA = "fcp.run"  # the MCAP metadata record naming the run: {"run_id", "namespace"}


class LogWriter:
    """An MCAP file of `Entry`s: channels and schemas registered on first use, one per topic / name."""

    def __init__(self, stream: BinaryIO, chunk_size: int = 4 * 1024 * 1024, compression: str = "zstd",
                 run: Mapping[str, str] | None = None):
        self.writer = Writer(stream, chunk_size=chunk_size, compression=COMPRESSION[compression])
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
    complete: bool  # False: no summary (a killed recorder), read up to the torn end
    problem: str | None  # why linear reading stopped early, for an incomplete file

    def topics(self) -> list[str]:
        return sorted({m.topic for m in self.messages})

    def on(self, topic: str) -> list[LogMessage]:
        return [m for m in self.messages if m.topic == topic]

    def decoded(self, topic: str, model: type[M] | None = None) -> Iterator[tuple[LogMessage, M]]:
        """(message, decoded value) of every valid message on `topic` (type from the key when None)."""
        model = model or message_for_key(topic)
        if model is None:
            raise LogError(f"{topic}: no message type for this key")
        for m in self.messages:
            if m.topic == topic:
                try:
                    yield m, m.decode(model)
                except DecodeError:
                    continue


def _message(schema, channel, msg) -> LogMessage:
    return LogMessage(topic=channel.topic, log_time=msg.log_time, publish_time=msg.publish_time,
                      sequence=msg.sequence, data=bytes(msg.data), schema=None if schema is None else schema.name,
                      encoding=channel.message_encoding)


def read_log(path: str | Path, validate_crcs: bool = True) -> RecordedLog:
    """Every message of the MCAP file at `path`; LogError when it is not MCAP or a CRC fails."""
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
        if summary is not None and summary.chunk_indexes:
            try:
                msgs = [_message(*t) for t in reader.iter_messages(log_time_order=True)]
            except CRCValidationError as err:
                raise LogError(f"{path}: {err}") from None
            except Exception:  # noqa: BLE001, S110 — a damaged index or length: read the records linearly
                pass
            else:
                return RecordedLog(path, msgs, complete=True, problem=None)
        f.seek(0)
        msgs, problem = [], None
        try:
            for t in NonSeekingReader(f, validate_crcs=validate_crcs).iter_messages(log_time_order=False):
                msgs.append(_message(*t))
        except CRCValidationError as err:
            problem = f"stopped at a chunk whose CRC fails: {err}"
        except Exception as err:  # noqa: BLE001 — any damage ends the linear read where it starts
            problem = f"torn or damaged at a record ({type(err).__name__})"
        msgs.sort(key=lambda m: m.log_time)
        return RecordedLog(path, msgs, complete=False, problem=problem)


def run_metadata(path: str | Path) -> dict[str, str] | None:
    """The run a finished log holds (its RUN_METADATA record: run_id, namespace), None without one."""
    with open(path, "rb") as f:
        try:
            records = list(SeekingReader(f).iter_metadata())
        except Exception:  # noqa: BLE001 — no summary (a killed recorder) or not MCAP: no record to read
            return None
    return next((dict(m.metadata) for m in records if m.name == RUN_METADATA), None)
