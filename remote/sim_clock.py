"""The run's simulated clock, seen from outside: the lockstep bridge's admin `clock` (services/vehicle_bridge/
sim_node.py) — its state, a pause between two cycles, the resume — and `held`, the pause a swap is made in.

Under the sim clock a swap made while the drive runs lands on whatever cycle is in flight when it arrives, which
depends on the machine's load. Made with the clock paused between two cycles (no scene, partition or corridor
in flight), it takes effect at that cycle in every run alike; under the wall clock there is nothing to pause.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import zenoh

from common import topics
from common.transport import query_admin
from common.usage import UsageError

BRIDGE = "vehicle_bridge"
POLL = 0.02  # [s] between two looks at a clock that is to pause


@dataclass(frozen=True)
class ClockState:
    """The bridge's answer: the clock it runs, where it stands, whether it is paused and where it pauses next."""

    clock: str  # "sim" (lockstep) or "wall"
    t: float  # [s] simulated time
    step: int  # the next control step
    frame: int  # the id of the next perception frame: a swap made while paused takes effect from its cycle
    paused: bool
    pause_at: float | None
    finished: bool  # the drive has ended: it will not pause again
    resent: int  # steps sent again so far (an answer lost on the way)


def clock_state(session: zenoh.Session, ns: str, run_id: str = "", timeout: float = 2.0,
                **params: str) -> ClockState | None:
    """The lockstep bridge's clock (after `params`: pause=T, resume); None where no bridge answers (a wall-clock
    or MuSHR bridge has no such admin)."""
    for reply in query_admin(session, topics.admin(ns, BRIDGE, "clock"), parameters=params, timeout=timeout,
                             run_id=run_id, expect=1):
        result = reply.result
        if isinstance(result, zenoh.ReplyError):
            raise UsageError(f"the vehicle bridge refused: {result.payload.to_bytes().decode(errors='replace')}")
        body = json.loads(result.payload.to_bytes())
        return ClockState(clock=str(body["clock"]), t=float(body["t"]), step=int(body["step"]),
                          frame=int(body["frame"]), paused=bool(body["paused"]),
                          pause_at=None if body["pause_at"] is None else float(body["pause_at"]),
                          finished=bool(body["finished"]), resent=int(body.get("resent", 0)))
    return None


def wait_paused(session: zenoh.Session, ns: str, run_id: str = "", timeout: float = 60.0) -> ClockState | None:
    """The clock's state once it is paused (None: the drive ended first); raises after `timeout` [s], also when no
    lockstep bridge answers by then."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        state = clock_state(session, ns, run_id)
        if state is not None and state.finished:
            return None
        if state is not None and state.paused:
            return state
        time.sleep(POLL)
    raise UsageError(f"the simulated clock did not pause within {timeout:g} s")


@contextmanager
def held(session: zenoh.Session, ns: str, run_id: str = "", at: float = 0.0,
         timeout: float = 60.0) -> Iterator[ClockState | None]:
    """Under the sim clock, the block runs with the clock paused at the first frame step at or after `at` [s]
    (0: the next one) and resumed after it; elsewhere (wall clock, no bridge, a drive that ended) it just runs.
    A clock paused already stays so (its holder resumes it). Yields the paused clock's state, or None."""
    state = clock_state(session, ns, run_id)
    if state is None or state.clock != "sim" or state.finished:
        yield None
        return
    if state.paused:  # held already (`fcp bench swap` pauses at times of its own): the holder resumes it
        yield state
        return
    clock_state(session, ns, run_id, pause=str(at))
    paused = wait_paused(session, ns, run_id, timeout)
    try:
        yield paused
    finally:
        if paused is not None:
            clock_state(session, ns, run_id, resume="")
