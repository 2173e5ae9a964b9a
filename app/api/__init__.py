"""REST API blueprints under ``/api/v1``, one module an area, and their shared request helpers."""

from __future__ import annotations

import logging

from flask import abort, current_app, request
from werkzeug.exceptions import HTTPException

from app.jsonlimits import loads_limited

log = logging.getLogger(__name__)


class InsufficientStorage(HTTPException):
    """507: werkzeug has no exception for it, so ``abort(507)`` raised LookupError (a 500)."""

    code = 507
    description = "not enough free space to store this"


def _parse_body(raw: bytes, what: str):
    """``raw`` as JSON within the limits of ``app.jsonlimits``, or a 400 naming the problem."""
    try:
        return loads_limited(raw)
    except UnicodeDecodeError:
        abort(400, description=f"{what} is not UTF-8 text")
    except ValueError as exc:
        abort(400, description=f"{what} is not acceptable JSON: {exc}")


def get_runtime():
    """The running ``app.runtime.Runtime``, or a 503 JSON error when no source is running."""
    rt = current_app.extensions.get("seapose")
    if rt is None:
        abort(503, description="no source is running")
    return rt


def json_object() -> dict:
    """The request body as a JSON object, or a 400/415 JSON error naming the problem."""
    if not request.is_json:
        abort(415, description="send a JSON body with 'Content-Type: application/json'")
    data = _parse_body(request.get_data(cache=True), "the body")
    if not isinstance(data, dict):
        abort(400, description=f"the body must be a JSON object, got {type(data).__name__}")
    return data


def json_document():
    """The request body as any JSON value (object or list), from JSON or a multipart file upload."""
    if request.files:
        f = next(iter(request.files.values()))
        return _parse_body(f.read(), "the uploaded file")
    if not request.is_json:
        abort(415, description="send JSON ('Content-Type: application/json') or a multipart file")
    return _parse_body(request.get_data(cache=True), "the body")


def query_number(name: str, default: float, lo: float, hi: float, *, integer: bool = False) -> float:
    """A bounded numeric query parameter, or a 400 JSON error."""
    raw = request.args.get(name)
    if raw is None or raw == "":
        return default
    try:
        v = int(raw) if integer else float(raw)
    except ValueError:
        abort(400, description=f"query parameter {name!r} must be a {'n integer' if integer else ' number'}"
                               f", got {raw!r}")
    if not (lo <= v <= hi):
        abort(400, description=f"query parameter {name!r} must be within [{lo}, {hi}], got {raw!r}")
    return v


def query_flag(name: str, default: bool) -> bool:
    raw = request.args.get(name)
    if raw is None or raw == "":
        return default
    low = raw.lower()
    if low in ("1", "true", "yes", "on"):
        return True
    if low in ("0", "false", "no", "off"):
        return False
    abort(400, description=f"query parameter {name!r} must be true/false or 1/0, got {raw!r}")
    return default
