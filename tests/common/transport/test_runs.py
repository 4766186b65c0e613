"""What belongs to another run: a message's header, an undecoded payload's header (admin queries: test_service)."""

from __future__ import annotations

import msgpack

from common.codec import encode
from common.messages import CommandMsg, Header
from common.transport.runs import foreign_message, foreign_payload


def cmd(run: str) -> CommandMsg:
    header = Header(stamp_ns=1, seq=0, source="tracker", cycle=0, run=run)
    return CommandMsg(header=header, speed=1.0, accel=0.0, steer=0.0, stop=False, reason="", path_cycle=None)


def test_a_message_of_another_run_is_foreign_and_a_process_outside_any_run_takes_all():
    assert foreign_message(cmd("a"), "a") is None
    assert foreign_message(cmd("b"), "a") == "foreign run b (this run a)"
    assert foreign_message(cmd(""), "a") == "foreign run (none) (this run a)"
    assert foreign_message(cmd("b"), "") is None
    assert foreign_message(object(), "a") is None  # no header: not judged


def test_an_undecoded_payload_is_judged_by_its_header_alone():
    assert foreign_payload(encode(cmd("a")), "a") is None
    assert foreign_payload(encode(cmd("b")), "a") == "foreign run b (this run a)"
    assert foreign_payload(msgpack.packb({"header": {"run": "b"}}), "a") == "foreign run b (this run a)"
    assert foreign_payload(msgpack.packb({"header": {}}), "a") == "foreign run (none) (this run a)"
    assert foreign_payload(b"\x00garbage", "a") is None  # no message: its consumer rejects it
    assert foreign_payload(msgpack.packb({"header": {"run": 3}}), "a") is None
    assert foreign_payload(encode(cmd("b")), "") is None
