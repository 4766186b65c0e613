"""Wire format of every message: msgpack of the pydantic model's dump, validated on receipt.

Numeric arrays travel as raw little-endian bytes (float64, or uint32 for indices) rather
than msgpack lists of floats. Measured (encode + decode, one core): a 100-knot LocalPath
18 µs against 42 µs with lists, a 50-obstacle FrenetObstacles 0.48 ms against 0.87 ms, and
the payload is ~10 % smaller. Validation is the same either way: every float is checked
finite, shapes by the array type, lengths by the message validators; both are bit-exact.

This module is the one place that knows how a message becomes bytes: the base model
(`WireModel`), the array types, `encode` and `decode`.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, TypeVar

import msgpack
import numpy as np
from pydantic import BaseModel, ConfigDict, ValidationError
from pydantic_core import core_schema

ENCODING = "application/msgpack"
# The layout of the messages' msgpack (field names, types, array encodings). Bumped by a change an older reader
# cannot take (a field removed, renamed or retyped, a new required field); an added optional field with a default
# keeps it. Logs name it on every message channel (channel metadata "fcp.wire"); tests/fixtures/wire/v<N>/ hold
# the bytes of every version, which this version's readers must keep reading (tests/common/test_wire_fixtures.py).
WIRE_VERSION = 1

# Passed as validation context by `decode`: on the wire an array must be bytes.
_WIRE: dict[str, bool] = {"wire": True}
# 0·x is 0 for finite x and NaN for ±inf/NaN, so x·0 is finite iff every x is: one BLAS
# call instead of isfinite + all (2.5× faster on the short arrays messages carry).
_ZEROS = np.zeros(4096)
_ZEROS.flags.writeable = False
_NZ = _ZEROS.shape[0]


class DecodeError(ValueError):
    """A payload that is not a valid message of the expected type; str() is a short reason."""


ARRAY_KEYWORD = "fcpArray"
"""The JSON Schema annotation of a numeric array field (see `_WireArray.__get_pydantic_json_schema__`)."""


class _WireArray:
    """Pydantic type for a read-only numpy array carried as little-endian bytes.

    From Python it accepts array-likes of the right shape (copied, made read-only);
    from the wire (`decode`) only bytes of a whole number of rows.
    """

    def __init__(self, dtype: str, ncols: int | None, what: str):
        self.dtype = np.dtype(dtype)
        self.ncols = ncols
        self.what = what
        self.row_bytes = self.dtype.itemsize * (ncols or 1)
        self.is_float = self.dtype.kind == "f"

    def __get_pydantic_core_schema__(self, source: Any, handler: Any) -> core_schema.CoreSchema:
        return core_schema.with_info_plain_validator_function(
            self._validate,
            serialization=core_schema.plain_serializer_function_ser_schema(
                self._serialize, info_arg=True, return_schema=core_schema.any_schema()
            ),
        )

    def __get_pydantic_json_schema__(self, schema: Any, handler: Any) -> dict[str, Any]:
        """A string of bytes (a msgpack `bin` on the wire) and, under ARRAY_KEYWORD, how to read it: element type,
        byte order, shape (None: as many rows as the bytes hold) and row-major order, so that a reader which
        has only the schema (an MCAP log's) rebuilds the array."""
        shape: list[int | None] = [None] if self.ncols is None else [None, self.ncols]
        rows = "" if self.ncols is None else f", rows of {self.ncols}"
        return {"type": "string", "format": "binary",
                "description": f"{self.what} as little-endian {self.dtype.name}{rows}, row-major",
                ARRAY_KEYWORD: {"elementType": self.dtype.name, "byteOrder": "little", "shape": shape,
                                "order": "row-major"}}

    def _serialize(self, a: np.ndarray, info: Any) -> Any:
        return a.tolist() if info.mode == "json" else a.tobytes()

    def _validate(self, v: Any, info: Any) -> np.ndarray:
        if isinstance(v, bytes):
            if len(v) % self.row_bytes:
                raise ValueError(f"{len(v)} bytes is not a whole number of {self.what} rows")
            flat = np.frombuffer(v, self.dtype)
        elif info.context is _WIRE:
            raise ValueError(f"{self.what} must be bytes on the wire, got {type(v).__name__}")
        else:
            flat = self._from_python(v)
        if self.is_float:
            n = flat.shape[0]
            # The dot trick only under decode(), whose errstate silences inf·0's "invalid" warning.
            fast = n <= _NZ and info.context is _WIRE
            if not (math.isfinite(flat.dot(_ZEROS[:n])) if fast else np.isfinite(flat).all()):
                raise ValueError(f"{self.what} contains NaN or inf")
        return flat.reshape(-1, self.ncols) if self.ncols else flat

    def _from_python(self, v: Any) -> np.ndarray:
        a = np.asarray(v)
        if a.dtype.kind not in ("fiu" if self.is_float else "iu") and a.size:
            raise ValueError(f"{self.what} must be numeric, got dtype {a.dtype}")
        shape_ok = a.ndim == 1 if self.ncols is None else (a.ndim == 2 and a.shape[1] == self.ncols)
        if not shape_ok and a.size:
            want = "(n,)" if self.ncols is None else f"(m, {self.ncols})"
            raise ValueError(f"{self.what} must have shape {want}, got {a.shape}")
        if not self.is_float and a.size and (a.min() < 0 or a.max() > np.iinfo(self.dtype).max):
            raise ValueError(f"{self.what} out of range [0, {np.iinfo(self.dtype).max}]")
        flat = np.array(a, dtype=self.dtype).ravel()  # a copy: the message owns its data
        flat.flags.writeable = False
        return flat


FloatArray = Annotated[np.ndarray, _WireArray("<f8", None, "float array")]
"""(n,) float64, finite."""
PointArray = Annotated[np.ndarray, _WireArray("<f8", 2, "point array")]
"""(m, 2) float64 rows [a, b] (e.g. [s, d] or [x, y]), finite."""
TrajectoryArray = Annotated[np.ndarray, _WireArray("<f8", 3, "trajectory")]
"""(k, 3) float64 rows [t, s, d], finite."""
IndexArray = Annotated[np.ndarray, _WireArray("<u4", None, "index array")]
"""(n,) uint32 indices."""


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return (
            isinstance(a, np.ndarray)
            and isinstance(b, np.ndarray)
            and a.shape == b.shape
            and bool(np.array_equal(a, b))
        )
    return bool(a == b)


class WireModel(BaseModel):
    """Base of every message and message part: frozen, no extra fields, strict types, finite floats."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)

    def __eq__(self, other: object) -> bool:
        # pydantic's __eq__ compares field dicts, which is ambiguous for numpy arrays.
        if type(other) is not type(self):
            return NotImplemented
        return all(_same(getattr(self, f), getattr(other, f)) for f in type(self).model_fields)

    __hash__ = None  # type: ignore[assignment]  # holds arrays


M = TypeVar("M", bound=BaseModel)


def encode(msg: BaseModel) -> bytes:
    """msgpack bytes of the message's dump (arrays as raw little-endian bytes)."""
    return msgpack.packb(msg.model_dump(), use_bin_type=True)


def _reason(err: ValidationError) -> str:
    errors = err.errors(include_url=False)
    e = errors[0]
    loc = ".".join(str(p) for p in e["loc"] if not str(p).startswith("function-")) or "<root>"
    more = f" (+{len(errors) - 1} more)" if len(errors) > 1 else ""
    return f"{err.title}.{loc}: {e['msg']}{more}"


def decode(data: bytes | bytearray | memoryview, model: type[M]) -> M:
    """The validated message of type `model` in `data`; DecodeError with a short reason otherwise."""
    try:
        obj = msgpack.unpackb(data, raw=False)
    except Exception as err:  # noqa: BLE001 — msgpack raises several unrelated types for garbage
        raise DecodeError(f"{model.__name__}: not msgpack ({type(err).__name__}: {err})"[:200]) from None
    if not isinstance(obj, dict):
        raise DecodeError(f"{model.__name__}: expected a msgpack map, got {type(obj).__name__}")
    try:
        with np.errstate(invalid="ignore"):
            return model.model_validate(obj, context=_WIRE)
    except ValidationError as err:
        raise DecodeError(_reason(err)[:300]) from None


def header_of(data: bytes) -> dict[str, Any] | None:
    """The header mapping of a payload, read without decoding or checking the rest (whose run it is, which
    cycle); None for a payload that is no message with a header."""
    try:
        obj = msgpack.unpackb(data, raw=False)
    except Exception:  # noqa: BLE001 — garbage of any shape has no header
        return None
    header = obj.get("header") if isinstance(obj, dict) else None
    return header if isinstance(header, dict) else None
