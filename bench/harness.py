"""Shared pieces of the benchmarks: one-thread re-execution, percentiles, the example scenarios."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"
"""The example scenarios shipped with the repository."""

THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "VECLIB_MAXIMUM_THREADS",
               "NUMEXPR_NUM_THREADS")


def single_threaded() -> bool:
    """True when BLAS/OpenMP were limited to one thread before numpy was imported."""
    return all(os.environ.get(v) == "1" for v in THREAD_VARS)


def rerun_single_threaded(argv: Sequence[str]) -> int:
    """Run `fcp <argv>` in a child process whose BLAS/OpenMP pools have one thread.

    The pools are sized when numpy/CasADi load, which the CLI has already done, so the
    limit has to be in the environment of a fresh interpreter. Output goes to our stdout.
    """
    env = dict(os.environ, **{v: "1" for v in THREAD_VARS})
    return subprocess.call([sys.executable, "-m", "cli.main", *argv], env=env)


def percentiles(ms: Sequence[float]) -> dict[str, float]:
    """p50/p90/p99/max and mean of timings [ms]; NaN for an empty list."""
    x = np.asarray(ms, dtype=float)
    if x.size == 0:
        return {"p50_ms": float("nan"), "p90_ms": float("nan"), "p99_ms": float("nan"),
                "max_ms": float("nan"), "mean_ms": float("nan")}
    p50, p90, p99 = np.percentile(x, [50, 90, 99])
    return {"p50_ms": float(p50), "p90_ms": float(p90), "p99_ms": float(p99), "max_ms": float(x.max()),
            "mean_ms": float(x.mean())}
