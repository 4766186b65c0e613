"""How a run id travels, and the one rule of what belongs to another run.

A run's supervisor gives its services the run id in $FCP_RUN_ID (`RUN_ENV`, `--run-id`'s default); each publisher
stamps it on the header of what it sends (`Header.run`), and an admin query carries it as its `run` parameter
(`RUN_PARAMETER`, `query_admin`'s run_id). A process outside any run (run id '') accepts every run.
"""

from __future__ import annotations

import zenoh

from common.codec import header_of
from common.messages import Header

#: The environment variable a run's supervisor sets for its services (and `--run-id`'s default).
RUN_ENV = "FCP_RUN_ID"
RUN_PARAMETER = "run"  # an admin query's run id (`query_admin`)


def _foreign(run: str, run_id: str) -> str:
    return f"foreign run {run or '(none)'} (this run {run_id})"


def foreign_message(msg: object, run_id: str) -> str | None:
    """Why `msg` is not of run `run_id` (its header's run id differs), or None to accept it. A process outside any
    run (run id '') accepts every run; a message without a header is accepted."""
    h = getattr(msg, "header", None)
    if not run_id or not isinstance(h, Header) or h.run == run_id:
        return None
    return _foreign(h.run, run_id)


def foreign_payload(payload: bytes, run_id: str) -> str | None:
    """`foreign_message` for an undecoded payload: its header's run id (`header_of`). A payload that is no message
    is not judged here (its consumer rejects it when it decodes it)."""
    if not run_id:
        return None
    header = header_of(payload)
    if header is None:
        return None
    run = header.get("run", "")
    if not isinstance(run, str) or run == run_id:
        return None
    return _foreign(run, run_id)


def foreign_query(query: zenoh.Query, run_id: str) -> str | None:
    """Why a query is of another run than `run_id` (its `run` parameter, `query_admin`'s, differs), or None to
    answer it. A query without one (a querier outside any run), or a process outside any run, answers."""
    run = query.parameters.get(RUN_PARAMETER)
    if not run or not run_id or run == run_id:
        return None
    return f"foreign run {run} (this run {run_id})"
