"""JSON request bodies with limits: nesting depth, number size, no NaN or Infinity.

A 500-level nested unknown key used to pass validation (unknown keys are kept), get saved,
and then break every later ``GET /calibration`` with a RecursionError; a 400-digit integer
answered 500. Every body the API reads goes through ``loads_limited`` (Flask's
``request.get_json`` too, through the app's JSON provider in ``app.server``), so such a body
is a 400 before any view sees it.
"""

from __future__ import annotations

import json
import math

MAX_DEPTH = 32  # a calibration is 4 levels deep; a tag map 4
MAX_NUMBER_CHARS = 40  # digits of one number literal (float64 needs 17 significant digits)


class JsonLimitError(ValueError):
    """The document is valid JSON but over a limit (depth, number size) or uses NaN/Infinity."""


def _parse_int(text: str) -> int:
    if len(text.lstrip("-")) > MAX_NUMBER_CHARS:
        raise JsonLimitError(f"an integer of {len(text)} digits is too large (limit {MAX_NUMBER_CHARS})")
    return int(text)


def _parse_float(text: str) -> float:
    if len(text) > MAX_NUMBER_CHARS:
        raise JsonLimitError(f"a number of {len(text)} characters is too long (limit {MAX_NUMBER_CHARS})")
    v = float(text)
    if not math.isfinite(v):
        raise JsonLimitError(f"number {text} is out of range")
    return v


def _parse_constant(name: str):
    raise JsonLimitError(f"{name} is not JSON; use null or a finite number")


def check_depth(obj, max_depth: int = MAX_DEPTH) -> None:
    """Raise ``JsonLimitError`` if containers in ``obj`` nest deeper than ``max_depth`` (no recursion)."""
    stack = [(obj, 1)]
    while stack:
        o, d = stack.pop()
        if isinstance(o, dict):
            children = o.values()
        elif isinstance(o, list):
            children = o
        else:
            continue
        if d > max_depth:
            raise JsonLimitError(f"nested deeper than {max_depth} levels")
        stack.extend((c, d + 1) for c in children if isinstance(c, dict | list))


def loads_limited(data: str | bytes, *, max_depth: int = MAX_DEPTH):
    """``json.loads`` with the limits above.

    Raises
    ------
    JsonLimitError
        Over a limit (a ``ValueError``).
    json.JSONDecodeError
        Not JSON (also a ``ValueError``).
    """
    if isinstance(data, bytes | bytearray):
        data = data.decode("utf-8")
    try:
        obj = json.loads(data, parse_int=_parse_int, parse_float=_parse_float, parse_constant=_parse_constant)
    except RecursionError:
        raise JsonLimitError(f"nested deeper than {max_depth} levels") from None
    check_depth(obj, max_depth)
    return obj
