"""`fcp bench NAME`: benchmarks and the paper's experiments; each `bench/<module>.py` with a
`register_bench(sub)` adds its NAME (optimizer, cycle, latency, compare, montecarlo, …)."""

from __future__ import annotations

import argparse
import importlib
import pkgutil

import bench


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("bench", help="benchmarks and the paper's experiments")
    verbs = p.add_subparsers(dest="bench", required=True, parser_class=type(p))
    for info in sorted(pkgutil.iter_modules(bench.__path__), key=lambda m: m.name):
        module = importlib.import_module(f"bench.{info.name}")
        if hasattr(module, "register_bench"):
            module.register_bench(verbs)
