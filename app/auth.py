"""Bearer-token auth for state-changing endpoints: a token made at first start, kept 0600 on disk."""

from __future__ import annotations

import functools
import hmac
import logging
import os
import secrets
from collections.abc import Callable
from pathlib import Path

from flask import current_app, jsonify, request

from core.files import atomic_write_bytes

log = logging.getLogger(__name__)

TOKEN_FILE = "api_token"


def load_or_create_token(config_dir: str | os.PathLike, filename: str = TOKEN_FILE) -> tuple[str, bool]:
    """Read the API token from ``config_dir/filename``, creating it (mode 0600) if absent.

    Returns
    -------
    (token, created) : (str, bool)
        ``created`` is True when this call generated the token.

    Raises
    ------
    OSError
        The directory or file cannot be created or read.
    """
    path = Path(config_dir) / filename
    if path.exists():
        token = path.read_text(encoding="utf-8").strip()
        if len(token) >= 16:
            if path.stat().st_mode & 0o077:
                log.warning("%s is readable by others; setting mode 0600", path)
                path.chmod(0o600)
            return token, False
        log.warning("%s holds no usable token; making a new one", path)
    token = secrets.token_urlsafe(24)
    if path.exists():
        path.chmod(0o600)  # the new token must not inherit a readable file's mode
    atomic_write_bytes(path, (token + "\n").encode(), mode=0o600)
    return token, True


def token_matches(expected: str | None, header: str | None) -> bool:
    """Constant-time check of an ``Authorization: Bearer <token>`` header against ``expected``."""
    if not expected or not header:
        return False
    scheme, _, given = header.partition(" ")
    if scheme.lower() != "bearer":
        return False
    return hmac.compare_digest(given.strip().encode(), expected.encode())


def auth_enabled() -> bool:
    return bool(current_app.config.get("AUTH", True))


def require_token(view: Callable) -> Callable:
    """Decorator: 401 JSON unless auth is off or the request carries the right bearer token."""

    @functools.wraps(view)
    def wrapped(*args, **kwargs):
        if auth_enabled():
            expected = current_app.config.get("API_TOKEN")
            if not token_matches(expected, request.headers.get("Authorization")):
                resp = jsonify(error="missing or wrong token: send 'Authorization: Bearer <token>' "
                                     "(the token is in the server's log at first start and in its "
                                     "config dir)")
                resp.status_code = 401
                resp.headers["WWW-Authenticate"] = 'Bearer realm="seapose"'
                return resp
        return view(*args, **kwargs)

    wrapped.requires_token = True  # type: ignore[attr-defined]
    return wrapped
