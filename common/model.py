"""Typed values the stage cores exchange in process.

Frozen dataclasses holding numpy arrays: cheap to build in the planning loop, and the one
vocabulary shared by the cores, the pipeline and the message conversions
(`common/messages.py` mirrors them on the wire). Units: SI, radians; Frenet d left positive.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Literal, get_args

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]

#: The Decision Governor's policies by name: its config, its node's `--policy`, a live switch and the benches.
PolicyName = Literal["cost", "risk", "hysteresis"]
POLICY_NAMES: tuple[str, ...] = get_args(PolicyName)


# -- inputs (map frame) ----------------------------------------------------------------
class ObjectKind(StrEnum):
    VEHICLE = "vehicle"
    PEDESTRIAN = "pedestrian"


@dataclass(frozen=True)
class RoadUser:
    """A road user's box in the map frame: centre (x, y) [m], yaw [rad], speed along yaw [m/s], length and width [m].
    As perceived (`PerceivedObject`) or as the simulated world has it (its true obstacles)."""

    id: str
    kind: ObjectKind
    x: float
    y: float
    yaw: float
    speed: float
    length: float
    width: float


@dataclass(frozen=True)
class PerceivedObject(RoadUser):
    """One perceived road user in the map frame; (x, y) is its centre [m].

    `future`: where it will be, (k, 3) rows (τ [s] after the frame, x, y [m] of the centre) — an oracle's
    prediction, the recorded future of a CommonRoad obstacle (`--prediction recorded`), which the Data Processor
    then predicts with; None: none (it predicts at constant velocity). Not compared: an array has no truth value."""

    future: Array | None = field(default=None, compare=False)


@dataclass(frozen=True)
class EgoState:
    """Ego state in the map frame at its centre of mass (the bicycle model's reference point)."""

    x: float
    y: float
    yaw: float
    speed: float
    steer: float = 0.0
    accel: float = 0.0
    stamp: float = 0.0  # [s]


@dataclass(frozen=True)
class RoadLimits:
    """Drivable lateral range of the road [m] (for the road edge, not the ego's reference point).

    `right`/`left` hold everywhere unless `profile` is given: rows (s [m], right [m], left [m]) with s
    increasing, linearly interpolated between rows and held beyond the first and last row (a real road
    narrows and widens along s). With a profile, `right`/`left` are its envelope (lowest right, highest left).
    """

    right: float
    left: float
    profile: tuple[tuple[float, float, float], ...] = ()

    @classmethod
    def along(cls, s: Sequence[float], right: Sequence[float], left: Sequence[float]) -> RoadLimits:
        """Limits varying along s; the envelope as `right`/`left`."""
        rows = tuple((float(a), float(b), float(c)) for a, b, c in zip(s, right, left, strict=True))
        if not rows:
            raise ValueError("a road profile needs at least one row")
        return cls(right=min(r[1] for r in rows), left=max(r[2] for r in rows), profile=rows)

    def at(self, s: ArrayLike) -> tuple[Array, Array]:
        """(right, left) limits at the stations s [m], arrays shaped like s."""
        q = np.asarray(s, dtype=np.float64)
        if not self.profile:
            return np.full(q.shape, self.right), np.full(q.shape, self.left)
        p = np.asarray(self.profile, dtype=np.float64)
        return np.interp(q, p[:, 0], p[:, 1]), np.interp(q, p[:, 0], p[:, 2])

    def narrowest(self, s_lo: float, s_hi: float) -> tuple[float, float]:
        """The tightest (right, left) over [s_lo, s_hi] [m]: the highest right limit and the lowest left one."""
        if not self.profile:
            return self.right, self.left
        p = np.asarray(self.profile, dtype=np.float64)
        inside = p[(p[:, 0] > s_lo) & (p[:, 0] < s_hi)]
        right, left = self.at(np.array([s_lo, s_hi]))
        return (float(max(right.max(), inside[:, 1].max(initial=-np.inf))),
                float(min(left.min(), inside[:, 2].min(initial=np.inf))))


@dataclass(frozen=True)
class Grid:
    """Planning knots s_k = s0 + k·Δs, k = 0..n−1 [m]."""

    s0: float
    ds: float
    n: int

    @property
    def s(self) -> Array:
        return self.s0 + self.ds * np.arange(self.n, dtype=np.float64)


# -- Data Processor output (Frenet) ----------------------------------------------------
class ObstacleKind(StrEnum):
    VEHICLE = "vehicle"
    PEDESTRIAN = "pedestrian"  # a lone pedestrian
    PEDESTRIAN_CLUSTER = "pedestrian_cluster"  # DBSCAN cluster, outline = convex hull


@dataclass(frozen=True)
class EgoFrenet:
    """Ego in the Frenet frame: s, d [m], φ heading relative to the path tangent [rad]."""

    s: float
    d: float
    phi: float
    speed: float


@dataclass(frozen=True)
class FrenetObstacle:
    """An obstacle in the Frenet frame.

    `outline` is the closed safety-augmented outline (box or hull) as [s, d] vertices;
    `points` the edge points interpolated along it (the paper's 𝒪_t entries);
    `footprint` the true outline (no buffer), used for collision checks and plots.
    For dynamic obstacles `predicted_d[k]` is the predicted lateral position d̂_k at the
    knots its constant-velocity prediction reaches within the time horizon, NaN elsewhere,
    and `prediction` is the (t [s], s, d) trajectory.
    """

    id: str
    kind: ObstacleKind
    members: tuple[str, ...]
    s: float
    d: float
    heading: float
    speed: float
    vs: float  # ṡ [m/s]
    vd: float  # ḋ [m/s]
    outline: Array
    points: Array
    footprint: Array
    dynamic: bool
    predicted_d: Array | None = None
    prediction: Array | None = None

    @property
    def s_min(self) -> float:
        return float(self.points[:, 0].min())

    @property
    def s_max(self) -> float:
        return float(self.points[:, 0].max())

    @property
    def d_min(self) -> float:
        return float(self.points[:, 1].min())

    @property
    def d_max(self) -> float:
        return float(self.points[:, 1].max())

    @property
    def goes_along(self) -> bool:
        """A vehicle moving forward along the path (ṡ > 0 and ṡ ≥ |ḋ|), as the ego does."""
        return self.kind is ObstacleKind.VEHICLE and self.vs > 0.0 and self.vs >= abs(self.vd)


@dataclass(frozen=True)
class FrenetScene:
    """Everything the Data Processor hands downstream for one cycle."""

    ego: EgoFrenet
    static: tuple[FrenetObstacle, ...]
    dynamic: tuple[FrenetObstacle, ...]
    grid: Grid
    road: RoadLimits

    @property
    def obstacles(self) -> tuple[FrenetObstacle, ...]:
        return self.static + self.dynamic


# -- Decision Governor output ----------------------------------------------------------
class Side(StrEnum):
    LOWER = "lower"  # obstacle bounds the corridor from below (ego passes to its left)
    UPPER = "upper"  # obstacle bounds the corridor from above (ego passes to its right)
    RISK = "risk"  # left to the optimizer as a risk term
    BLOCKED = "blocked"  # neither gap fits the ego


@dataclass(frozen=True)
class Partition:
    """Disjoint 𝒪^lb / 𝒪^ub / risk / blocked sets of static obstacle ids."""

    lower: tuple[str, ...]
    upper: tuple[str, ...]
    risk: tuple[str, ...]
    blocked: tuple[str, ...]
    policy: str

    def side_of(self, obstacle_id: str) -> Side | None:
        for side in Side:
            if obstacle_id in getattr(self, side.value):
                return side
        return None


# -- Boundary Generator output ---------------------------------------------------------
@dataclass(frozen=True)
class Corridor:
    """Bounds d_lb[k] ≤ d ≤ d_ub[k] for the ego's reference point at the knots s[k] [m].

    `blocked[k]` is true where no position fits (d_lb > d_ub, or a blocking obstacle).
    """

    s: Array
    d_lb: Array
    d_ub: Array
    blocked: NDArray[np.bool_]

    @property
    def first_blocked_s(self) -> float | None:
        """s of the first blocked knot [m], None when the corridor is open."""
        idx = np.flatnonzero(self.blocked)
        return None if idx.size == 0 else float(self.s[idx[0]])


# -- Path Optimizer output -------------------------------------------------------------
class PathStatus(StrEnum):
    OPTIMAL = "optimal"
    SLACKED = "slacked"  # feasible only with slack α on the corridor bounds
    FALLBACK = "fallback"  # the solver failed; a safe path, flagged
    BLOCKED = "blocked"  # the corridor is closed at `PathResult.stop_s`; the path is valid only before it


@dataclass(frozen=True)
class Path:
    """A local path at the knots: Frenet s, d [m], φ, u [rad]; map x, y [m], yaw [rad], κ [1/m]."""

    s: Array
    d: Array
    phi: Array
    u: Array  # length n−1: u_k acts between knots k and k+1
    x: Array
    y: Array
    yaw: Array
    kappa: Array


@dataclass(frozen=True)
class PathResult:
    status: PathStatus
    path: Path
    cost: float
    iterations: int
    solve_ms: float
    max_slack: float = 0.0
    solver: str = "ipopt"
    message: str = ""
    stop_s: float | None = None  # BLOCKED: s of the first blocked knot [m]; the ego must stop before it


@dataclass(frozen=True)
class StageTimings:
    """Wall time per stage [ms], named by the stage's package (the paper's DP, DG, BG and PO)."""

    perception_proc: float = 0.0
    decision: float = 0.0
    bounds: float = 0.0
    optimizer: float = 0.0

    @property
    def total(self) -> float:
        return self.perception_proc + self.decision + self.bounds + self.optimizer

    def by_stage(self) -> dict[str, float]:
        """{stage package: wall time [ms]}, in the pipeline's order."""
        return {"perception_proc": self.perception_proc, "decision": self.decision, "bounds": self.bounds,
                "optimizer": self.optimizer}


@dataclass(frozen=True)
class CycleResult:
    """One planning cycle DP → DG → BG → PO."""

    scene: FrenetScene
    partition: Partition
    corridor: Corridor
    result: PathResult
    timings: StageTimings = field(default_factory=StageTimings)
