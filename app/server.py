"""The Flask app (flask-tutorial style ``create_app(cfg, runtime)``) and the guarded waitress WSGI server.

Every setting comes from ``app.config.Config`` (``flask_settings``); ``overrides`` (Flask keys,
as the tutorial's ``test_config``) are for tests and tools that build an app by hand.
"""

from __future__ import annotations

import importlib
import logging
from collections.abc import Mapping
from pathlib import Path

from flask import Flask, jsonify, redirect, send_from_directory
from flask.json.provider import DefaultJSONProvider
from werkzeug.exceptions import HTTPException

from app import request_guard
from app.auth import load_or_create_token
from app.jsonlimits import loads_limited
from app.streams import StreamHub, json_safe
from app.telemetry import Telemetry

log = logging.getLogger(__name__)

STATIC_DIR = Path(__file__).resolve().parent.parent / "static"
# Flask's own limits, not settings of the instrument.
MAX_UPLOAD_BYTES = 2 * 1024 * 1024  # uploads (calibration.json, tagmap.json) are small


class SeaposeJSONProvider(DefaultJSONProvider):
    """Flask's JSON with NaN and infinities as null (a filter not yet initialised reports NaN;
    browsers refuse NaN), so no blueprint has to clean its answer."""

    def dumps(self, obj, **kwargs) -> str:
        return super().dumps(json_safe(obj), **kwargs)

    def loads(self, s, **kwargs):
        """Request bodies within ``app.jsonlimits``'s depth and number limits (a ``ValueError``: 400)."""
        return loads_limited(s)


def flask_settings(cfg) -> dict:
    """The Flask config keys the blueprints read, every one from ``cfg`` (an ``app.config.Config``)."""
    return {
        "AUTH": cfg.server.auth,  # False: --no-auth (closed lab network); the dashboard shows a banner
        "API_TOKEN": None,  # None: read or make TOKEN_FILE
        "TOKEN_FILE": str(cfg.server.token_file),
        "CONFIG_DIR": str(cfg.paths.config_dir),
        "MAX_SSE_STREAMS": cfg.server.max_sse_streams,
        "MAX_MJPEG_STREAMS": cfg.server.max_mjpeg_streams,
        "MJPEG_MAX_FPS": cfg.server.mjpeg_max_fps,
        "VISER_PORT": None,  # the 3D view's port once it listens (None: no 3D view)
        "DATA_DIR": str(cfg.recording.dir),  # disk space is watched there
        "RECORDINGS_DIR": str(cfg.recording.dir),
        "SOURCE": cfg.source_spec,
        "SEAPOSE_CONFIG": cfg,
        "MAX_CONTENT_LENGTH": MAX_UPLOAD_BYTES,
        # streams of each kind one client address may hold (None: half of the cap, at least 1)
        "MAX_SSE_STREAMS_PER_CLIENT": None,
        "MAX_MJPEG_STREAMS_PER_CLIENT": None,
        # host names answered besides IP literals and this machine's names ("*": any): app.request_guard
        "ALLOWED_HOSTS": cfg.server.allowed_hosts,
        # app.httpd.ServerLimits fields (its body limit is MAX_CONTENT_LENGTH)
        "SERVER_LIMITS": {"header_timeout_s": cfg.server.header_timeout_s,
                          "body_timeout_s": cfg.server.body_timeout_s,
                          "write_timeout_s": cfg.server.write_timeout_s,
                          "max_connections": cfg.server.max_connections,
                          "max_connections_per_client": cfg.server.max_connections_per_client},
    }

# Every API area's blueprint. All are part of the app: one that fails to import is a bug and stops
# create_app with its traceback, rather than silently leaving its endpoints out.
_BLUEPRINTS = ("app.api.pose", "app.api.imu", "app.api.status", "app.api.stream", "app.api.camera",
               "app.api.calibration", "app.api.wizard_imu", "app.api.docs", "app.api.recordings",
               "app.api.recording_files", "app.api.wizard_camera", "app.api.survey")


def create_app(cfg=None, runtime=None, *, overrides: Mapping | None = None) -> Flask:
    """Build the seapose web app.

    Parameters
    ----------
    cfg : app.config.Config, optional
        The configuration (default: ``load_config()``, the same file, env and XDG folders as
        every command).
    runtime : app.runtime.Runtime, optional
        The running pipeline; stored in ``app.extensions["seapose"]``. Without one,
        data endpoints answer 503.
    overrides : mapping, optional
        Flask config keys over those of ``cfg`` (tests: ``{"TESTING": True, "AUTH": False}``).

    Returns
    -------
    flask.Flask
    """
    if cfg is None:
        from app.config import load_config

        cfg = load_config()
    app = Flask(__name__, static_folder=None)
    app.json = SeaposeJSONProvider(app)
    app.config.from_mapping(flask_settings(cfg))
    if overrides:
        app.config.from_mapping(overrides)
    if app.config["AUTH"] and not app.config["API_TOKEN"]:
        tf = app.config["TOKEN_FILE"]
        token_path = Path(tf) if tf else Path(app.config["CONFIG_DIR"]) / "api_token"
        token, created = load_or_create_token(token_path.parent, token_path.name)
        app.config["TOKEN_FILE"] = str(token_path)
        app.config["API_TOKEN"] = token
        app.config["TOKEN_CREATED"] = created
    app.extensions["seapose"] = runtime
    per_client = {k: int(app.config[f"MAX_{k.upper()}_STREAMS_PER_CLIENT"]) for k in ("sse", "mjpeg")
                  if app.config.get(f"MAX_{k.upper()}_STREAMS_PER_CLIENT") is not None}
    app.extensions["seapose.hub"] = StreamHub({"sse": int(app.config["MAX_SSE_STREAMS"]),
                                               "mjpeg": int(app.config["MAX_MJPEG_STREAMS"])}, per_client)
    app.extensions["seapose.telemetry"] = Telemetry(app.config["DATA_DIR"])

    for modname in _BLUEPRINTS:
        app.register_blueprint(importlib.import_module(modname).bp)
    request_guard.install(app)
    _register_errors(app)
    _register_pages(app)
    return app


def _register_errors(app: Flask) -> None:
    from calibration_store.schema import SchemaError

    @app.errorhandler(HTTPException)
    def http_error(exc: HTTPException):
        resp = jsonify(error=exc.description or exc.name)
        resp.status_code = exc.code or 400
        if exc.code == 405 and hasattr(exc, "valid_methods") and exc.valid_methods:
            resp.headers["Allow"] = ", ".join(exc.valid_methods)
        return resp

    @app.errorhandler(SchemaError)
    def schema_error(exc: SchemaError):
        return jsonify(error=str(exc), field=exc.field), 400

    @app.errorhandler(Exception)
    def unexpected(exc: Exception):
        log.exception("unhandled error in a request")
        return jsonify(error=f"internal error: {type(exc).__name__}; see the server log"), 500


def _register_pages(app: Flask) -> None:
    @app.get("/")
    def index():
        return send_from_directory(STATIC_DIR, "index.html", max_age=0)

    @app.get("/static/<path:filename>")
    def static_file(filename: str):
        return send_from_directory(STATIC_DIR, filename, max_age=0)

    @app.get("/favicon.ico")
    def favicon():
        return redirect("/static/favicon.svg", code=302)


def server_limits(app: Flask):
    """The ``app.httpd.ServerLimits`` of ``app``: ``SERVER_LIMITS`` with the body limit of the app's own
    ``MAX_CONTENT_LENGTH``, so a body the app would refuse is refused before it is read."""
    from app.httpd import ServerLimits

    fields = dict(app.config.get("SERVER_LIMITS") or {})
    fields["max_body_bytes"] = int(app.config["MAX_CONTENT_LENGTH"])
    return ServerLimits(**fields)


def create_wsgi_server(app: Flask, host: str = "127.0.0.1", port: int = 8080, *, threads: int | None = None):
    """A waitress server for ``app`` with ``app.httpd``'s guard (call ``.run()``; ``.close()`` to stop).

    Every open SSE or MJPEG stream holds one waitress thread, so the pool is the
    stream caps plus 8 for plain requests: streams can never starve them. Reading
    requests costs no thread (waitress reads them in its select loop), and the guard
    bounds how long one may take, how many connections one client holds, and how
    long a response may wait for a client that does not read. Output is flushed as
    each chunk is written, and a slow client's buffer is capped so its generator
    blocks (for at most the write timeout) instead of growing.
    """
    from app.httpd import create_guarded_server

    if threads is None:
        threads = int(app.config["MAX_SSE_STREAMS"]) + int(app.config["MAX_MJPEG_STREAMS"]) + 8
    limits = server_limits(app)
    server = create_guarded_server(
        app, host=host, port=port, threads=threads, limits=limits, ident="seapose",
        outbuf_high_watermark=256 * 1024, clear_untrusted_proxy_headers=True,
    )
    app.extensions["seapose.httpd"] = server
    log.info("HTTP limits: %s", limits.to_dict())
    return server
