"""Sub-commands of `fcp`: every module of this package with a `register(sub)` adds its verbs.

A verb's module is imported only when that verb runs (`VERBS` maps each verb to its module):
the modules import the planner, Zenoh, SciPy and Matplotlib, seconds per `fcp` process that
would otherwise be paid by every verb. Help without a verb (`fcp -h`) imports them all.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
from collections.abc import Callable, Iterable

from common.usage import UsageError as UsageError  # the one user-facing error type, re-exported for the verbs
from common.usage import scenario_arg as scenario_arg

# verb → the module of this package that registers it (tests/cli/test_main.py checks it against the modules)
VERBS = {
    "bench": "bench", "chaos": "chaos", "inspect": "inspect", "plan": "plan", "record": "record",
    "replay": "replay", "service": "run", "router": "run", "up": "run", "run": "run",
    "demo": "run", "status": "run", "sim": "sim", "swap": "swap", "export": "export", "convert": "convert",
}


def add_prediction_flag(p: argparse.ArgumentParser) -> None:
    """`--prediction cv|recorded` of the verbs that drive a scenario (sim, run, chaos)."""
    p.add_argument("--prediction", choices=("cv", "recorded"), default="cv",
                   help="cv: the moving obstacles predicted at constant velocity from each frame; recorded: along "
                   "their given futures (a CommonRoad trajectory), as the reactive planner plans [%(default)s]")


def fmt_num(value: float | None, fmt: str) -> str:
    """A number for the text output; a missing one (a fallback's cost, a goal never reached) as '—'."""
    return "—" if value is None else format(value, fmt)


def warn_damage(log: object, warnings: Iterable[str]) -> None:
    """A recorded log's damage (`RecordedLog.warnings()`): one `fcp: warning: FILE: ...` line each on stderr."""
    for warning in warnings:
        print(f"fcp: warning: {log}: {warning}", file=sys.stderr)


Register = Callable[["argparse._SubParsersAction[argparse.ArgumentParser]"], None]
"""A command module's `register(sub)`: adds its verbs to the `fcp` parser's sub-commands."""


def registry(verb: str | None = None) -> list[Register]:
    """`register` of the module owning `verb`; of every command module, in name order, when `verb` is
    None or unknown (so help and the error for a wrong verb list them all). A new verb is a new module
    here and an entry in `VERBS`."""
    if verb in VERBS:
        names = [VERBS[verb]]
    else:
        names = sorted(info.name for info in pkgutil.iter_modules(__path__))
    out: list[Register] = []
    for name in names:
        module = importlib.import_module(f"{__name__}.{name}")
        if hasattr(module, "register"):
            out.append(module.register)
    return out
