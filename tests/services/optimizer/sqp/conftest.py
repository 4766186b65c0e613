"""A small SQP problem for the unit tests of its parts: the NLP's stage numbers of a PathProblem (`Stage.numbers`)
and an iterate on the model (`Stage.iterate`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from common.model import Array, Corridor, EgoFrenet, Path
from common.scenario import Vehicle
from services.optimizer.config import OptimizerConfig
from services.optimizer.problem import NlpData, PathProblem, nlp_data, rollout
from services.optimizer.sqp.nlp import Boxes, CallData, Iterate, StageNlp
from services.optimizer.sqp.solver import ROW_GIVE

CAR = Vehicle(length=4.5, width=1.8, lf=1.1, lr=1.7, max_steer=0.6)


@dataclass(frozen=True)
class Numbers:
    data: NlpData  # the problem's numbers at the n knots
    call: CallData  # and on the SQP's stages k = 1..n−1
    boxes: Boxes  # its bounds there


@dataclass(frozen=True)
class Stage:
    """n knots Δs apart on a straight road; `nlp` the SQP's NLP for them."""

    nlp: StageNlp
    n: int
    ds: float

    @property
    def s(self) -> Array:
        return np.arange(self.n) * self.ds

    def straight_path(self, d: float) -> Path:
        """A path at d [m] parallel to the reference over the knots and 10 m beyond."""
        s = np.arange(self.n + 10) * self.ds
        zero = np.zeros(len(s))
        return Path(s=s, d=zero + d, phi=zero, u=zero[:-1], x=s, y=zero + d, yaw=zero, kappa=zero)

    def corridor(self, lb: float = -1.0, ub: float = 2.0) -> Corridor:
        return Corridor(s=self.s, d_lb=np.full(self.n, lb), d_ub=np.full(self.n, ub),
                        blocked=np.zeros(self.n, dtype=bool))

    def numbers(self, ego: EgoFrenet, corridor: Corridor | None = None, risk_d: Array | None = None,
                delta_psi_ref: Array | None = None, previous: Path | None = None) -> Numbers:
        problem = PathProblem(ego, self.corridor() if corridor is None else corridor,
                              np.zeros(self.n - 1) if delta_psi_ref is None else delta_psi_ref,
                              risk_d=np.empty((0, 0)) if risk_d is None else risk_d, previous=previous)
        data = nlp_data(problem, self.nlp.config, self.nlp.ego, self.n, self.ds)
        return Numbers(data, self.nlp.call_data(data), self.nlp.boxes(data))

    def iterate(self, numbers: Numbers, u: Array, give: float | None = None) -> Iterate:
        """The iterate of inputs u [rad] driven through the model from the ego (its model rows hold)."""
        call = numbers.call
        d, phi = rollout(call.d0, call.phi0, u, self.ds, self.nlp.ego.lr)
        return self.nlp.evaluate(call, numbers.boxes, u, d[1:], phi[1:], ROW_GIVE * self.ds**2 if give is None
                                 else give)


@pytest.fixture(scope="module")
def stage() -> Stage:
    n, ds = 30, 1.0
    return Stage(StageNlp(OptimizerConfig(), CAR, ds, n - 1), n, ds)
