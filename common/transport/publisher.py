"""Typed publishers: one message type on one key, each message stamped with who sent it, when, and of which run."""

from __future__ import annotations

import threading
import time
from typing import Any, Generic, cast

import zenoh

from common.codec import ENCODING, encode
from common.messages import Stamped
from common.transport.counters import Counters
from common.transport.settings import M


class TypedPublisher(Generic[M]):
    """Publishes messages of one type on one key; stamps stamp_ns, seq, source and run, keeps cycle.

    With `counters`, each message is counted as published and the time its put took goes to the latency
    window `<send_window>` (the service's Diagnostics); the Diagnostics publisher itself is not counted.
    """

    def __init__(self, key: str, model: type[M], zpub: zenoh.Publisher, *, source: str, run_id: str,
                 counters: Counters | None = None, send_window: str = ""):
        self.key, self.model = key, model
        self._zpub, self._source, self._run_id = zpub, source, run_id
        self._counters, self._send_window = counters, send_window
        self._seq = 0
        self._lock = threading.Lock()
        self._encoding = zenoh.Encoding(ENCODING)

    def put(self, msg: M) -> M:
        """Stamp and publish `msg`; returns the message as sent."""
        if type(msg) is not self.model:
            raise TypeError(f"{self.key} carries {self.model.__name__}, got {type(msg).__name__}")
        t0 = time.perf_counter()
        with self._lock:
            seq = self._seq
            self._seq += 1
        header = cast(Stamped, msg).header.model_copy(update={"stamp_ns": time.time_ns(), "seq": seq,
                                                              "source": self._source, "run": self._run_id})
        sent = msg.model_copy(update={"header": header})
        self._zpub.put(encode(sent), encoding=self._encoding)
        if self._counters is not None:
            self._counters.sent(self._send_window, (time.perf_counter() - t0) * 1e3)
        return sent

    @property
    def matched(self) -> bool:
        """True when at least one subscriber matches the key."""
        status: Any = self._zpub.matching_status  # a MatchingStatus; zenoh's stub says bool
        return bool(status.matching)
