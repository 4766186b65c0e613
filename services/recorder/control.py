"""The run's controls in the live view: which policy and which governor instance decide, read and changed from
the viewer (the live server's services `swap_policy` and `hand_over`, its parameters `run_id` and `decision.*`).

Every change goes through remote/swap.py, the admin path `fcp swap` takes, with the recorder's run id: only
this run's governors switch, and a recorder outside any run reaches every run's, as `fcp swap` without a run
id does. `hand_over` asks the run's supervisor for the new governor, as `fcp swap --replace` does (and, where
no supervisor answers, starts it detached and says so). Each call is published as an AdminEvent on
topics.events(v, "recorder"), so the MCAP log holds it beside the governors' own events, and is answered with
the lines `fcp swap` prints. One change at a time: a call while a hand-over (or a switch) runs is refused at
once. A bad request is answered {"ok": false, "error": ...} and said in a Status message, rather than as the
protocol's service-call failure, which Lichtblick's player drops (its panel would wait for ever).

This module knows nothing of the SDK: `services/recorder/live.py` turns its values into Foxglove services and
parameters; `say` and `publish` are the live server's status and parameter-update calls.
"""

from __future__ import annotations

import contextlib
import json
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any

from common import topics
from common.messages import AdminEventMsg, Header
from common.model import POLICY_NAMES
from common.transport import ServiceRuntime
from common.usage import UsageError
from remote.swap import active_governor, governor_states, replace_governor, switch_policy
from remote.swap_report import swap_lines

SWAP_POLICY, HAND_OVER = "swap_policy", "hand_over"
RUN_ID, POLICY, GOVERNOR, EPOCH, INSTANCES = "run_id", "decision.policy", "decision.governor", "decision.epoch", \
    "decision.instances"
PARAMETERS = (RUN_ID, POLICY, GOVERNOR, EPOCH, INSTANCES)
SETTABLE = (POLICY,)
HAND_OVER_TIMEOUT = 30.0  # [s] fcp swap's default: a hand-over took 6.5 s p50, 13.7 s at most on a loaded machine
SWITCH_TIMEOUT = 5.0  # [s] for every governor to answer a policy switch
QUERY_TIMEOUT = 1.0  # [s] for the governors' states (a parameter read)
REFRESH_DEBOUNCE = 0.1  # [s] an AdminEvent burst (take_over, handed_over, shutdown) makes one parameter update

Value = str | int | list[str]
Say = Callable[[str, str], None]  # (text, level: "info" | "warning" | "error")
Publish = Callable[[dict[str, Value]], None]

DIALECT = "https://json-schema.org/draft/2020-12/schema"
REQUEST_SCHEMA: dict[str, Any] = {
    "$schema": DIALECT, "title": "fcp.PolicyRequest", "type": "object", "required": ["policy"],
    "properties": {"policy": {"type": "string", "enum": list(POLICY_NAMES), "description": "decision policy"}},
}
RESPONSE_SCHEMA: dict[str, Any] = {
    "$schema": DIALECT, "title": "fcp.SwapResponse", "type": "object", "required": ["ok"],
    "properties": {
        "ok": {"type": "boolean", "description": "the swap was made"},
        "text": {"type": "string", "description": "what `fcp swap` prints for it"},
        "error": {"type": "string", "description": "why nothing was changed (ok false)"},
        "result": {"type": "object", "description": "what `fcp swap --json` prints for it",
                   "properties": {"service": {"type": "string"}, "replace": {"type": "boolean"},
                                  "policy": {"type": "string"}}},
    },
}
SERVICES = (SWAP_POLICY, HAND_OVER)  # fcp swap decision P; fcp swap decision P --replace


class RequestError(ValueError):
    """A viewer request that changes nothing; str() is the one-line reason sent back."""


def policy_request(payload: bytes) -> str:
    """The policy a `swap_policy` / `hand_over` request names: a JSON object {"policy": NAME}."""
    try:
        req = json.loads(payload)
    except (ValueError, UnicodeDecodeError) as err:
        raise RequestError(f'malformed request: not JSON ({err}); send {{"policy": NAME}}') from None
    if not isinstance(req, dict) or set(req) != {"policy"}:
        raise RequestError(f'malformed request {_short(payload)}: send {{"policy": NAME}}, NAME one of '
                           f'{", ".join(POLICY_NAMES)}')
    return checked_policy(req["policy"])


def checked_policy(value: object) -> str:
    """`value` if it names a decision policy; RequestError otherwise."""
    if value not in POLICY_NAMES:
        raise RequestError(f"unknown policy {value!r}; known: {', '.join(POLICY_NAMES)}")
    return str(value)


def governor_parameters(run_id: str, states: Sequence[Mapping[str, Any]]) -> dict[str, Value]:
    """The parameters from the governors' states (the `policy` admin answers): the run, and the policy,
    instance and epoch of the governor that decides now ("" and 0 when none does), every instance in a line."""
    active = active_governor([dict(s) for s in states]) or {}
    return {RUN_ID: run_id, POLICY: str(active.get("policy", "")), GOVERNOR: str(active.get("instance", "")),
            EPOCH: int(active.get("epoch", 0)),
            INSTANCES: [f"{s.get('instance')}: {s.get('role')}, {s.get('policy')}, epoch {s.get('epoch')}"
                        for s in states]}


def _short(payload: bytes) -> str:
    text = payload.decode(errors="replace")
    return text if len(text) <= 60 else text[:57] + "..."


class RunControl:
    """The viewer's controls of one recorder's run (see the module). Its calls block their caller (the live
    server runs each on a thread of its own) and are safe from any thread."""

    def __init__(self, rt: ServiceRuntime, say: Say, publish: Publish):
        self.rt, self.say, self.publish = rt, say, publish
        self.events = rt.publisher(topics.events(rt.namespace, "recorder"), AdminEventMsg)
        self._busy = threading.Lock()  # one change at a time
        self._doing = ("", 0.0)  # what holds it and since when [s, monotonic], for the refusal
        self._changed = threading.Event()
        self._closed = threading.Event()
        self._refresher = threading.Thread(target=self._refresh, name="viewer-parameters", daemon=True)
        self._refresher.start()

    # -- services ----------------------------------------------------------------------
    def call(self, service: str, payload: bytes, client: int) -> dict[str, Any]:
        """Answer a service call (its JSON response); the change, if any, made through remote/swap.py."""
        try:
            policy = policy_request(payload)
            with self._exclusive(f"{service} {policy}"):
                if service == HAND_OVER:
                    result = replace_governor(self.rt.session, self.rt.settings, policy, HAND_OVER_TIMEOUT,
                                              progress=lambda t: self.say(t, "info"),
                                              notice=lambda t: self.say(t, "warning"))
                else:
                    result = switch_policy(self.rt.session, self.rt.namespace, policy, SWITCH_TIMEOUT,
                                           self.rt.run_id)
        except (RequestError, UsageError) as err:
            return self._refused(service, payload, client, str(err))
        text = "\n".join(swap_lines(result))
        self._announce(service, payload, client, ok=True, text=text)
        self.changed()
        return {"ok": True, "text": text, "result": result}

    # -- parameters --------------------------------------------------------------------
    def parameters(self) -> dict[str, Value]:
        """Every parameter, from the governors' answers now (of this run: another run's refuse)."""
        states, _ = governor_states(self.rt.session, self.rt.namespace, timeout=QUERY_TIMEOUT, run_id=self.rt.run_id)
        return governor_parameters(self.rt.run_id, states)

    def set_parameters(self, values: Mapping[str, object], client: int) -> dict[str, Value]:
        """Set `decision.policy` (a policy switch, as `swap_policy`); the others are read-only. Returns every
        parameter after it (a refused change is said in a Status message and leaves the values as they were)."""
        for name, value in values.items():
            payload = json.dumps({name: value}).encode()
            try:
                if name not in SETTABLE:
                    raise RequestError(f"{name} is read-only" if name in PARAMETERS
                                       else f"no parameter {name!r} (parameters: {', '.join(PARAMETERS)})")
                policy = checked_policy(value)
                with self._exclusive(f"set {POLICY} {policy}"):
                    result = switch_policy(self.rt.session, self.rt.namespace, policy, SWITCH_TIMEOUT,
                                           self.rt.run_id)
                self._announce("set_parameters", payload, client, ok=True, text="\n".join(swap_lines(result)))
            except (RequestError, UsageError) as err:
                self._refused("set_parameters", payload, client, str(err))
        return self.parameters()

    def changed(self) -> None:
        """The governors changed (a viewer call, or an AdminEvent of theirs): parameter subscribers get the
        new values shortly, from a thread of this object's (the caller is never held up by the query)."""
        self._changed.set()

    def close(self) -> None:
        self._closed.set()
        self._changed.set()
        self._refresher.join(timeout=5.0)

    # -- internals ---------------------------------------------------------------------
    @contextlib.contextmanager
    def _exclusive(self, what: str) -> Iterator[None]:
        """Hold the one-change lock for a `with` block; RequestError at once while another change runs."""
        if not self._busy.acquire(blocking=False):
            doing, since = self._doing
            raise RequestError(f"refused: {doing} is running (for {time.monotonic() - since:.1f} s); "
                               "try again once it ends")
        self._doing = (what, time.monotonic())
        try:
            yield
        finally:
            self._busy.release()

    def _refused(self, service: str, payload: bytes, client: int, error: str) -> dict[str, Any]:
        self.say(f"{service}: {error}", "error")
        self._announce(service, payload, client, ok=False, text=error)
        return {"ok": False, "error": error}

    def _announce(self, service: str, payload: bytes, client: int, *, ok: bool, text: str) -> None:
        self.rt.log.info("viewer %s %s (client %d): %s", service, _short(payload), client, text)
        self.events.put(AdminEventMsg(header=Header.for_cycle(0), service="recorder", instance=self.rt.instance,
                                      event=service, detail={"request": _short(payload), "client": str(client),
                                                             "ok": str(ok).lower(), "text": text}))

    def _refresh(self) -> None:
        while True:
            self._changed.wait()
            if self._closed.is_set():
                return
            time.sleep(REFRESH_DEBOUNCE)
            self._changed.clear()
            try:
                self.publish(self.parameters())
            except Exception as err:  # noqa: BLE001 — a closing session: the next change tries again
                self.rt.log.debug("parameter update: %s", err)
