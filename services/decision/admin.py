"""The Decision Governor's admin side (`fcp swap decision`) and its join, over the runtime's queries.

`policy` answers {service, pid, instance, policy, epoch, role}, or with `policy=NAME` switches to a fresh
policy of that name from the next cycle (an unknown name is an error reply and nothing changes; a standby
switches too); `shutdown` with `instance=ID` stops that instance, an ACTIVE governor only with `force=true`.
Every change is announced (an AdminEvent on `topics.events(v, "decision")`: take_over, handed_over, standby,
policy, shutdown). A new instance watches the partitions and corridors for `JOIN_WINDOW`, asks its peers'
states, then joins (takes over or stands by).
"""

from __future__ import annotations

from collections.abc import Callable

from common import topics
from common.messages import CorridorMsg
from common.transport import AdminRequest, ServiceRuntime
from nodekit.threads import off_worker
from services.decision.handover import Event, Governor, Peer

JOIN_WINDOW = 0.3  # [s] a new governor watches partitions and corridors before taking over (≥ a few cycles)
Announce = Callable[[Event | None], None]


def _state(rt: ServiceRuntime, gov: Governor, service: str) -> dict[str, object]:
    return {"service": service, "pid": rt.pid, **gov.state()}


def add_queries(rt: ServiceRuntime, gov: Governor, announce: Announce, service: str) -> None:
    """Answer `policy` (state, or a switch with `policy=NAME`) and `shutdown` (`instance=ID`, `force`)."""

    def on_policy(req: AdminRequest) -> dict[str, object]:
        name = req.parameters.get("policy") or (req.payload.decode().strip() if req.payload else "")
        if not name:
            return _state(rt, gov, service)
        event = gov.switch(name)  # UnknownPolicyError → error reply, nothing changes
        rt.config = gov.shown_config or rt.config
        announce(event)
        return {**_state(rt, gov, service), "old": event.detail["old"], "new": name}

    def on_shutdown(req: AdminRequest) -> dict[str, object]:
        force = req.parameters.get("force", "").lower() in ("1", "true", "yes")
        event = gov.shutdown(req.parameters.get("instance", ""), force)
        if event is not None:
            announce(event)
            rt.call_soon(rt.request_stop)  # after this reply is sent
        return {**_state(rt, gov, service), "stopping": event is not None}

    rt.add_admin("policy", on_policy)
    rt.add_admin("shutdown", on_shutdown)


def join(rt: ServiceRuntime, gov: Governor, announce: Announce, on_corridor: Callable[[CorridorMsg], None],
         service: str) -> None:
    """After the liveliness token is declared: watch the other governors' tokens, then join."""
    rt.on_token_lost(service, lambda instance: announce(gov.lost(instance)))

    def peers() -> list[Peer]:
        """Off the worker: the other instances' states (none when the query fails), and the newest corridor
        bounds built: its sides are held (under a paused sim clock no corridor comes meanwhile)."""
        corridor = rt.query_latest(topics.corridor(rt.namespace), CorridorMsg)
        if corridor is not None and corridor.governor and corridor.governor != rt.instance:
            rt.call_soon(lambda: on_corridor(corridor))
        try:
            return Peer.others(rt.query_json(topics.admin(rt.namespace, service, "policy")), rt.instance)
        except Exception as err:  # noqa: BLE001 — a closing session: nothing to join
            rt.log.debug("join query: %s", err)
            return []

    off_worker(rt, peers, lambda found: announce(gov.joined(found)), name=f"{service}-join", min_wait=JOIN_WINDOW)
