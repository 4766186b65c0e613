"""One scenario run behind the bridge: the world in fixed steps, its log, frames and report.

What the bridge node drives in real time: `tick` advances one step of `SimConfig.dt` (the world
stays frozen at t = 0 until `start`) and says what is due for publishing; `apply` hands it the
newest command; `observe_*` record what the planner sent back (for the figure and the planner
statistics); `finish` scores the run (DESIGN §6). Pure of transport: times are passed in.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from common.metrics import ObstacleFootprint, PlannerStats, RunLog, RunReport, evaluate
from common.model import Corridor, EgoState, FrenetScene, Path, PathStatus, PerceivedObject
from common.plotting import RunFrame
from common.scenario import Scenario
from services.vehicle_bridge.config import SimConfig
from services.vehicle_bridge.sim import ActuatorCommand, World

STATE_PERIOD = 0.02  # [s] of simulated time between VehicleState messages (50 Hz)


@dataclass(frozen=True)
class Perception:
    """One perception frame: its id (the cycle id of everything it starts), objects and the ego at capture."""

    frame: int
    objects: list[PerceivedObject]
    ego: EgoState


@dataclass(frozen=True)
class Tick:
    """What one step made due: the ego state to publish, a perception frame, the run's end."""

    state: EgoState | None
    perception: Perception | None
    finished: bool  # the scenario ended on this step


@dataclass
class _Seen:
    """The planner's latest outputs, for the figure."""

    path: Path | None = None
    corridor: Corridor | None = None
    scene: FrenetScene | None = None


@dataclass
class ScenarioRun:
    """A scenario driven step by step; deterministic for a seed and a command sequence."""

    scenario: Scenario
    seed: int | None = None
    config: SimConfig = field(default_factory=SimConfig)
    frame_period: float = 3.0  # [s] of simulated time between figure frames
    planner: str = "fcp"

    def __post_init__(self) -> None:
        self.seed = self.scenario.seed if self.seed is None else self.seed
        self.world = World(self.scenario, seed=self.seed, config=self.config)
        self.ref = self.world.ref
        self.rng = np.random.default_rng(self.seed)
        self.dt = self.config.dt
        self.log = RunLog()
        self.frames: list[RunFrame] = []
        self.started = False
        self.finished = False
        self.steps = 0  # ticks so far, frozen or not
        self._state_every = max(1, round(STATE_PERIOD / self.dt))
        self._frame_every = max(1, round(1.0 / (self.scenario.perception.rate_hz * self.dt)))
        self._next_frame_id = 0
        self._next_figure = 0.0
        self._command: ActuatorCommand | None = None
        self._published_ns: OrderedDict[int, int] = OrderedDict()  # frame id → ObjectList publish time
        self._path_cycles: set[int] = set()
        self._plan_ms: list[float] = []
        self._fallbacks = 0
        self._seen = _Seen()

    # -- inputs ---------------------------------------------------------------------
    def start(self) -> None:
        """Unfreeze the world (the first command with a path arrived, or the start timeout passed)."""
        self.started = True

    def apply(self, command: ActuatorCommand) -> None:
        """The newest command; applied at the next step (ignored once the run has ended)."""
        if not self.finished:
            self._command = command

    def published(self, frame: int, stamp_ns: int) -> None:
        """ObjectList `frame` went out at stamp_ns (wall clock [ns])."""
        self._published_ns[frame] = stamp_ns
        while len(self._published_ns) > 256:
            self._published_ns.popitem(last=False)

    def observe_path(self, cycle: int, status: PathStatus, path: Path, received_ns: int) -> float | None:
        """A LocalPath of `cycle` arrived at received_ns (wall clock [ns]); returns the latency from
        its ObjectList [ms], None for a cycle seen before or whose frame this run did not send."""
        self._seen.path = path
        if cycle in self._path_cycles:
            return None
        self._path_cycles.add(cycle)
        self._fallbacks += status is PathStatus.FALLBACK
        sent = self._published_ns.get(cycle)
        if sent is None:
            return None
        ms = max(received_ns - sent, 0) / 1e6
        self._plan_ms.append(ms)
        return ms

    def observe_corridor(self, corridor: Corridor) -> None:
        self._seen.corridor = corridor

    def observe_scene(self, scene: FrenetScene) -> None:
        self._seen.scene = scene

    def observe(self, seen: Corridor | FrenetScene) -> None:
        """The planner's latest corridor or scene (for the figure)."""
        if isinstance(seen, Corridor):
            self.observe_corridor(seen)
        else:
            self.observe_scene(seen)

    # -- time -----------------------------------------------------------------------
    @property
    def t(self) -> float:
        return self.world.t

    def tick(self) -> Tick:
        """One step of dt [s] (none while frozen); what it made due."""
        step = self.steps
        self.steps += 1
        is_frame = step % self._frame_every == 0
        perception = None
        if is_frame:
            perception = Perception(frame=self._next_frame_id, objects=self.world.perceive(self.rng),
                                    ego=self.world.ego_state())
            self._next_frame_id += 1
        state = self.world.ego_state() if step % self._state_every == 0 else None
        if not self.started:
            return Tick(state=state, perception=perception, finished=False)
        if self.finished:  # keep the car stopped, steering held
            veh = self.scenario.ego.vehicle
            self.world.step(self.dt, ActuatorCommand(-veh.max_decel, self.world.car.state.steer, 0.0))
            return Tick(state=state, perception=perception, finished=False)
        ego = self.world.ego_state()
        self._record(ego, is_frame)
        if is_frame and self.world.t >= self._next_figure - 0.5 * self.dt:
            self._figure()
        command, self._command = self._command, None
        self.world.step(self.dt, command)
        s_now = float(self.ref.to_frenet(np.array([ego.x, ego.y]))[0])
        if s_now >= self.scenario.goal.s or self.world.t >= self.scenario.time_limit - 1e-9:
            self.finished = True
            self._record(self.world.ego_state(), True)
            return Tick(state=state, perception=perception, finished=True)
        return Tick(state=state, perception=perception, finished=False)

    def _record(self, ego: EgoState, cycle_sample: bool) -> None:
        obstacles = [ObstacleFootprint(o.id, o.kind.value, o.footprint) for o in self.world.true_obstacles()]
        self.log.add(self.world.t, ego.x, ego.y, ego.yaw, ego.speed, obstacles, cycle_sample)

    def _figure(self) -> None:
        seen = self._seen
        if seen.path is None or seen.corridor is None:
            return  # nothing planned to show yet
        c, p = seen.corridor, seen.path
        perceived = [] if seen.scene is None else [
            self.ref.to_cartesian(o.outline[:, 0], o.outline[:, 1]) for o in seen.scene.obstacles
        ]
        self.frames.append(RunFrame(
            t=self.world.t, ego=self.world.ego_footprint(),
            obstacles=[(o.kind.value, o.footprint) for o in self.world.true_obstacles()],
            perceived=perceived, path_xy=np.c_[p.x, p.y],
            lb_xy=self.ref.to_cartesian(c.s, c.d_lb), ub_xy=self.ref.to_cartesian(c.s, c.d_ub),
        ))
        self._next_figure = self.world.t + self.frame_period

    # -- the end ----------------------------------------------------------------------
    def planner_stats(self) -> PlannerStats:
        ms = self._plan_ms
        return PlannerStats(cycles=len(self._path_cycles), plan_ms_p50=float(np.median(ms)) if ms else 0.0,
                            plan_ms_max=float(np.max(ms)) if ms else 0.0, fallbacks=int(self._fallbacks))

    def finish(self) -> RunReport:
        """The run's report (services=None: the supervisor adds them)."""
        report = evaluate(self.log, self.scenario, self.ref, self.planner, self.planner_stats())
        return report.model_copy(update={"seed": self.seed, "services": None})

    @property
    def trajectory(self) -> np.ndarray:
        return np.c_[self.log.x, self.log.y] if self.log.t else np.zeros((0, 2))
