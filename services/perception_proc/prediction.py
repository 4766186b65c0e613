"""The dynamic obstacles' predictions in the Frenet frame: at constant velocity (a lane-following vehicle's lateral
travel bounded), or along a future given with the object (`--prediction recorded`), and the predicted d̂_k at the
planning knots. Pure."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from common.frenet import ReferencePath
from common.model import Array
from services.perception_proc.config import PerceptionConfig


def predict(
    s: Array,
    d: Array,
    vs: Array,
    vd: Array,
    behind: Array,
    ahead: Array,
    knots: Array,
    config: PerceptionConfig,
    travel: Array | None = None,
) -> tuple[Array, Array]:
    """Constant-velocity predictions in Frenet for M obstacles.

    Obstacle i is at (s_i + ṡ_i·t, d_i + clip(ḋ_i·t, ±travel_i)) at t_j = j·Δt ∈ [0, prediction_horizon]
    (travel: lateral travel bounds [m], none by default) and covers s ∈ [s_i(t) − behind_i,
    s_i(t) + ahead_i]. Returns the (M, T, 3) trajectories
    (t [s], s, d [m]) and the (M, N) d̂ [m]: at knot s_k, d_i at the earliest t_j whose extent
    covers s_k, NaN if none does. Closed form per knot, O(M·N), no search over t.
    """
    steps = int(np.floor(config.prediction_horizon / config.prediction_dt + 1e-9))
    t = np.arange(steps + 1) * config.prediction_dt
    m = len(s)
    prediction = np.empty((m, steps + 1, 3))
    prediction[:, :, 0] = t
    prediction[:, :, 1] = s[:, None] + vs[:, None] * t
    bound = (np.full(m, np.inf) if travel is None else travel)[:, None]

    def d_at(tt: NDArray[np.floating[Any]]) -> Array:  # d_i at the times tt [s], (M, ·) or broadcast
        return d[:, None] + np.clip(vd[:, None] * tt, -bound, bound)

    prediction[:, :, 2] = d_at(t)

    rel = knots[None, :] - s[:, None]  # knot relative to the centre at t = 0
    # Covered at t ⇔ −behind ≤ rel − ṡ·t ≤ ahead: a t-interval [lo, hi].
    rolling = np.abs(vs) > 1e-12
    v = np.where(rolling, vs, 1.0)[:, None]
    t_a, t_b = (rel - ahead[:, None]) / v, (rel + behind[:, None]) / v
    inside_now = (rel >= -behind[:, None]) & (rel <= ahead[:, None])
    lo = np.where(rolling[:, None], np.minimum(t_a, t_b), np.where(inside_now, 0.0, np.inf))
    hi = np.where(rolling[:, None], np.maximum(t_a, t_b), np.inf)
    first = np.ceil(np.maximum(lo, 0.0) / config.prediction_dt - 1e-9)
    reached = (first <= steps) & (np.minimum(first, steps) * config.prediction_dt <= hi + 1e-9)
    at = np.minimum(first, steps) * config.prediction_dt
    predicted_d = np.where(reached, d_at(at), np.nan)
    prediction.flags.writeable = False
    predicted_d.flags.writeable = False
    return prediction, predicted_d


def recorded(
    prediction: Array,
    predicted_d: Array,
    futures: Sequence[Array | None],
    behind: Array,
    ahead: Array,
    knots: Array,
    ref: ReferencePath,
    config: PerceptionConfig,
) -> tuple[list[Array], Array]:
    """The predictions of the M dynamic obstacles with the given futures in their place (`PerceivedObject.future`:
    rows τ [s], x, y [m] of the centre, linear between rows): for obstacle i with one, its centre at t_j = j·Δt up
    to the prediction horizon or the future's end, in Frenet, as (t, s, d) rows, and d̂_k at knot s_k the d at the
    earliest t_j whose extent [s(t_j) − behind_i, s(t_j) + ahead_i] covers s_k (NaN if none does), as `predict`
    has it for a constant velocity. The others keep their rows of `prediction` (M, T, 3) and `predicted_d` (M, N).
    All the futures' points go to the Frenet frame in one call."""
    dt = config.prediction_dt
    times: list[Array] = []
    for f in futures:
        if f is None:
            times.append(np.empty(0))
            continue
        end = min(config.prediction_horizon, float(f[-1, 0]))
        times.append(np.arange(int(np.floor(end / dt + 1e-9)) + 1, dtype=np.float64) * dt)
    xy = np.concatenate([np.c_[np.interp(t, f[:, 0], f[:, 1]), np.interp(t, f[:, 0], f[:, 2])]
                         for t, f in zip(times, futures, strict=True) if f is not None])
    fs, fd = ref.to_frenet(xy)
    out: list[Array] = list(prediction)
    d_hat = np.array(predicted_d, dtype=float)
    start = 0
    for i, (t, f) in enumerate(zip(times, futures, strict=True)):
        if f is None:
            continue
        s, d = fs[start : start + len(t)], fd[start : start + len(t)]
        start += len(t)
        rows = np.c_[t, s, d]
        rows.flags.writeable = False
        out[i] = rows
        covers = (knots[None, :] >= s[:, None] - behind[i]) & (knots[None, :] <= s[:, None] + ahead[i])
        d_hat[i] = np.where(covers.any(axis=0), d[np.argmax(covers, axis=0)], np.nan)
    d_hat.flags.writeable = False
    return out, d_hat
