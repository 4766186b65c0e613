"""Reading a scenario: a file or a decoded document, validated; one line naming the file and the field if not."""

from __future__ import annotations

import json
from pathlib import Path

from pydantic import ValidationError

from common.scenario.document import Scenario


class ScenarioError(ValueError):
    """A scenario file that cannot be used; the message is one line naming file and field."""


def _first_error(err: ValidationError) -> str:
    e = err.errors()[0]
    loc = ".".join(str(p) for p in e["loc"] if not str(p).startswith(("function-", "tagged-union")))
    msg = e["msg"].removeprefix("Value error, ")
    # a scenario-wide check has no location: its message names the fields itself
    return (f"{loc}: {msg}" if loc else msg).replace("\n", " ")


def parse_scenario(data: object, source: str = "<scenario>") -> Scenario:
    """Validate a decoded scenario document; raises ScenarioError naming source and field."""
    try:
        return Scenario.model_validate(data)
    except ValidationError as err:
        raise ScenarioError(f"{source}: {_first_error(err)}") from None


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file; raises ScenarioError with a one-line reason."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as err:
        raise ScenarioError(f"{p}: cannot read ({err.strerror or err})") from None
    except UnicodeDecodeError as err:
        raise ScenarioError(f"{p}: not UTF-8 text (byte {err.start})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        raise ScenarioError(f"{p}: invalid JSON at line {err.lineno} column {err.colno}: {err.msg}") from None
    except RecursionError:
        raise ScenarioError(f"{p}: invalid JSON: nested too deeply") from None
    return parse_scenario(data, str(p))
