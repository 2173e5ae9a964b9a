"""`seapose serve`: run the pipeline on a source and serve the dashboard, REST API and 3D view."""

from __future__ import annotations

import argparse
import logging
import signal
from pathlib import Path

log = logging.getLogger(__name__)

HELP = "run the pipeline and serve the dashboard, REST API (/api/v1) and 3D view"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--source", default=None,
                        help="sim[:SCENARIO], sim-uart[:SCENARIO], live or replay:FILE.mcap "
                             "(default: the configuration's source, sim)")
    parser.add_argument("--host", default=None, help="address to listen on (default 0.0.0.0: the LAN)")
    parser.add_argument("--port", type=int, default=None, help="HTTP port (default 8080)")
    parser.add_argument("--no-auth", action="store_true",
                        help="no token for state-changing requests (closed lab network only)")
    parser.add_argument("--viser-port", type=int, default=None, help="3D view port (default 8081; 0: off)")
    parser.add_argument("--config", type=Path, default=None, help="config.toml (default: in the config dir)")
    parser.add_argument("--max-streams", type=int, default=None,
                        help="most concurrent SSE streams (default: server.max_sse_streams, 16)")
    parser.add_argument("--max-video", type=int, default=None,
                        help="most concurrent MJPEG streams (default: server.max_mjpeg_streams, 6)")


def _overrides(args: argparse.Namespace) -> dict:
    o: dict = {"server.host": args.host, "server.port": args.port,
               "server.max_sse_streams": args.max_streams, "server.max_mjpeg_streams": args.max_video}
    if args.no_auth:
        o["server.auth"] = False
    if args.viser_port:
        o["server.viser_port"] = args.viser_port
    if args.source:
        kind, _, arg = args.source.partition(":")
        o["source.kind"] = kind
        if kind in ("sim", "sim-uart") and arg:
            o["source.scenario"] = arg
        elif kind == "replay":
            o["source.replay"] = arg or None
    return o


def run(args: argparse.Namespace) -> int:
    from app.compose import build_server
    from app.config import ConfigError, load_config
    from app.server import create_wsgi_server
    from core.errors import SourceError
    from drivers.errors import DriverError

    try:
        cfg = load_config(args.config, overrides=_overrides(args))
        built = build_server(cfg, viz3d=args.viser_port != 0)
    except (ConfigError, SourceError, DriverError, OSError) as exc:
        log.error("cannot start: %s", exc)
        return 2
    app = built.app
    try:
        server = create_wsgi_server(app, cfg.server.host, cfg.server.port)
    except OSError as exc:
        log.error("cannot listen on %s:%d: %s", cfg.server.host, cfg.server.port, exc)
        built.close()
        return 2
    shown = "localhost" if cfg.server.host in ("0.0.0.0", "::") else cfg.server.host
    url = f"http://{shown}:{server.effective_port}/"
    if app.config["AUTH"]:
        if app.config.get("TOKEN_CREATED"):
            log.warning("new API token (shown this once; kept in %s): open %s#token=%s",
                        app.config["TOKEN_FILE"], url, app.config["API_TOKEN"])
        else:
            log.info("dashboard at %s (API token in %s)", url, app.config["TOKEN_FILE"])
    else:
        log.warning("dashboard at %s with authentication OFF (--no-auth)", url)

    def shutdown(*_a) -> None:
        # The handler runs in this (main) thread, inside waitress's select loop: leave it like Ctrl-C.
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, shutdown)
    try:
        server.run()
    except KeyboardInterrupt:
        pass
    finally:
        log.info("shutting down")
        try:
            server.task_dispatcher.shutdown(cancel_pending=True, timeout=3)
            server.close()
        except Exception:  # noqa: BLE001 - already closed
            pass
        built.close()
        index = app.extensions.get("seapose.recording_index")
        if index is not None:
            index.stop()  # and its describer child, if one is reading a file
    return 0
