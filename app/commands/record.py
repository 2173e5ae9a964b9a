"""`seapose record [--source live|sim] --duration S --out FILE.mcap`: run the pipeline live and record it.

The pipeline is fed exactly what the file holds, so ``seapose replay`` of the file
gives the same trajectory as this run: each frame is compressed first (lossless
PNG for the simulator, JPEG for the live camera) and the pipeline sees the
*decoded* pixels; calibration and tag map are the round-tripped documents a
replay reads back (``/calibration`` with ``/camera/calibration``'s intrinsics).
"""

from __future__ import annotations

import json
import logging
import sys
import time
from dataclasses import replace
from pathlib import Path

log = logging.getLogger(__name__)

HELP = "run the pipeline on the live or simulated rig and record everything (with /estimate/pose) to MCAP"


def add_arguments(p) -> None:
    p.add_argument("--source", default="sim", help="live | sim[:SCENARIO] (default: sim)")
    p.add_argument("--duration", type=float, required=True, metavar="S", help="seconds of sensor time")
    p.add_argument("--out", required=True, metavar="FILE.mcap")
    p.add_argument("--seed", type=int, default=0, help="simulator seed")
    p.add_argument("--realtime", action="store_true", help="pace the simulator in real time")
    p.add_argument("--out-tum", metavar="FILE", help="also write the per-frame fused T_world_cam (TUM)")
    p.add_argument("--image-format", choices=("png", "jpeg"), default=None,
                   help="frame compression (default: jpeg; the pipeline sees the decoded pixels either way)")
    p.add_argument("--force", action="store_true", help="overwrite FILE.mcap if it exists")
    p.add_argument("--config", type=Path, default=None,
                   help="config.toml (ports, calibration and tag map files, [filter]; default: in the "
                        "config dir)")


def as_recorded(calibration, tagmap):
    """(calibration, tagmap) as a replay of the file will read them back."""
    from drivers.recording import format as rf

    cam_doc = rf.decode_camera_calibration(rf.encode_camera_calibration(0, calibration.camera))
    cal = rf.calibration_from_recording(rf.decode_json(rf.encode_json(calibration.to_dict()), "/calibration"),
                                        cam_doc)
    tm = rf.tagmap_from_recording(rf.decode_json(rf.encode_json(tagmap.to_dict()), "/tagmap"))
    return cal, tm


def run(args) -> int:
    from app.compose import open_source, pipeline_options
    from app.config import ConfigError, load_config
    from app.outputs.base import OutputContext
    from app.outputs.recorder import RecorderOutput
    from app.outputs.tum import TumOutput
    from core.errors import SourceError
    from core.samples import Frame
    from drivers.errors import DriverError
    from drivers.recording import format as rf
    from drivers.recording.writer import Recorder, RecorderError
    from fusion.pipeline import Pipeline

    if not args.duration > 0:
        print("seapose record: --duration must be > 0", file=sys.stderr)
        return 2
    kind = args.source.partition(":")[0]
    if kind not in ("live", "sim"):
        print(f"seapose record: --source must be live or sim[:SCENARIO], got {args.source!r}",
              file=sys.stderr)
        return 2
    out = Path(args.out)
    if out.exists() and not args.force:
        print(f"seapose record: {out} exists (use --force to overwrite)", file=sys.stderr)
        return 2
    image_format = args.image_format or "jpeg"
    try:
        cfg = load_config(args.config)
    except ConfigError as exc:
        print(f"seapose record: {exc}", file=sys.stderr)
        return 2
    try:
        rig, _, _ = open_source(cfg, args.source, seed=args.seed,
                                realtime=args.realtime or kind == "live",
                                duration_s=args.duration if kind == "sim" else None)
    except (SourceError, DriverError, OSError, KeyError, ValueError) as exc:
        print(f"seapose record: cannot open source {args.source!r}: {exc}", file=sys.stderr)
        return 1
    calibration, tagmap = as_recorded(rig.calibration, rig.tagmap)
    try:
        rec = Recorder(out, rig.calibration, rig.tagmap, image_format=image_format,
                       blocking=kind == "sim", overwrite=True)
    except RecorderError as exc:
        rig.close()
        print(f"seapose record: {exc}", file=sys.stderr)
        return 1
    pipe = Pipeline(calibration, tagmap, pipeline_options(cfg, dead_reckoning=True))
    recorder = RecorderOutput(rec, ground_truth=getattr(rig, "ground_truth", None))
    outputs = [recorder]
    if args.out_tum:
        try:
            outputs.append(TumOutput(args.out_tum, blocking=kind == "sim"))
        except OSError as exc:
            rec.close()
            rig.close()
            print(f"seapose record: cannot write {args.out_tum}: {exc.strerror or exc}", file=sys.stderr)
            return 2
    context = OutputContext(calibration, tagmap, pipe.estimate)
    for out in outputs:
        out.start(context)
    wall0 = time.perf_counter()
    t0 = None
    try:
        for event in rig.events():
            t0 = event.t_ns if t0 is None else t0
            if kind == "live" and event.t_ns - t0 > args.duration * 1e9:
                break
            if isinstance(event, Frame):
                encoded = rf.encode_pixels(event.image, image_format)
                truth_seen = event.T_world_cam_true
                if truth_seen is not None:
                    truth_seen = rf.decode_pose(rf.encode_pose(event.t_ns, truth_seen))[1]
                seen = replace(event, image=rf.decode_pixels(encoded), T_world_cam_true=truth_seen,
                               encoded=encoded)
                result = pipe.process_frame(seen)
                for out in outputs:
                    out.on_frame(seen, result)
            else:
                pipe.process_imu(rf.decode_imu(rf.encode_imu(event)))  # as a replay reads it
                for out in outputs:
                    out.on_imu(event)
            if not recorder.active:
                log.error("the recorder stopped (%s); ending the run", rec.status()["state"])
                break
    except KeyboardInterrupt:
        log.info("interrupted: finishing the recording")
    finally:
        status = recorder.close()
        for out in outputs[1:]:
            out.close()
        rig.close()
    status.update({"wall_s": round(time.perf_counter() - wall0, 3), "frames": pipe.n_frames,
                   "imu_samples": pipe.n_imu, "detections": pipe.n_detections, "source": args.source})
    print(json.dumps(status))
    return 0 if status["state"] == "stopped" else 1
