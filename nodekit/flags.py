"""A node's command line: the flags every node takes, `--config` overrides read once and validated."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import NoReturn, TypeVar

from pydantic import BaseModel, ValidationError

from common.transport import add_zenoh_args

M = TypeVar("M", bound=BaseModel)


def positive_number(text: str) -> float:
    """argparse type: a finite number > 0."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text}") from None
    if not math.isfinite(v) or v <= 0.0:
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text}")
    return v


class OneLineParser(argparse.ArgumentParser):
    """An argument parser whose error is one line on stderr and exit 2 (no usage block)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message}\n")


def node_parser(service: str, description: str, config_model: type[BaseModel] | None = None
                ) -> argparse.ArgumentParser:
    """The flags every node takes: Zenoh flags, --instance, and --config FILE when it has a config model."""
    parser = OneLineParser(prog=f"fcp service {service}", description=description)
    add_zenoh_args(parser)
    parser.add_argument("--instance", metavar="ID", default=None, help="instance id (default: <host>-<pid>)")
    if config_model is not None:
        parser.add_argument("--config", type=Path, metavar="FILE", default=None,
                            help=f"JSON of {config_model.__name__}; its fields override the vehicle-scaled defaults")
    return parser


def load_overrides(path: Path | None, model: type[BaseModel]) -> dict[str, object]:
    """The fields a `--config` JSON file sets (validated against `model`); {} without a file."""
    if path is None:
        return {}
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as err:
        raise ValueError(f"--config {path}: invalid JSON at line {err.lineno}: {err.msg}") from None
    except UnicodeDecodeError as err:
        raise ValueError(f"--config {path}: not UTF-8 text (byte {err.start})") from None
    except RecursionError:
        raise ValueError(f"--config {path}: invalid JSON: nested too deeply") from None
    except OSError as err:
        raise ValueError(f"--config {path}: cannot read ({err.strerror or err})") from None
    bad = _non_finite(data)
    if bad is not None:  # JSON's NaN/Infinity pass a float field's gt/ge bounds in one direction
        raise ValueError(f"--config {path}: {bad or 'file'}: NaN and Infinity are not numbers")
    try:
        return model.model_validate(data).model_dump(exclude_unset=True)
    except ValidationError as err:
        why = "; ".join(f"{'.'.join(map(str, e['loc'])) or 'file'}: {e['msg']}" for e in err.errors())
        raise ValueError(f"--config {path}: {why}".replace("\n", " ")) from None


def _non_finite(value: object, where: str = "") -> str | None:
    """The dotted location of the first NaN or ±Infinity inside a decoded JSON value, None if there is none."""
    if isinstance(value, float) and not math.isfinite(value):
        return where
    items = value.items() if isinstance(value, dict) else enumerate(value) if isinstance(value, list) else ()
    for k, v in items:
        found = _non_finite(v, f"{where}.{k}" if where else str(k))
        if found is not None:
            return found
    return None


def with_overrides(base: M, overrides: dict[str, object]) -> M:
    """`base` (the vehicle-scaled defaults) with the fields a --config file set."""
    return type(base).model_validate({**base.model_dump(), **overrides})
