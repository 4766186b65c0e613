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
                       "import cli.commands.run; "
                       "print(sorted(m for m in ('scipy', 'casadi', 'matplotlib', 'sklearn') if m in sys.modules))") == "[]"


NETWORK_FLAGS = {"--connect", "--listen", "--mode", "--zenoh-config", "--namespace", "--run-id", "--endpoint"}


def _network_flags(parser: argparse.ArgumentParser) -> set[str]:
    return {o for a in parser._actions for o in a.option_strings} & NETWORK_FLAGS


def test_the_readmes_flag_table_is_what_each_networked_command_takes():
    """README's table of the networked commands' flags, row by row, against the parsers: a verb takes exactly
    the flags of its row, and every verb with a network flag has a row."""
    from nodekit.flags import node_parser

    readme = (REPO / "README.md").read_text()
    table = readme[readme.index("The networked commands' flags"):].split("\n\n", 2)[1]
    rows = [line.split(" | ") for line in table.splitlines()[2:]]
    documented = {}
    for flags_cell, commands_cell in rows:
        flags = {f if f.startswith("--") else f"--{f}" for f in flags_cell.split("`")[1].split("/")}
        for verb in commands_cell.strip(" |").split(", "):
            documented[verb.strip("`").removeprefix("fcp ").split()[0]] = flags
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    takes = {verb: _network_flags(p) for verb, p in sub.choices.items() if _network_flags(p)}
    takes["service"] = _network_flags(node_parser("x", "a service's own flags"))  # `fcp service NAME FLAGS…`
    assert documented == takes
