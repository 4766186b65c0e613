"""A node's inputs and outputs between cycles: the route asked for once, the inputs it still waits for, and
the last output kept to answer a repeated input."""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any, Generic, TypeVar, cast

from pydantic import BaseModel

from common import topics
from common.messages import ReferencePathMsg, Stamped
from common.transport import ServiceRuntime, TypedPublisher

M = TypeVar("M", bound=BaseModel)


def query_route(rt: ServiceRuntime, deliver: Callable[[ReferencePathMsg], None]) -> None:
    """Ask the bridge's route queryable once, off the worker thread (a node may start after it published)."""

    def run() -> None:
        msg = rt.query_latest(topics.reference(rt.namespace), ReferencePathMsg)
        if msg is not None:
            rt.call_soon(lambda: deliver(msg))

    threading.Thread(target=run, name=f"{rt.service}-route", daemon=True).start()


def _cycle_of(msg: BaseModel) -> int:
    """`Answering`'s default key: the cycle id in the message's Header (every stage's output has one)."""
    return cast(Stamped, msg).header.cycle


class Answering(Generic[M]):
    """A publisher that remembers what it sent last: under the sim clock a step still waiting is sent again
    (services/vehicle_bridge/lockstep.py), and a node answers a repeat of the input it handled last with that
    same output (`again`) instead of handling it twice — no state of its core changes."""

    def __init__(self, pub: TypedPublisher[M], key: Callable[[M], object] = _cycle_of):
        self.pub, self.key = pub, key
        self.last: M | None = None

    def put(self, msg: M) -> M:
        self.last = self.pub.put(msg)
        return self.last

    def again(self, key: object) -> bool:
        """When `key` (a cycle, a step) is that of the last output: sent once more (True)."""
        if self.last is None or key is None or self.key(self.last) != key:
            return False
        self.pub.put(self.last)
        return True

    def newest(self) -> M:
        """The last output, as a queryable answers it (a joining peer asks what is being taken); LookupError
        before the first."""
        if self.last is None:
            raise LookupError("nothing published yet")
        return self.last


class Waiting:
    """The inputs a node still lacks, kept in its Diagnostics notes and logged when they change."""

    def __init__(self, rt: ServiceRuntime):
        self.rt = rt
        self._missing: list[str] | None = None

    def check(self, **inputs: Any) -> list[str]:
        """Names (underscores as spaces) of the inputs that are None; [] when all are here."""
        missing = [name.replace("_", " ") for name, value in inputs.items() if value is None]
        if missing != self._missing:
            self._missing = missing
            self.rt.set_stats(notes=[f"waiting for {w}" for w in missing], ready=not missing)
            if missing:
                self.rt.log.info("waiting for %s", ", ".join(missing))
        return missing
