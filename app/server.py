"""The Flask app (flask-tutorial style ``create_app``) and the waitress WSGI server around it."""

from __future__ import annotations

import importlib
import logging
import os
from pathlib import Path

from flask import Flask, jsonify, redirect, send_from_directory
from werkzeug.exceptions import HTTPException

from app.auth import load_or_create_token
from app.streams import StreamHub
from app.telemetry import Telemetry

log = logging.getLogger(__name__)

STATIC_DIR = Path(__file__).resolve().parent.parent / "static"
DEFAULT_CONFIG_DIR = Path(os.environ.get("SEAPOSE_CONFIG_DIR", Path.home() / ".config" / "seapose"))

DEFAULTS: dict = {
    "AUTH": True,  # False: --no-auth (closed lab network); the dashboard shows a banner
    "API_TOKEN": None,  # None: read or make TOKEN_FILE
    "TOKEN_FILE": None,  # None: CONFIG_DIR/api_token
    "CONFIG_DIR": str(DEFAULT_CONFIG_DIR),
    "MAX_SSE_STREAMS": 16,
    "MAX_MJPEG_STREAMS": 6,
    "MJPEG_MAX_FPS": 30.0,
    "VISER_PORT": None,  # the 3D view's port (None: no 3D view)
    "DATA_DIR": ".",  # where recordings go (disk space is watched there)
    "MAX_CONTENT_LENGTH": 2 * 1024 * 1024,  # uploads (calibration.json, tagmap.json) are small
    "JSON_SORT_KEYS": False,
}

# Blueprints of this package, then optional ones other parts provide (registered when importable).
_BLUEPRINTS = ("app.api.pose", "app.api.imu", "app.api.status", "app.api.stream", "app.api.camera",
               "app.api.calibration", "app.api.wizard_imu", "app.api.docs")
_OPTIONAL_BLUEPRINTS = ("app.api.recordings", "app.api.recording_files", "app.api.wizard_camera")


def create_app(config: dict | None = None, runtime=None) -> Flask:
    """Build the seapose web app.

    Parameters
    ----------
    config : dict, optional
        Overrides of ``DEFAULTS`` (Flask config keys), e.g. ``{"AUTH": False}``.
    runtime : app.runtime.Runtime, optional
        The running pipeline; stored in ``app.extensions["seapose"]``. Without one,
        data endpoints answer 503.

    Returns
    -------
    flask.Flask
    """
    app = Flask(__name__, static_folder=None)
    app.config.from_mapping(DEFAULTS)
    if config:
        app.config.from_mapping(config)
    if app.config["AUTH"] and not app.config["API_TOKEN"]:
        tf = app.config["TOKEN_FILE"]
        token_path = Path(tf) if tf else Path(app.config["CONFIG_DIR"]) / "api_token"
        token, created = load_or_create_token(token_path.parent, token_path.name)
        app.config["TOKEN_FILE"] = str(token_path)
        app.config["API_TOKEN"] = token
        app.config["TOKEN_CREATED"] = created
    app.extensions["seapose"] = runtime
    app.extensions["seapose.hub"] = StreamHub({"sse": int(app.config["MAX_SSE_STREAMS"]),
                                               "mjpeg": int(app.config["MAX_MJPEG_STREAMS"])})
    app.extensions["seapose.telemetry"] = Telemetry(app.config["DATA_DIR"])

    for modname in _BLUEPRINTS:
        app.register_blueprint(importlib.import_module(modname).bp)
    for modname in _OPTIONAL_BLUEPRINTS:
        try:
            mod = importlib.import_module(modname)
        except ImportError as exc:
            log.info("optional API %s not available (%s)", modname, exc)
            continue
        app.register_blueprint(mod.bp)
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


def create_wsgi_server(app: Flask, host: str = "127.0.0.1", port: int = 8080, *, threads: int | None = None):
    """A waitress server for ``app`` (call ``.run()``; ``.close()`` to stop).

    Every open SSE or MJPEG stream holds one waitress thread, so the pool is the
    stream caps plus 8 for plain requests: streams can never starve them. Output
    is flushed as each chunk is written (waitress sends from its first byte), and
    a slow client's buffer is capped so its generator blocks instead of growing.
    """
    import waitress

    if threads is None:
        threads = int(app.config["MAX_SSE_STREAMS"]) + int(app.config["MAX_MJPEG_STREAMS"]) + 8
    return waitress.create_server(
        app, host=host, port=port, threads=threads, ident="seapose",
        outbuf_high_watermark=2 * 1024 * 1024, channel_timeout=60, connection_limit=200,
        clear_untrusted_proxy_headers=True,
    )
