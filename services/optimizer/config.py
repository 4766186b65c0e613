"""Path Optimizer (PO) configuration: weights and limits of the NLP of Sec. III-D.

Defaults are tuned for a full-size car (4.5 m long) on Δs = 1 m knots: on a straight road with a
parked car the path leaves the reference about 15 m before the car, clears it inside the corridor
and settles back to d ≈ 0 about 15 m after it (the paper's behaviour).
"""

from __future__ import annotations

from typing import Literal, Self

from pydantic import ConfigDict, Field

from common.fields import VehicleScaled, non_negative, positive


class OptimizerConfig(VehicleScaled):
    """Weights of the PO objective and the solver's limits.

    Cost terms are dimensionless: a weight on a squared length is in [1/m²], one on a squared
    angle in [1/rad²], the dynamic-risk weight multiplies 1/m² and so is in [m²].
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    solver: Literal["ipopt", "sqp"] = Field(
        "sqp", description="registered PathSolver that solves the NLP: sqp (banded SQP, fast) or ipopt (reference)"
    )
    backup_solver: Literal["ipopt", "none"] = Field(
        "ipopt", description="solver tried on the same problem, started from the failed one's last iterate, when "
        "`solver` fails (its FALLBACK) with at least half of the call's budget left (work_budget, and time_budget "
        "where a clock is passed in), within backup_max_iter iterations; none: no second try [-]"
    )
    work_budget: int = Field(
        40, ge=1, description="the work one PO call may do, all its solves together: units of the sqp solver's "
        "work, one per QP pass (a banded KKT factorisation) and one per line-search trial point; the sqp returns "
        "its best safe answer once they are spent (a converged path, or a FALLBACK it is not driven past where it "
        "leaves the corridor). Deterministic, so a run's result never depends on the machine; sized so a call fits "
        "time_budget on a 2-core machine with margin (`fcp bench optimizer` maps it to time) [units]"
    )
    time_budget: float = positive(0.02,
        "where real time rules (the node on the wall clock, the car), the deadline of one PO call on the clock "
        "the node passes in (this thread's CPU time), on top of work_budget; the sim clock and in-process runs "
        "read no clock; a fifth of a 10 Hz planning period", "s")
    backup_max_iter: int = Field(
        6, ge=1, description="the backup solver's iteration limit (deterministic; sized so a call fits the half of "
        "time_budget the primary leaves it) [-]"
    )
    kappa_margin: float = Field(
        0.5, gt=0, lt=1, description="the curvature rows keep the map path's curvature this share of the model's "
        "headroom below the vehicle's max_curvature κ_max: of the way from κ_max to sin(u_max)/ℓr, the model's steady "
        "turn at full steering (7 % below κ_max for the full-size car, 2 % for the MuSHR car), for what the rows "
        "approximate of the map frame [-]"
    )
    q_d: float = non_negative(1.0, "deviation weight Q_d on Σ d_k²", "1/m²")
    q_u: float = non_negative(150.0, "steering effort weight Q_u on Σ u_k²", "1/rad²")
    lambda_curve: float = non_negative(150.0, "curvature weight λ_curve on Σ tan² u_k", "-")
    lambda_risk: float = non_negative(0.05, "corridor-centre weight λ_risk on Σ (d_k − (d_lb,k + d_ub,k)/2)²", "1/m²")
    lambda_dyn: float = non_negative(1.0, "dynamic-risk weight λ_dyn on Σ_i Σ_k 1/((d̂_ik − d_k)² + ε)", "m²")
    dyn_eps: float = positive(0.25, "guard ε of the dynamic-risk term 1/((d̂ − d)² + ε)", "m²")
    lambda_alpha: float = Field(
        1e6,
        gt=0,
        description="slack penalty λ_α on Σ α_k² [1/m²]; ≫ 0 so α stays ≲ 1e-5 m where a bound is only active",
    )
    alpha_max: float = non_negative(0.3,
        "slack allowance ᾱ: a path within ᾱ of its corridor is SLACKED; one that needs more at a knot (an "
        "infeasible corridor) is not driven past it", "m")
    lambda_consistency: float = non_negative(0.1,
        "weight on Σ (d_k − d_prev(s_k))² against the previous path, 0 disables", "1/m²")
    max_risk_terms: int = Field(
        8, ge=1, description="rows M of the risk parameter matrix; beyond M the nearest risk rows are kept [-]"
    )
    phi_max: float = Field(
        0.8, gt=0, lt=1.4, description="bound |φ_k| ≤ φ_max for k ≥ 1, keeps φ + u away from π/2 [rad]"
    )
    max_iter: int = Field(200, ge=1, description="solver iteration limit [-]")
    sqp_max_iter: int = Field(
        30, ge=1, description="sqp: iteration limit per start (it converges in ≤ 7 on the scenarios; a start "
        "that has not converged by then rarely does within the work budget) [-]"
    )
    max_cpu_time: float = positive(0.25, "ipopt as the solver (the reference): its CPU-time limit per call", "s")
    step_tol: float = positive(1e-5, "sqp: a step below this is taken without line search", "m, rad")
    kkt_tol: float = positive(1e-5,
        "sqp: converged when the Lagrangian's gradient, relative to max(1, ‖∇f‖∞), is below this with an "
        "unchanged active set and the model rows hold", "-")
    print_level: int = Field(0, ge=0, le=12, description="IPOPT print level, 0 = silent [-]")
    backlog_depth: float = positive(3.0,
        "the node plans only the newest of the corridors waiting while, on average over the last "
        "backlog_smoothing corridors it took, at least this many newer ones waited behind each (a starved "
        "process); a shorter backlog (a hiccup) it plans in order, every corridor", "-")
    backlog_smoothing: float = Field(
        20.0, ge=1, description="the corridors taken the backlog's average reaches back over: an exponential "
        "average, each corridor weighing 1/this [-]",
    )

    def scaled(self, k: float) -> Self:
        """A copy for a vehicle and world scaled by k (k = 0.1 for the 1/10 MuSHR car).

        Angles do not change under a geometric scaling, so Q_u, λ_curve and φ_max stay. Lengths
        scale by k, so ᾱ → k·ᾱ and ε → k²·ε [m²]; weights on squared metres are divided by k²
        (Q_d, λ_risk, λ_α, λ_consistency) and λ_dyn [m²] is multiplied by k², which keeps every
        cost term — and so the balance between them and the optimal path's shape — unchanged.
        The SQP stopping tolerance scales with the lengths too.
        """
        if not k > 0:
            raise ValueError(f"scale factor must be positive, got {k}")
        k2 = k * k
        return self.model_copy(
            update={
                "q_d": self.q_d / k2,
                "lambda_risk": self.lambda_risk / k2,
                "lambda_alpha": self.lambda_alpha / k2,
                "lambda_consistency": self.lambda_consistency / k2,
                "lambda_dyn": self.lambda_dyn * k2,
                "dyn_eps": self.dyn_eps * k2,
                "alpha_max": self.alpha_max * k,
                "step_tol": self.step_tol * k,
            }
        )
