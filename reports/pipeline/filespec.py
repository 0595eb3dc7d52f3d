"""The suite's own files, declared like scenes: baselines, capabilities files and history rows.

Scene files are declared once in :mod:`raycheck.tracer.spec`, and the same
declarations validate a document (one line naming the field path), print the
JSON Schema and write the reference page. The files that ``raycheck suite``
itself reads come from strangers just as often (a CI cache, a colleague's
branch, a half-written file), so they are declared with the same field types
(:class:`~raycheck.tracer.spec.Obj`, :class:`~raycheck.tracer.spec.MapOf`, ...)
plus the few this module adds: :class:`Record` (an object whose absent
optional keys stay absent), :class:`Nullable`, :class:`Real` (any JSON number,
or ``"inf"``/``"-inf"``, the project's encoding of infinities) and
:class:`Const`.

:func:`validate` raises :class:`~raycheck.tracer.errors.UsageError` (exit 2)
with ``FILE: key.path: expected ...``, and a "did you mean" for an unknown key
close to a known one; :func:`read_json` reads a bounded regular file first
(``tracer.safeio.read_bytes``) and refuses duplicate keys.
"""

from __future__ import annotations

import difflib
import json
import math
from dataclasses import dataclass
from typing import Any

from raycheck.tracer.errors import UsageError
from raycheck.tracer.safeio import FileProblem, read_bytes
from raycheck.tracer.spec import Obj, _type_name

__all__ = ["Record", "Nullable", "Real", "Const", "validate", "schema_of", "read_json", "finite_or_none",
           "FILE_LIMITS"]

# Bytes of each file kind read (at most this plus one is read: a /dev/zero link ends at once).
FILE_LIMITS = {"baseline": 64 * 1024 ** 2, "capabilities": 1024 ** 2, "results": 256 * 1024 ** 2}




class _Ctx:
    """Where a validation is: the file, for the one-line message (the spec types call ``fail``)."""

    def __init__(self, file: str):
        self.file = file

    def fail(self, path: str, expected: str) -> UsageError:
        return UsageError(f"{self.file}: {path}: {expected}" if path else f"{self.file}: {expected}")


class Record(Obj):
    """An :class:`~raycheck.tracer.spec.Obj` whose absent optional keys stay absent (no defaults filled in),
    so that a file read and written again keeps its shape."""

    def validate(self, value: Any, path: str, ctx) -> dict:
        if isinstance(value, dict):
            for key in value:
                if not isinstance(key, str) or key not in self.fields:
                    hint = difflib.get_close_matches(str(key), list(self.fields), n=1)
                    mean = f" (did you mean {hint[0]!r}?)" if hint else ""
                    raise ctx.fail(f"{path}.{key}" if path else str(key),
                                   f"unknown key {str(key)[:80]!r}{mean}; expected one of the keys "
                                   f"{', '.join(self.fields)}")
        out = super().validate(value, path, ctx)
        return {k: v for k, v in out.items() if k in value}


@dataclass
class Nullable:
    """``null`` or a value of ``item``."""

    item: Any

    def describe(self) -> str:
        return f"{self.item.describe()} or null"

    def validate(self, value: Any, path: str, ctx) -> Any:
        if value is None:
            return None
        if isinstance(value, (dict, list)):
            raise ctx.fail(path, f"expected {self.describe()}, got {_type_name(value)}")
        return self.item.validate(value, path, ctx)  # its own message: "expected a number > 1, got 0.5"

    def schema(self) -> dict:
        return {"anyOf": [{"type": "null"}, self.item.schema()]}


@dataclass
class Real:
    """Any JSON number, or ``"inf"`` / ``"-inf"`` (raycheck's JSON spelling of infinities); a float after validation.

    Gate values have no magnitude limit here (an unbounded metric is clamped to
    1e300 in results records), unlike scene numbers. ``strings`` False: numbers
    only (a database column).
    """

    strings: bool = True

    def describe(self) -> str:
        return "a number (or \"inf\" / \"-inf\")" if self.strings else "a number"

    def validate(self, value: Any, path: str, ctx) -> float:
        if self.strings and isinstance(value, str) and value in ("inf", "-inf"):
            return float(value)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ctx.fail(path, f"expected {self.describe()}, got {_type_name(value)}")
        try:
            return float(value)
        except OverflowError:  # a 400-digit integer
            raise ctx.fail(path, f"expected {self.describe()}, got an integer beyond the float range") from None

    def schema(self) -> dict:
        return {"anyOf": [{"type": "number"}, {"enum": ["inf", "-inf"]}]} if self.strings else {"type": "number"}


@dataclass
class Const:
    """Exactly this value (a format version)."""

    value: Any
    doc: str = ""

    def describe(self) -> str:
        return f"{self.value!r}" + (f" ({self.doc})" if self.doc else "")

    def validate(self, value: Any, path: str, ctx) -> Any:
        if value != self.value or isinstance(value, bool) != isinstance(self.value, bool) \
                or type(value) is not type(self.value):
            raise ctx.fail(path, f"expected {self.describe()}, got {value!r}"[:300])
        return value

    def schema(self) -> dict:
        return {"const": self.value}


def validate(spec, doc: Any, *, file: str, at: str = "") -> Any:
    """``doc`` checked against ``spec`` (a spec type); returns the validated copy.

    ``at``: the key path of ``doc`` inside the file (e.g. ``gates[rowid 17]``).

    Raises
    ------
    UsageError
        ``FILE: key.path: expected ...``: the first problem found.
    """
    try:
        return spec.validate(doc, at, _Ctx(str(file)))
    except RecursionError:
        raise UsageError(f"{file}: expected a shallower document (nested too deeply)") from None


def schema_of(spec, *, title: str) -> dict:
    """The JSON Schema (draft 2020-12) of a spec type, for tests and fuzzing."""
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": title, **spec.schema()}


def _no_duplicates(pairs):
    out = {}
    for k, v in pairs:
        if k in out:
            raise ValueError(f"duplicate key {k!r}")
        out[k] = v
    return out


def read_json(path, *, kind: str, hint: str = "") -> Any:
    """The parsed JSON of a bounded regular file; a missing, special, oversized or broken one is one UsageError line.

    ``kind`` names the file kind for the message and picks its size limit
    (:data:`FILE_LIMITS`); ``hint`` is added to the "no such file" message.
    """
    try:
        data = read_bytes(path, limit=FILE_LIMITS[kind])
    except FileProblem as e:
        missing = "No such file" in str(e)
        raise UsageError(f"{path}: no such {kind} file{'; ' + hint if hint else ''}" if missing
                         else f"{path}: cannot read the {kind} file: {e}") from None
    try:
        text = data.decode("utf-8")
        return json.loads(text, object_pairs_hook=_no_duplicates)
    except UnicodeDecodeError:
        raise UsageError(f"{path}: expected a {kind} file in UTF-8 JSON, got bytes that are not UTF-8") from None
    except RecursionError:
        raise UsageError(f"{path}: expected a {kind} file, got JSON nested too deeply") from None
    except ValueError as e:
        raise UsageError(f"{path}: expected a {kind} file in JSON ({' '.join(str(e).split())[:200]})") from None


def finite_or_none(v) -> float | None:
    """``v`` as a finite float, or None (a gate value to compare or store)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    try:
        f = float(v)
    except OverflowError:
        return None
    return f if math.isfinite(f) else None
