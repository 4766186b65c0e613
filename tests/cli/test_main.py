"""The `fcp` parser: every verb is registered by the module `VERBS` names, and only that module loads."""

import argparse
import subprocess
import sys
from pathlib import Path

import pytest

from cli import commands
from cli.main import build_parser

REPO = Path(__file__).resolve().parents[2]


def test_verbs_map_every_registered_verb_to_its_module():
    registered = {}
    for register in commands.registry():
        sub = argparse.ArgumentParser().add_subparsers()
        register(sub)
        for verb in sub.choices:
            registered[verb] = register.__module__.rsplit(".", 1)[-1]
    assert registered == commands.VERBS


@pytest.mark.parametrize("verb", sorted(commands.VERBS))
def test_a_verb_parses_with_only_its_module_registered(verb):
    sub = next(a for a in build_parser([verb])._actions if isinstance(a, argparse._SubParsersAction))
    assert verb in sub.choices
    assert {commands.VERBS[v] for v in sub.choices} == {commands.VERBS[verb]}


def _printed_by(code: str) -> str:
    """What `code` prints in a fresh interpreter (what a command imports shows only there)."""
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=120,
                          check=True).stdout.strip()


def test_fcp_swap_does_not_import_the_other_verbs():
    assert _printed_by("import sys; from cli.main import build_parser; build_parser(['-v', 'swap', 'decision', 'cost']); "
                       "print(sorted(m for m in sys.modules if m.startswith('cli.commands.')))") == "['cli.commands.swap']"


def test_fcp_status_the_containers_healthcheck_loads_no_planning_library():
    assert _printed_by("import sys; from cli.main import build_parser; build_parser(['status']); "
                       "import cli.commands.runtime; "
                       "print(sorted(m for m in ('scipy', 'casadi', 'matplotlib', 'sklearn') if m in sys.modules))") == "[]"
