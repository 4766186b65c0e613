"""What either backend of the vehicle bridge publishes for the planner: the route (also answered to a
query, so a stage that starts late gets it), the ego's VehicleState, the perception frames and its events."""

from __future__ import annotations

from collections.abc import Sequence

from common import topics
from common.messages import AdminEventMsg, Header, ObjectListMsg, ReferencePathMsg, VehicleParams, VehicleStateMsg
from common.model import EgoState, PerceivedObject
from common.scenario import Scenario, Vehicle
from common.transport import ServiceRuntime
from services.vehicle_bridge.runner import Tick

SERVICE = "vehicle_bridge"


class BridgeOutputs:
    """The bridge's publishers; the route message is built once and re-sent as it is."""

    def __init__(self, rt: ServiceRuntime, scenario: Scenario, vehicle: Vehicle | VehicleParams):
        v = rt.namespace
        self.rt, self.vehicle = rt, vehicle
        self._route = rt.publisher(topics.reference(v), ReferencePathMsg)
        self._state = rt.publisher(topics.vehicle_state(v), VehicleStateMsg)
        self._objects = rt.publisher(topics.objects(v), ObjectListMsg)
        self._events = rt.publisher(topics.events(v, SERVICE), AdminEventMsg)
        self.reference = ReferencePathMsg.from_scenario(scenario, Header.for_cycle(0))
        self.frame = 0  # the latest perception frame published by `publish`

    def serve_route(self) -> None:
        """Answer route queries from now on and publish the route once (at the start)."""
        self.rt.queryable(topics.reference(self.rt.namespace), lambda: self.reference)
        self.reference = self._route.put(self.reference)

    def route(self) -> None:
        self._route.put(self.reference)

    def state(self, ego: EgoState, frame: int) -> None:
        """The ego's VehicleState, in the cycle of the latest perception frame."""
        self._state.put(VehicleStateMsg.from_ego(ego, self.vehicle, Header.for_cycle(frame)))

    def objects(self, frame: int, objects: Sequence[PerceivedObject], ego: EgoState) -> int:
        """Perception frame `frame`; returns its publish stamp [ns]."""
        return self._objects.put(ObjectListMsg.from_perception(objects, ego, Header.for_cycle(frame))).header.stamp_ns

    def publish(self, tick: Tick) -> tuple[int, int] | None:
        """What a world step made due, the frame first (the state carries the latest frame's cycle);
        returns (frame, publish stamp [ns]) when a perception frame went out."""
        sent = None
        if tick.perception is not None:
            p, self.frame = tick.perception, tick.perception.frame
            sent = p.frame, self.objects(p.frame, p.objects, p.ego)
        if tick.state is not None:
            self.state(tick.state, self.frame)
        return sent

    def event(self, event: str, frame: int, **detail: str) -> None:
        self._events.put(AdminEventMsg(header=Header.for_cycle(frame), service=SERVICE, instance=self.rt.instance,
                                       event=event, detail=detail))
