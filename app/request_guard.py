"""Checks before any view runs: the Host of every request; the Origin and body type of mutations.

- Host (DNS rebinding): a page on ``evil.example`` whose name the attacker re-points at the
  Pi reaches the server with ``Host: evil.example``. Only IP literals, ``localhost``, this
  machine's own names and the configured ``ALLOWED_HOSTS`` are answered; anything else gets
  a 421. An IP literal is safe: a page whose origin is the server's IP was served by it.
- Origin (CSRF, also with ``--no-auth``): a state-changing request that carries ``Origin``
  must come from the origin it is sent to (or an allowed host); ``Sec-Fetch-Site:
  cross-site`` is refused too. Tools such as curl send neither and are not a CSRF vector.
- Body type: a mutation's body is JSON (``application/json``), or none at all with no
  ``Content-Type``; multipart uploads only on PUT (file uploads from the dashboard). A
  cross-site HTML form can only send urlencoded, multipart or text bodies with POST, so it
  never passes, and ``fetch`` with a JSON body needs a CORS preflight the server never grants.
"""

from __future__ import annotations

import functools
import ipaddress
import logging
import socket
from urllib.parse import urlsplit

from flask import Flask, jsonify, request

log = logging.getLogger(__name__)

SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
_DEFAULT_PORTS = {"http": 80, "https": 443}


@functools.cache
def own_host_names() -> frozenset[str]:
    """This machine's names: ``localhost``, its host name, ``<name>.local`` (mDNS) and its FQDN."""
    names = {"localhost", "localhost.localdomain"}
    try:
        h = socket.gethostname().lower()
        if h:
            names |= {h, h + ".local"}
            short = h.split(".")[0]
            names |= {short, short + ".local"}
    except OSError:
        log.debug("no host name", exc_info=True)
    try:
        fq = socket.getfqdn().lower()
        if fq:
            names.add(fq)
    except OSError:
        log.debug("no FQDN", exc_info=True)
    return frozenset(names)


def parse_allowed_hosts(raw) -> frozenset[str] | None:
    """``ALLOWED_HOSTS`` (a comma-separated string or a list) -> lower-case names; None means any ('*')."""
    if raw is None:
        return frozenset()
    items = raw.split(",") if isinstance(raw, str) else list(raw)
    names = {str(i).strip().lower() for i in items if str(i).strip()}
    if "*" in names:
        return None
    return frozenset(names)


def split_host(host: str) -> tuple[str, int | None]:
    """``"name:8080"`` / ``"[::1]:8080"`` / ``"10.0.0.2"`` -> (lower-case host without brackets, port)."""
    host = host.strip().lower()
    if host.startswith("["):
        end = host.find("]")
        if end < 0:
            return host, None
        name, rest = host[1:end], host[end + 1:]
        port = rest[1:] if rest.startswith(":") else ""
    elif host.count(":") == 1:
        name, port = host.split(":")
    else:
        name, port = host, ""
    try:
        return name.rstrip("."), (int(port) if port else None)
    except ValueError:
        return name.rstrip("."), -1


def host_allowed(host_header: str, allowed: frozenset[str] | None) -> bool:
    """True if ``Host`` names this server: an IP literal, one of its own names, or an allowed one."""
    if allowed is None:
        return True
    name, port = split_host(host_header)
    if not name or port == -1:
        return False
    try:
        ipaddress.ip_address(name.split("%")[0])
        return True
    except ValueError:
        pass
    return name in own_host_names() or name in allowed or (port is not None and f"{name}:{port}" in allowed)


def same_origin(origin: str, host_header: str, scheme: str, allowed: frozenset[str] | None) -> bool:
    """True if ``Origin`` is the origin the request was sent to (scheme-insensitive, default
    ports folded), or names an allowed host (a reverse proxy's public name)."""
    if origin == "null":
        return False
    try:
        parts = urlsplit(origin)
        o_port = parts.port
    except ValueError:
        return False
    if parts.scheme not in _DEFAULT_PORTS or not parts.hostname:
        return False
    o_host = parts.hostname.lower()
    o_port = o_port or _DEFAULT_PORTS[parts.scheme]
    h_name, h_port = split_host(host_header)
    h_port = h_port or _DEFAULT_PORTS.get(scheme, 80)
    if o_host == h_name and o_port == h_port:
        return True
    return allowed is not None and (o_host in allowed or f"{o_host}:{o_port}" in allowed)


def _refuse(code: int, message: str):
    resp = jsonify(error=message)
    resp.status_code = code
    return resp


def mutation_problem(allowed: frozenset[str] | None) -> tuple[int, str] | None:
    """Why the current state-changing request is refused (status, message), or None."""
    origin = request.headers.get("Origin")
    if origin is not None:
        if not same_origin(origin, request.host, request.scheme, allowed):
            return 403, f"cross-origin request refused (Origin {origin!r} is not this server)"
    elif request.headers.get("Sec-Fetch-Site", "").lower() in ("cross-site", "same-site"):
        return 403, "cross-site request refused (Sec-Fetch-Site)"
    ctype = request.headers.get("Content-Type")
    chunked = "chunked" in request.headers.get("Transfer-Encoding", "").lower()
    has_body = bool(request.content_length) or chunked
    if ctype is None:
        if has_body:
            return 415, "a request body needs 'Content-Type: application/json'"
        return None
    mime = request.mimetype
    if mime == "application/json" or (mime.startswith("application/") and mime.endswith("+json")):
        return None
    if mime == "multipart/form-data" and request.method == "PUT":
        return None  # a file upload (calibration.json, tagmap.json): a form cannot PUT
    return 415, (f"state-changing requests take 'Content-Type: application/json' (or no body), got {ctype!r}")


def install(app: Flask) -> None:
    """Check Host on every request and Origin + body type on every mutation, before the view."""
    allowed = parse_allowed_hosts(app.config.get("ALLOWED_HOSTS"))
    app.extensions["seapose.allowed_hosts"] = allowed

    @app.before_request
    def check_request():
        if not host_allowed(request.host, allowed):
            log.warning("refused a request for Host %r from %s (not this server's name: DNS rebinding?)",
                        request.host, request.remote_addr)
            return _refuse(421, f"this server does not answer to the host name {request.host!r}; add it to "
                                "[server] allowed_hosts if it is yours")
        if request.method in SAFE_METHODS:
            return None
        problem = mutation_problem(allowed)
        if problem is not None:
            log.warning("refused %s %s from %s: %s", request.method, request.path, request.remote_addr,
                        problem[1])
            return _refuse(*problem)
        return None
