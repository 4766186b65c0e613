"""What either backend of the vehicle bridge publishes for the planner: the route (also answered to a
query, so a stage that starts late gets it), the ego's VehicleState, the perception frames and its events."""

from __future__ import annotations

from collections.abc import Sequence

from common import topics
from common.messages import AdminEventMsg, Header, ObjectListMsg, ReferencePathMsg, VehicleParams, VehicleStateMsg
from common.model import EgoState, PerceivedObject
from common.scenario import Scenario, Vehicle
from common.transport import ServiceRuntime
from services.vehicle_bridge.wall import Tick
from simulation.drive import Step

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

    def state(self, ego: EgoState, frame: int, pace: float | None = None) -> None:
        """The ego's VehicleState, in the cycle of the latest perception frame."""
        self._state.put(VehicleStateMsg.from_ego(ego, self.vehicle, Header.for_cycle(frame), pace=pace))

    def objects(self, frame: int, objects: Sequence[PerceivedObject], ego: EgoState,
                sim_time: float | None = None) -> int:
        """Perception frame `frame`; returns its publish stamp [ns]."""
        header = Header.for_cycle(frame, sim_time=sim_time)
        return self._objects.put(ObjectListMsg.from_perception(objects, ego, header)).header.stamp_ns

    def publish(self, tick: Tick) -> tuple[int, int] | None:
        """What a real-time tick made due, the frame first (the state carries the latest frame's cycle);
        returns (frame, publish stamp [ns]) when a perception frame went out."""
        sent = None
        if tick.frame is not None:
            self.frame = tick.frame.id
            sent = self.frame, self.objects(self.frame, tick.frame.objects, tick.state)
        self.state(tick.state, self.frame, tick.pace)
        return sent

    def step(self, step: Step) -> int | None:
        """A lockstep step, stamped with its simulated time: the state the tracker answers (`step`), and the
        frame taken at it first; returns the frame's publish stamp [ns] when one went out."""
        sent = None
        if step.frame is not None:
            self.frame = step.frame.id
            sent = self.objects(self.frame, step.frame.objects, step.ego, sim_time=step.t)
        frame = None if step.frame is None else step.frame.id
        self._state.put(VehicleStateMsg.from_ego(step.ego, self.vehicle, Header.for_cycle(self.frame, sim_time=step.t),
                                                 step=step.index, frame=frame, pace=step.pace))
        return sent

    def preroll(self, ego: EgoState) -> None:
        """The state before a lockstep drive's first step (no step: the tracker configures, does not answer)."""
        self._state.put(VehicleStateMsg.from_ego(ego, self.vehicle, Header.for_cycle(0, sim_time=ego.stamp)))

    def event(self, event: str, frame: int, **detail: str) -> None:
        self._events.put(AdminEventMsg(header=Header.for_cycle(frame), service=SERVICE, instance=self.rt.instance,
                                       event=event, detail=detail))
