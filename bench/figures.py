"""`fcp bench figures`: the paper's figures as PNGs, each from a run of our code.

- Fig. 4 (boundary generation): one FCP cycle at the start of a scenario with pedestrian groups —
  edge points, safety boxes, DBSCAN hulls, d_lb/d_ub and the path (`common.plotting.plot_cycle`).
- Fig. 5 (scenario progression): the closed loop of FCP on the comparative scenario, frames top
  to bottom with the bounds, the noisy perception and the path (`common.plotting.plot_run`).
- Fig. 6 (β approximation): β = atan(ℓr/(ℓf+ℓr)·tan δ) against its linearisation ℓr/(ℓf+ℓr)·δ.

Fig. 8 (PO runtime histogram) is `fcp bench optimizer --plot`.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from common.scenario import Scenario, ScenarioError, Vehicle, load_scenario

FIGURES = ("boundaries", "progression", "beta")
_SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"


def boundaries(scenario: Scenario, out: str | Path) -> dict[str, Any]:
    """Fig. 4: one noiseless FCP cycle at the scenario's start."""
    from common.plotting import plot_cycle
    from composition.pipeline import Planner
    from simulation.world import World

    world = World(scenario)
    planner = Planner.for_scenario(scenario)
    cycle = planner.step(world.perceive(np.random.default_rng(scenario.seed), noise=False), world.ego_state())
    plot_cycle(cycle, scenario, planner.ref, world, out)
    return {"figure": "boundaries", "file": str(out), "status": cycle.result.status.value,
            "obstacles": len(cycle.scene.obstacles)}


def progression(scenario: Scenario, out: str | Path, planner_name: str = "fcp", seed: int | None = None
                ) -> dict[str, Any]:
    """Fig. 5: the closed loop with frames every few seconds."""
    from bench.baselines import make_planner
    from common.plotting import plot_run
    from composition.closed_loop import run_closed_loop

    planner = make_planner(planner_name, scenario, seed=0)
    outcome = run_closed_loop(scenario, planner, seed=seed)
    r = outcome.report
    plot_run(outcome.frames, outcome.trajectory, scenario, planner.ref,
             f"{scenario.name} — {r.planner}: {'passed' if r.passed else 'FAILED'}", out)
    return {"figure": "progression", "file": str(out), "passed": r.passed, "frames": len(outcome.frames)}


def beta(vehicle: Vehicle, out: str | Path) -> dict[str, Any]:
    """Fig. 6: β(δ) = atan(a·tan δ) and a·δ, a = ℓr/(ℓf+ℓr), over δ ∈ (−π/2, π/2); |β| ≥ a|δ| everywhere."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    a = vehicle.slip_ratio
    delta = np.linspace(-np.pi / 2 + 1e-3, np.pi / 2 - 1e-3, 801)
    b = np.arctan(a * np.tan(delta))
    lin = a * delta
    gap = np.abs(b) - np.abs(lin)
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(7, 6), sharex=True, gridspec_kw={"height_ratios": [2, 1]})
    top.plot(delta, b, color="tab:blue", lw=2, label=r"$\beta = \arctan(\frac{\ell_r}{\ell_f+\ell_r}\tan\delta)$")
    top.plot(delta, lin, "--", color="tab:red", lw=2, label=r"$\frac{\ell_r}{\ell_f+\ell_r}\delta$")
    for ax in (top, bottom):
        ax.axvspan(-vehicle.max_steer, vehicle.max_steer, color="tab:green", alpha=0.12,
                   label=rf"$|\delta| \leq \delta_{{max}}$ = {vehicle.max_steer:.2f} rad" if ax is top else None)
        ax.axhline(0.0, color="k", lw=0.6)
        ax.axvline(0.0, color="k", lw=0.6)
        ax.grid(alpha=0.3)
    top.set_ylabel("[rad]")
    top.set_title(rf"$\beta$ approximation, $\ell_f$ = {vehicle.lf} m, $\ell_r$ = {vehicle.lr} m ($a$ = {a:.3f})")
    top.legend(fontsize=8, loc="upper left")
    bottom.plot(delta, gap, color="tab:purple", lw=2, label=r"$|\beta| - \frac{\ell_r}{\ell_f+\ell_r}|\delta|$")
    bottom.set_xlabel(r"$\delta$ [rad]")
    bottom.set_ylabel("[rad]")
    bottom.legend(fontsize=8, loc="upper center")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    inside = np.abs(delta) <= vehicle.max_steer
    return {"figure": "beta", "file": str(out), "a": a, "min_gap": float(gap.min()),
            "max_gap_within_max_steer": float(gap[inside].max())}


def register_bench(verbs: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = verbs.add_parser("figures", help="the paper's Fig. 4, 5 and 6 as PNGs")
    p.add_argument("--out", default=".", help="directory for the PNGs [%(default)s]")
    p.add_argument("--only", default=",".join(FIGURES), help="comma-separated subset of %(default)s")
    p.add_argument("--scenario", default=str(_SCENARIOS / "paper_comparative.json"),
                   help="scenario of Fig. 5 and the vehicle of Fig. 6 [paper_comparative]")
    p.add_argument("--boundary-scenario", default=str(_SCENARIOS / "pedestrians.json"),
                   help="scenario of Fig. 4 [pedestrians]")
    p.add_argument("--planner", default="fcp", help="planner driving Fig. 5 [%(default)s]")
    p.set_defaults(run=run, fail=p.error)


def run(args: argparse.Namespace) -> int:
    only = [f.strip() for f in args.only.split(",") if f.strip()]
    unknown = sorted(set(only) - set(FIGURES))
    if unknown or not only:
        args.fail(f"unknown figure(s) {unknown or args.only!r}; known: {', '.join(FIGURES)}")
    try:
        scenario = load_scenario(args.scenario)
        boundary = load_scenario(args.boundary_scenario) if "boundaries" in only else None
    except ScenarioError as err:
        args.fail(str(err))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    done = []
    if "boundaries" in only:
        assert boundary is not None  # loaded above for it
        done.append(boundaries(boundary, out / "fig4_boundaries.png"))
    if "progression" in only:
        done.append(progression(scenario, out / f"fig5_progression_{args.planner}.png", args.planner))
    if "beta" in only:
        done.append(beta(scenario.ego.vehicle, out / "fig6_beta.png"))
    for d in done:
        print(" ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in d.items()))
    return 0
