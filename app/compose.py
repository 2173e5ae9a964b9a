"""The composition root: source, pipeline, runtime, web app and outputs, built from one ``Config``.

``serve``, ``record`` and ``replay`` all build here, so a setting means the same in each:

- ``pipeline_options(cfg)``: the ``[filter]`` and ``[tags]`` settings as ``PipelineOptions``
  (``detector_options(cfg)``: the ``[tags]`` detector settings, also for ``seapose detect``);
- ``open_source(cfg, spec)``: the rig a ``--source`` names, with the configured files and devices;
- ``build_runtime(cfg, rig, ...)``: the server's pipeline thread with its outputs (SSE, 3D view);
- ``build_server(cfg)``: all of it plus the Flask app (``app.server.create_app``) and the
  MAVLink and Foxglove outputs when configured (``mavlink_output``, ``foxglove_output``, also
  used by ``seapose replay --mavlink / --foxglove``).

Outputs (``app.outputs``) get their settings from their ``[outputs.NAME]`` section.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from pathlib import Path

log = logging.getLogger(__name__)

_ATTITUDE = {"none": "off", "roll_pitch": "roll_pitch", "roll_pitch_yaw": "full"}


def pipeline_options(cfg, *, dead_reckoning: bool = False):
    """The pipeline's options from the ``[filter]`` section (unset keys keep the filter's defaults)
    and ``tags.tracking``: the same for ``serve``, ``record`` and ``replay`` (which also
    dead-reckon, ``dead_reckoning``, for the evaluation)."""
    from fusion.filter import FilterOptions
    from fusion.pipeline import PipelineOptions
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
    tracking = TrackingOptions(enabled=t.tracking, region_decimate=t.region_decimate, enhance=t.enhance,
                               max_regions=t.max_regions)
    return PipelineOptions(detector=detector_options(cfg), filter=opts, tracking=tracking,
                           dead_reckoning=dead_reckoning, family=t.family)


def detector_options(cfg, tagmap=None):
    """The AprilTag detector's settings from ``[tags]``: one place for ``serve``, ``record``,
    ``replay`` and ``seapose detect``.

    The family is the tag map's when one is given (the pipeline always detects its map's family),
    else ``[tags] family``, else tag36h11.
    """
    from core.tag_families import DEFAULT_FAMILY
    from fusion.detect import DetectorOptions

    t = cfg.tags
    family = tagmap.family if tagmap is not None else (t.family or DEFAULT_FAMILY)
    return DetectorOptions(family=family, quad_decimate=t.decimate, quad_sigma=t.blur,
                           refine_edges=t.refine_edges, max_hamming=t.max_hamming,
                           min_decision_margin=t.min_margin, min_border_px=t.min_border)


def family_problem(cfg, tagmap, where: str) -> str | None:
    """Why ``tagmap`` cannot be used with ``[tags] family`` (None when it can, or the key is unset)."""
    want = cfg.tags.family
    if want is None or tagmap is None or tagmap.family == want:
        return None
    return (f"[tags] family is {want} but the tag map of {where} is {tagmap.family}: change one of them "
            "(family = \"map\" follows the tag map)")


def open_source(cfg, source: str | None = None, **overrides):
    """The rig named by ``source`` (default ``cfg.source_spec``) with what the configuration says:
    the calibration file (unless it is the default), the tag map file for ``live`` and ``replay``
    (the simulators bring their own), ports and camera settings; ``overrides`` replace
    ``cfg.rig_options()`` entries.

    Returns
    -------
    (rig, calibration store, its ``LoadResult``)
    """
    from calibration_store.store import CalibrationStore, TagMapStore
    from drivers.registry import open_rig, parse_source

    source = source or cfg.source_spec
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
    where = {"live": f"{cfg.tags.map}", "replay": "the recording"}.get(kind, "the simulator")
    problem = family_problem(cfg, rig.tagmap, where)
    if problem is not None:
        rig.close()
        from app.config import ConfigError

        raise ConfigError("tags.family", problem)
    return rig, cal_store, res


def build_runtime(cfg, rig, *, store=None, calibration_error: str | None = None, options=None):
    """The server's runtime over ``rig``, with the SSE output (``[outputs.sse]``) it always has."""
    from app.outputs.sse import SseOutput
    from app.runtime import Runtime, RuntimeOptions

    if options is None:
        options = RuntimeOptions(pipeline=pipeline_options(cfg),
                                 recording_min_free_bytes=int(cfg.recording.min_free_mb) << 20)
    runtime = Runtime(rig, store=store, calibration_error=calibration_error, options=options)
    runtime.add_output(SseOutput(runtime, imu_hz=cfg.outputs.sse.imu_hz, pose_hz=cfg.outputs.sse.pose_hz))
    return runtime


def open_viz3d(cfg, runtime):
    """The 3D view output on ``server.viser_port`` (None if the port cannot be bound: the dashboard
    then shows its 2D plot only)."""
    from app.outputs.viz3d import Viz3D

    viz = Viz3D(host=cfg.server.host, port=cfg.server.viser_port, rate_hz=cfg.outputs.viz3d.rate_hz,
                max_points=cfg.outputs.viz3d.track_points)
    try:
        viz.open()
    except OSError as exc:
        log.error("3D view not started (port %d: %s); the dashboard shows the 2D plot only",
                  cfg.server.viser_port, exc)
        return None
    runtime.add_output(viz)
    return viz


def mavlink_output(cfg, *, url: str | None = None, blocking: bool = False):
    """The MAVLink output of ``[outputs.mavlink]`` (``url`` overrides its ``url``), or None when no
    url is set. Its link opens on its own thread: a port that cannot be opened is its health's error."""
    import numpy as np

    from app.outputs.mavlink import CAM_ORIENTATIONS, MavlinkOutput
    from core.geometry import Pose

    m = cfg.outputs.mavlink
    url = url or m.url
    if url is None:
        return None
    T_body_cam = Pose(CAM_ORIENTATIONS[m.cam_orientation], np.array([m.cam_x_m, m.cam_y_m, m.cam_z_m]))
    origin = None if m.origin_lat_deg is None else (m.origin_lat_deg, m.origin_lon_deg, m.origin_alt_m)
    return MavlinkOutput(url, baud=m.baud, message=m.message, T_body_cam=T_body_cam,
                         max_sigma_m=m.max_sigma_m, system_id=m.system_id, origin=origin, blocking=blocking)


def foxglove_output(cfg, *, port: int | None = None, blocking: bool = False, strict: bool = False):
    """The Foxglove WebSocket output of ``[outputs.foxglove]`` on ``server.host`` (``port`` overrides
    its port and enables it), or None when not enabled. A port that cannot be bound is logged and
    the output kept: its thread tries again and its health line shows the error (``strict``: the
    ``OSError`` is raised instead, for a command that asked for it)."""
    from app.outputs.foxglove_live import FoxgloveOutput

    f = cfg.outputs.foxglove
    if port is None and not f.enabled:
        return None
    out = FoxgloveOutput(host=cfg.server.host, port=f.port if port is None else port,
                         image_format=f.image_format, blocking=blocking)
    try:
        out.open()
    except OSError as exc:
        if strict:
            raise
        log.error("%s", exc)
    return out


def run_with_outputs(rig, outputs, *, options, tagmap=None, **kw):
    """``fusion.pipeline.run_headless`` over ``rig`` feeding ``outputs`` (started first with the
    recording's calibration, tag map and the fused estimate on demand, closed last): the
    headless commands' way to the output protocol (``seapose replay``). ``tagmap`` replaces the
    recording's map (``seapose replay --tagmap``)."""
    from app.outputs.base import OutputContext
    from fusion.pipeline import Pipeline, run_headless

    tagmap = rig.tagmap if tagmap is None else tagmap
    pipe = Pipeline(rig.calibration, tagmap, options)
    context = OutputContext(rig.calibration, tagmap, pipe.estimate)
    for out in outputs:
        out.start(context)
    try:
        return run_headless(rig, options=options, pipeline=pipe, observers=outputs, **kw)
    finally:
        for out in outputs:
            try:
                out.close()
            except Exception:  # noqa: BLE001 - one output's failure must not hide the others'
                log.exception("closing output %s", getattr(out, "name", out))


@dataclass
class Server:
    """What ``build_server`` made: the Flask app, the running runtime, the 3D view (or None)."""

    app: object
    runtime: object
    viz: object | None
    cfg: object

    def close(self) -> None:
        """Stop the runtime, which closes every output (the 3D view among them)."""
        self.runtime.stop()


def build_server(cfg, *, viz3d: bool = True) -> Server:
    """Open the source, start the runtime with its outputs and build the app (``seapose serve``)."""
    from app.server import create_app
    from calibration_store.store import TagMapStore
    from drivers.registry import parse_source

    rig, cal_store, res = open_source(cfg)
    runtime = build_runtime(cfg, rig, store=cal_store, calibration_error=res.error)
    viz = open_viz3d(cfg, runtime) if viz3d else None
    for out in (mavlink_output(cfg), foxglove_output(cfg)):
        if out is not None:
            runtime.add_output(out)
    runtime.start()
    app = create_app(cfg, runtime)
    app.config["VISER_PORT"] = viz.port if viz is not None else None
    # The simulator draws its own world: tag-map edits then stay in memory (shown as not persistent).
    if parse_source(cfg.source_spec)[0] == "live":
        app.extensions["seapose.tagmap_store"] = TagMapStore(Path(cfg.tags.map))
    return Server(app=app, runtime=runtime, viz=viz, cfg=cfg)
