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
    parser.add_argument("--max-streams", type=int, default=16, help="most concurrent SSE streams")
    parser.add_argument("--max-video", type=int, default=6, help="most concurrent MJPEG streams")


_ATTITUDE = {"none": "off", "roll_pitch": "roll_pitch", "roll_pitch_yaw": "full"}


def pipeline_options(cfg, *, dead_reckoning: bool = False):
    """The pipeline's options from the ``[filter]`` section (unset keys keep the filter's defaults)
    and ``tags.tracking``: the same for ``serve``, ``record`` and ``replay`` (which also
    dead-reckon, ``dead_reckoning``, for the evaluation)."""
    from dataclasses import replace

    from app.pipeline import PipelineOptions
    from fusion.filter import FilterOptions
    from fusion.tag_tracking import TrackingOptions

    f = cfg.filter
    opts = FilterOptions()
    noise = {k: getattr(f, k) for k in ("accel_noise_density", "gyro_noise_density",
                                         "accel_bias_random_walk", "gyro_bias_random_walk")
             if getattr(f, k) is not None}
    if noise:
        opts = replace(opts, noise=replace(opts.noise, **noise))
    if f.pixel_sigma_px is not None:
        opts = replace(opts, pixel_sigma_px=f.pixel_sigma_px)
    if f.attitude_source is not None:
        opts = replace(opts, attitude_source=_ATTITUDE[f.attitude_source])
    log.info("filter options: %s", opts.to_dict())
    t = cfg.tags
    tracking = TrackingOptions(enabled=t.tracking, region_decimate=t.region_decimate, enhance=t.enhance)
    return PipelineOptions(detector=detector_options(cfg), filter=opts, tracking=tracking,
                           dead_reckoning=dead_reckoning)


def detector_options(cfg):
    """The AprilTag detector's settings from ``[tags]``: one place for the pipeline and ``seapose detect``."""
    from fusion.detect import DetectorOptions

    t = cfg.tags
    return DetectorOptions(family=t.family, quad_decimate=t.decimate, quad_sigma=t.blur,
                           refine_edges=t.refine_edges, max_hamming=t.max_hamming,
                           min_decision_margin=t.min_margin, min_border_px=t.min_border)


def _overrides(args: argparse.Namespace) -> dict:
    o: dict = {"server.host": args.host, "server.port": args.port}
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


def open_configured_source(cfg, source: str, **overrides):
    """The rig named by ``source`` with what the configuration says: the calibration file (unless it
    is the default), the tag map file for ``live`` and ``replay`` (the simulators bring their own),
    ports and camera settings; ``overrides`` replace ``cfg.rig_options()`` entries.

    Returns
    -------
    (rig, calibration store, its ``LoadResult``)
    """
    from calibration_store.store import CalibrationStore, TagMapStore
    from drivers.registry import open_rig, parse_source

    kind, _ = parse_source(source)
    cal_store = CalibrationStore(Path(cfg.paths.calibration))
    res = cal_store.load()
    tagmap = None
    if kind in ("live", "replay"):
        tm_res = TagMapStore(Path(cfg.tags.map)).load()
        if not tm_res.ok:
            log.error("%s", tm_res.error)
        tagmap = None if tm_res.is_default else tm_res.tagmap
    rig = open_rig(source, calibration=None if res.is_default else res.calibration, tagmap=tagmap,
                   **{**cfg.rig_options(), **overrides})
    return rig, cal_store, res


def build(args: argparse.Namespace):
    """Load the configuration, open the source, start the runtime and build the app.

    Returns
    -------
    (app, runtime, viz, cfg) : the Flask app, ``app.runtime.Runtime``, ``app.viz3d.Viz3D`` or None,
    ``app.config.Config``.
    """
    from app.config import load_config
    from app.runtime import Runtime, RuntimeOptions
    from app.server import create_app
    from calibration_store.store import TagMapStore
    from drivers.registry import parse_source

    cfg = load_config(args.config, overrides=_overrides(args))
    config_dir = Path(cfg.paths.config_dir)
    source = cfg.source_spec
    rig, cal_store, res = open_configured_source(cfg, source)

    runtime = Runtime(rig, store=cal_store, calibration_error=res.error,
                      options=RuntimeOptions(pipeline=pipeline_options(cfg),
                                             recording_min_free_bytes=int(cfg.recording.min_free_mb) << 20))
    runtime.start()
    viser_port = None if args.viser_port == 0 else cfg.server.viser_port
    app = create_app({
        "AUTH": cfg.server.auth,
        "CONFIG_DIR": str(config_dir),
        "TOKEN_FILE": str(cfg.server.token_file),
        "DATA_DIR": str(cfg.recording.dir or config_dir),
        "RECORDINGS_DIR": str(cfg.recording.dir or config_dir / "recordings"),
        "VISER_PORT": viser_port,
        "MAX_SSE_STREAMS": args.max_streams,
        "MAX_MJPEG_STREAMS": args.max_video,
        "SOURCE": source,
        "SEAPOSE_CONFIG": cfg,
    }, runtime=runtime)
    # The simulator draws its own world: tag-map edits then stay in memory (shown as not persistent).
    if parse_source(source)[0] == "live":
        app.extensions["seapose.tagmap_store"] = TagMapStore(Path(cfg.tags.map))
    viz = None
    if viser_port:
        from app.viz3d import Viz3D

        viz = Viz3D(runtime, host=cfg.server.host, port=viser_port)
        try:
            viz.start()
            app.config["VISER_PORT"] = viz.port
        except OSError as exc:
            log.error("3D view not started (port %d: %s); the dashboard shows the 2D plot only",
                      viser_port, exc)
            app.config["VISER_PORT"] = None
            viz = None
    return app, runtime, viz, cfg


def run(args: argparse.Namespace) -> int:
    from app.config import ConfigError
    from app.server import create_wsgi_server
    from drivers.errors import DriverError
    from drivers.registry import SourceError

    try:
        app, runtime, viz, cfg = build(args)
    except (ConfigError, SourceError, DriverError, OSError) as exc:
        log.error("cannot start: %s", exc)
        return 2
    try:
        server = create_wsgi_server(app, cfg.server.host, cfg.server.port)
    except OSError as exc:
        log.error("cannot listen on %s:%d: %s", cfg.server.host, cfg.server.port, exc)
        if viz is not None:
            viz.stop()
        runtime.stop()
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
        if viz is not None:
            viz.stop()
        runtime.stop()
    return 0
