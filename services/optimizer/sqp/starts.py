"""The SQP's starts past the risk rows: the risk terms make the NLP non-convex (each risk row can be passed on
either side, and the start decides which minimum the iterations reach), so a converged path is tried again from
the other side of the rows it passes closely (services/optimizer/sqp/solver.py keeps the cheapest minimum)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from common.model import Array
from services.optimizer.problem import NlpData, tracked
from services.optimizer.sqp.nlp import Boxes, CallData, Iterate, StageNlp

HOMOTOPIES = 2
"""Risk rows passed on each side by a start of their own."""
SIDE_GAP = 0.55
"""[ego widths] a path within this of a risk row is tried from its other side (1 m for a 1.8 m car)."""
SIDE_RAMP = 10
"""Knots over which such a start leaves and rejoins the guess."""

Start = tuple[Array, Array, Array]
"""A start of the SQP iterations: u [rad], d [m], φ [rad] over the stages k = 1..n−1."""


def other_sides(nlp: StageNlp, call: CallData, b: Boxes, data: NlpData, x: Iterate) -> list[Start]:
    """Starts (u, d, φ) from the other side of each of the `HOMOTOPIES` risk rows that cost the path x most
    and that it passes within `SIDE_GAP` ego widths somewhere (from both sides of one it runs along): x's d
    pushed at least that far past the row where it is closer — and, where x runs on the row's crest only over
    a stretch (|d − d̂| below √ε, the row's curvature negative), past it on that stretch alone: the path may
    leave the row's one side for its other halfway (ramped in and out over `SIDE_RAMP` knots, kept in the
    corridor, tracked by the model: `problem.tracked`)."""
    gap = x.d - call.risk_d  # d − d̂
    weight = (call.risk_w / (gap * gap + nlp.config.dyn_eps)).sum(axis=1)
    knots = np.arange(nlp.nk)
    near = SIDE_GAP * nlp.ego.width
    crest = float(np.sqrt(nlp.config.dyn_eps))
    starts: list[Start] = []

    def push(on: NDArray[np.intp], gaps: Array, side: float) -> None:
        lift = np.maximum(near - side * gaps, 0.0) * side
        offset = np.interp(knots, np.r_[on[0] - SIDE_RAMP, on, on[-1] + SIDE_RAMP], np.r_[0.0, lift, 0.0])
        pushed = np.clip(x.d + offset, b.lb, b.ub)
        u_t, d_t, phi_t = tracked(call.d0, call.phi0, np.r_[call.d0, pushed], data, nlp.ego, nlp.config, nlp.ds)
        starts.append((u_t, d_t[1:], phi_t[1:]))

    for i in np.argsort(-weight, kind="stable")[:HOMOTOPIES]:
        on = np.flatnonzero(call.risk_w[i] > 0)
        if weight[i] <= 0.0 or not len(on) or np.abs(gap[i, on]).min() >= near:
            continue
        mean = float(np.mean(gap[i, on]))
        # the side x does not pass it on; both where x runs along it (a crest: the stationary point there is a
        # saddle or worse)
        for side in (1.0, -1.0) if abs(mean) < 0.5 * near else (-1.0 if mean >= 0.0 else 1.0,):
            push(on, gap[i, on], side)
        on_crest = on[np.abs(gap[i, on]) < crest]
        if 0 < len(on_crest) < len(on):
            # the longest run of crest knots, crossed to the row's other side there
            runs = np.split(on_crest, np.flatnonzero(np.diff(on_crest) > 1) + 1)
            run = max(runs, key=len)
            push(run, gap[i, run], -1.0 if float(np.mean(gap[i, run])) >= 0.0 else 1.0)
    return starts
