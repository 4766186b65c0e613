"""The QP subproblem of one SQP iteration, solved exactly on the banded KKT system: a primal-dual active set over
the boxes on u and φ, the corridor's slack pieces and the curvature rows' penalty pieces
(services/optimizer/sqp/active_set.py), each pass one banded LU (LAPACK gbtrf/gbtrs) of the KKT matrix of size
6(n−1), half-bandwidth 4: O(n)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import get_lapack_funcs

from common.model import Array
from services.optimizer.budget import Budget
from services.optimizer.sqp.active_set import (
    BOX_PHI,
    BOX_U,
    CURVATURE_PIECE,
    SLACK_PIECE,
    ActiveSet,
    box_rule,
    row_rule,
    slack_rule,
)
from services.optimizer.sqp.nlp import Boxes, Iterate, StageNlp, shift_down, shift_up

# KKT unknowns per stage k: u_k, y_d,k, y_φ,k, z_{k+1}, d_{k+1}, φ_{k+1} (y = multipliers of the two
# model rows, z of the curvature row of knot k + 1); in this order every row couples only unknowns at
# most 4 places away.
STAGE = 6
"""KKT unknowns per stage."""
HALF_BAND = 4
"""The KKT matrix's half-bandwidth in the stage order."""
MAX_PASSES = 12
"""Active-set passes per QP; one banded solve each."""


@dataclass(frozen=True)
class QpStep:
    """A QP's solution from an iterate: `solution` (Δu, y_d, y_φ, z, Δd, Δφ interleaved per stage: [rad, multipliers
    of the model rows, of the curvature rows, m, rad]), its `active` set, and whether the last pass's matrix had the
    inertia of a convex QP as far as the sign of its determinant tells (`convex`)."""

    solution: Array
    active: ActiveSet
    convex: bool

    def parts(self) -> tuple[Array, Array, Array, Array, Array, Array]:
        """Δu, y_d, y_φ, z, Δd, Δφ per stage."""
        sol = self.solution
        return sol[0::STAGE], sol[1::STAGE], sol[2::STAGE], sol[3::STAGE], sol[4::STAGE], sol[5::STAGE]


class BandedQp:
    """The KKT matrix's layout in LAPACK's band storage for one solver's size (built once), and the QP solve."""

    def __init__(self, nlp: StageNlp):
        self.nlp = nlp
        nk = nlp.nk
        self._size = STAGE * nk
        k = np.arange(nk)
        iu, iyd, iyp, iz, i_d, ip = (STAGE * k + j for j in range(STAGE))
        ip_prev, id_prev = ip[:-1], i_d[:-1]  # φ_k, d_k of stage k ≥ 1
        iyd1, iyp1 = iyd[1:], iyp[1:]
        # KKT entries, each group's values set by `solve`: the diagonal of H and of the z rows, the model rows' J
        # (and Jᵀ), the curvature rows' entries C (rows z: +u_{k+1}, +φ_{k+1}, −u_k, −φ_k, ±a·d_{k+1}) and Cᵀ.
        diag = [(iu, iu), (ip, ip), (i_d, i_d), (iz, iz), (iu[1:], ip[:-1]), (ip[:-1], iu[1:])]
        jac = [(iyd, iu), (iyd1, id_prev), (iyd1, ip_prev), (iyd, i_d), (iyp, iu), (iyp1, ip_prev), (iyp, ip)]
        curv = [(iz[:-1], iu[1:]), (iz[:-1], ip[:-1]), (iz[:-1], iu[:-1]), (iz[1:-1], ip[:-2]), (iz[:-1], i_d[:-1])]
        groups = diag + jac + [(c, r) for r, c in jac] + curv + [(c, r) for r, c in curv]
        rows = np.concatenate([r for r, _ in groups])
        cols = np.concatenate([c for _, c in groups])
        sizes = [len(r) for r, _ in groups]
        bounds = np.cumsum([0] + sizes)
        group = {name: slice(bounds[i], bounds[i + 1]) for i, name in enumerate(
            ["h_u", "h_p", "h_d", "zz", "h_up", "h_pu"] + [f"j{i}" for i in range(7)] + [f"tj{i}" for i in range(7)]
            + [f"c{i}" for i in range(5)] + [f"ct{i}" for i in range(5)])}
        b = HALF_BAND
        self._band_shape = (3 * b + 1, self._size)
        flat = (2 * b + rows - cols) * self._size + cols  # gbsv band storage, ldab = 3b + 1
        self._at = {name: flat[part] for name, part in group.items()}  # each group's entries in the band
        # The entries of each u_k's and φ_{k+1}'s stationarity row, zeroed when it is fixed at a box; padded with
        # entry 0, which lies in the factorisation's workspace (gbsv's first rows need not be set)
        self._row_u = _row_entries(flat, rows, iu)
        self._row_p = _row_entries(flat, rows, ip)
        self._gbtrf, self._gbtrs = get_lapack_funcs(("gbtrf", "gbtrs"), (np.empty(1),))

    def solve(self, x: Iterate, b: Boxes, act: ActiveSet, give: float, budget: Budget, bounded: bool,
              y: tuple[Array, Array] | None, h_d0: Array | None = None) -> QpStep | None:
        """The SQP step from x: the QP solution and its active set (rows u, φ, slack piece, curvature; −1/0/+1 per
        stage), starting from `act`; the last pass's, unsettled, once the `budget` is spent (`bounded`: else the
        passes are counted, not cut short); None where the KKT matrix is singular. `y`: the model rows' multipliers
        of the last QP, for the curvature of the Lagrangian (`StageNlp.hessian`); `h_d0` the cost's curvature in d
        to use (default `Iterate.h_d`). `QpStep.convex`: whether the last pass's matrix has the inertia of a convex
        QP, as far as the sign of its determinant tells (`_convex`): with the exact curvature of a risk row's crest
        it may not."""
        at = self._at
        h_d0 = x.h_d if h_d0 is None else h_d0
        lam2 = 2.0 * self.nlp.config.lambda_alpha
        j_du, j_pu, j_pp = self.nlp.jacobian(x)
        h_u, h_up, h_p = self.nlp.hessian(x, y)
        up_next, up_prev, up_d = x.curv_j[0]
        # The matrix without the slack pieces, the curvature rows' own rows and the fixed rows, in gbsv band
        # storage (the curvature columns for the upper rows); each pass copies it and sets only the d diagonal,
        # the active curvature rows and the fixed rows.
        ab_base = np.zeros(self._band_shape)
        base = ab_base.reshape(-1)
        base[at["h_u"]] = h_u
        base[at["h_up"]] = h_up[1:]
        base[at["h_pu"]] = h_up[1:]
        base[at["h_p"]] = h_p
        base[at["h_d"]] = h_d0
        base[at["zz"]] = 1.0
        for name, v in (("j0", j_du), ("j1", -1.0), ("j2", j_du[1:]), ("j3", 1.0), ("j4", j_pu), ("j5", j_pp[1:]),
                        ("j6", 1.0)):
            base[at[name]] = v
            base[at["t" + name]] = v
        curv_up = (up_next[:-1], up_next[:-1], up_prev[:-1], up_prev[1:-1], up_d[:-1])
        for i, v in enumerate(curv_up):
            base[at[f"ct{i}"]] = v
        j_du1, j_pp1 = shift_up(j_du), shift_up(j_pp)
        rhs = np.empty(self._size)
        rhs[1::STAGE] = -x.c_d
        rhs[2::STAGE] = -x.c_p
        states = True  # the φ boxes (dropped for this QP once the matrix is singular)
        visited: list[ActiveSet] = []
        last = False  # the pass after a cycle was broken: its solution is the step
        sol = np.zeros(0)  # none yet
        convex = True
        for passes in range(MAX_PASSES):
            if bounded and passes and budget.exhausted():
                return QpStep(sol, act, convex)
            budget.spend()
            act_u, act_p, pen, act_c = act
            pen_on = pen != 0
            ab = ab_base.copy()
            flat = ab.reshape(-1)
            g_d = x.g_d
            if pen_on.any():
                flat[at["h_d"]] = h_d0 + lam2 * pen_on
                g_d = g_d + lam2 * np.where(pen < 0, x.d - b.lb, np.where(pen > 0, x.d - b.ub, 0.0))
            on = act_c != 0
            lower = act_c < 0
            j_next, j_prev, j_d = up_next, up_prev, up_d
            if on.any():
                if lower.any():
                    lo_next, lo_prev, lo_d = x.curv_j[1]
                    j_next, j_prev, j_d = (np.where(lower, lo, up) for lo, up in
                                           ((lo_next, up_next), (lo_prev, up_prev), (lo_d, up_d)))
                    for i, v in enumerate((j_next[:-1], j_next[:-1], j_prev[:-1], j_prev[1:-1], j_d[:-1])):
                        flat[at[f"ct{i}"]] = v
                mask = on.astype(float)
                m1, m3 = mask[:-1], mask[1:-1]
                for i, v in enumerate((j_next[:-1] * m1, j_next[:-1] * m1, j_prev[:-1] * m1, j_prev[1:-1] * m3,
                                       j_d[:-1] * m1)):
                    flat[at[f"c{i}"]] = v
                # a curvature row's penalty piece: z = (its value)/give; a row over-determined by the boxes of its
                # inputs shows as a large multiplier, which releases them
                flat[at["zz"]] = np.where(on, -give, 1.0)
                rhs[3::STAGE] = np.where(act_c > 0, -x.curv_g[0], np.where(lower, -x.curv_g[1], 0.0))
            else:
                rhs[3::STAGE] = 0.0
            fixed_u, fixed_p = act_u != 0, act_p != 0
            if fixed_u.any():
                flat[self._row_u[fixed_u]] = 0.0
                flat[at["h_u"][fixed_u]] = 1.0
                rhs[0::STAGE] = np.where(act_u < 0, b.u_lo - x.u, np.where(act_u > 0, b.u_hi - x.u, -x.g_u))
            else:
                rhs[0::STAGE] = -x.g_u
            if fixed_p.any():
                flat[self._row_p[fixed_p]] = 0.0
                flat[at["h_p"][fixed_p]] = 1.0
                rhs[5::STAGE] = np.where(act_p < 0, -b.phi_max - x.phi, np.where(act_p > 0, b.phi_max - x.phi, 0.0))
            else:
                rhs[5::STAGE] = 0.0
            rhs[4::STAGE] = -g_d
            flat[0] = 0.0  # the rows fixed above point their unused entries here, in the factorisation's workspace
            lu, piv, info = self._gbtrf(ab, HALF_BAND, HALF_BAND, overwrite_ab=1)
            if info == 0:
                sol, info = self._gbtrs(lu, HALF_BAND, HALF_BAND, rhs, piv)
                convex = _convex(lu, piv, int(np.count_nonzero(on)))
            if info != 0 or not len(sol) or not np.isfinite(sol).all():
                if not states or not act_p.any():
                    return None
                # Boxes on a state and on the inputs that drive it can over-determine the model rows; drop the
                # φ boxes for this QP (the line search clips them).
                states = False
                act = act.copy()
                act[BOX_PHI] = 0
                continue
            du, yd, yp, zz, dd, dp = (sol[j::STAGE] for j in range(STAGE))
            new = np.zeros_like(act)
            # The boxes rarely hold: skip the rule where none does and the step stays inside.
            u_new, d_new, p_new = x.u + du, x.d + dd, x.phi + dp
            pulled = on.any()  # the curvature rows' multipliers in u_k's and φ_{k+1}'s gradient
            if act_u.any() or not ((u_new >= b.u_lo).all() and (u_new <= b.u_hi).all()):
                force = h_u * du + h_up * shift_down(dp) + x.g_u + j_du * yd + j_pu * yp
                if pulled:
                    force += j_prev * zz + shift_down(j_next * zz)
                new[BOX_U] = box_rule(u_new, b.u_lo, b.u_hi, act_u, force)
            if states and (act_p.any() or np.abs(p_new).max() > b.phi_max):
                force = h_p * dp + shift_up(h_up * du) + yp + j_du1 * shift_up(yd) + j_pp1 * shift_up(yp)
                if pulled:
                    force += j_next * zz + shift_up(j_prev * zz)
                new[BOX_PHI] = box_rule(p_new, -b.phi_max, b.phi_max, act_p, force)
            new[SLACK_PIECE] = slack_rule(d_new, b.lb, b.ub, pen)
            dh = du + shift_down(dp)  # Δh_k = Δu_k + Δφ_k
            dh_next = shift_up(dh)
            new[CURVATURE_PIECE] = row_rule(
                x.curv_g[0] + up_next * dh_next + up_prev * dh + up_d * dd,
                x.curv_g[1] + x.curv_j[1, 0] * dh_next + x.curv_j[1, 1] * dh + x.curv_j[1, 2] * dd, act_c)
            if np.array_equal(new, act):
                return QpStep(sol, act, convex)
            if any(np.array_equal(new, seen) for seen in visited):
                # a cycle (pieces at their kinks flipping in turn): model every piece and box any set of the cycle
                # had, the latest sign first — a convex majorant of the pieces near x — and solve once more
                cycle = visited[next(i for i, seen in enumerate(visited) if np.array_equal(new, seen)):] + [act]
                union = new.copy()
                for seen in reversed(cycle):
                    union = np.where(union != 0, union, seen)
                if np.array_equal(union, act):
                    return QpStep(sol, act, convex)
                new, last = union, True
            elif last:
                return QpStep(sol, act, convex)
            visited.append(act)
            act = new
        return QpStep(sol, act, convex)


def _row_entries(flat: NDArray[np.intp], rows: NDArray[np.intp], of: NDArray[np.intp]) -> NDArray[np.intp]:
    """Per unknown in `of`, the band positions of every entry in its row, padded with 0: (len(of), most)."""
    members = [flat[rows == r] for r in of]
    out = np.zeros((len(of), max(len(m) for m in members)), dtype=np.intp)
    for i, m in enumerate(members):
        out[i, : len(m)] = m
    return out


def _convex(lu: Array, piv: NDArray[np.int32], rows: int) -> bool:
    """Whether a factorised KKT matrix has the determinant sign of a convex QP's: (−1)^(model rows + active
    curvature rows), the fixed and free rows adding nothing. An odd number of negative directions of the reduced
    Hessian flips it (one at a saddle of a risk row's crest)."""
    n = lu.shape[1]
    diagonal = lu[2 * HALF_BAND]  # U's diagonal in gbtrf's band storage
    negative = int(np.count_nonzero(diagonal < 0.0)) + int(np.count_nonzero(piv != np.arange(n)))  # scipy: 0-based
    return (negative - (2 * (n // STAGE) + rows)) % 2 == 0
