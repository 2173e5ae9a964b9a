"""`seapose import video|images SRC --calibration FILE --tagmap FILE [--fps F] [--imu CSV] --out F.mcap`:
one's own footage (and BNO055 log) as a recording in DESIGN.md's format, offline, for `seapose replay`."""

from __future__ import annotations

import itertools
import json
import logging
import sys
import time
from dataclasses import replace
from pathlib import Path

log = logging.getLogger(__name__)

HELP = "turn a video or a folder of stills (and a BNO055 CSV log) into a recording for seapose replay"
T0_NS = 1_000_000_000  # the recording clock starts 1 s in, at the first frame (as the simulator's)


def add_arguments(p) -> None:
    from drivers.footage import ACCEL_UNITS, GYRO_UNITS, IMU_KEYS, MAG_UNITS, QUAT_UNITS, TIME_UNITS

    p.add_argument("kind", choices=("video", "images"), help="a video file or a folder of stills")
    p.add_argument("src", metavar="SRC", help="the video file (mp4, avi, mkv ...) or the folder")
    p.add_argument("--calibration", required=True, metavar="FILE",
                   help="the camera: calibration.json, a ROS camera_info YAML (ost.yaml) or an OpenCV "
                        "calibration file (FileStorage .yml/.xml)")
    p.add_argument("--tagmap", required=True, metavar="FILE", help="tagmap.json (seapose.tagmap/1)")
    p.add_argument("--out", required=True, metavar="FILE.mcap")
    p.add_argument("--fps", type=float, default=None,
                   help="frame rate: time stamps i / fps (default: the container's, or the stills' names "
                        "or EXIF)")
    p.add_argument("--start", type=float, default=0.0, metavar="S",
                   help="skip the footage before S seconds from its first frame")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="import only S seconds")
    p.add_argument("--grey", action="store_true", help="store the frames grey (smaller; the pipeline "
                                                        "sees grey anyway)")
    p.add_argument("--jpeg-quality", type=int, default=90, help="JPEG quality of re-encoded frames")
    p.add_argument("--force", action="store_true", help="overwrite FILE.mcap if it exists")
    g = p.add_argument_group("BNO055 log")
    g.add_argument("--imu", metavar="CSV", help="a BNO055 CSV log to record as /imu")
    g.add_argument("--imu-columns", metavar="KEY=COL,...",
                   help=f"which column holds what (keys {', '.join(IMU_KEYS)}; a column by header name "
                        "or 0-based index; default: columns named as the keys)")
    g.add_argument("--imu-units", choices=("si", "counts"), default="si",
                   help="si (m/s^2, rad/s, uT, unit quaternion) or the BNO055's raw register counts "
                        "(100/m/s^2, 16/deg/s, 16/uT, 2^14) (default si)")
    g.add_argument("--imu-accel-unit", choices=tuple(ACCEL_UNITS), default=None)
    g.add_argument("--imu-gyro-unit", choices=tuple(GYRO_UNITS), default=None,
                   help="counts: 16 per deg/s (the chip's default), counts_rps: 900 per rad/s")
    g.add_argument("--imu-mag-unit", choices=tuple(MAG_UNITS), default=None)
    g.add_argument("--imu-quat-unit", choices=tuple(QUAT_UNITS), default=None)
    g.add_argument("--imu-time-unit", choices=tuple(TIME_UNITS), default="s",
                   help="unit of the log's time column (default s)")
    g.add_argument("--imu-offset", type=float, default=0.0, metavar="S",
                   help="time offset: footage time = log time + S (default 0)")


def _fail(msg: str, code: int = 2) -> int:
    print(f"seapose import: {msg}", file=sys.stderr)
    return code


def run(args) -> int:
    import cv2

    from calibration_store.camera_files import load_camera_file
    from calibration_store.schema import SchemaError, TagMap
    from core.samples import Frame
    from drivers.footage import (
        FootageError,
        ImuCsvFormat,
        parse_columns,
        read_bno055_csv,
        read_images,
        read_video,
    )
    from drivers.recording.writer import Recorder, RecorderError

    out = Path(args.out)
    if out.exists() and not args.force:
        return _fail(f"{out} exists (use --force to overwrite)")
    if not (args.start >= 0) or (args.duration is not None and not args.duration > 0):
        return _fail("--start must be >= 0 and --duration > 0")
    if not 10 <= args.jpeg_quality <= 100:
        return _fail("--jpeg-quality must be 10..100")
    try:
        calibration, kind = load_camera_file(args.calibration)
    except (SchemaError, OSError) as exc:
        return _fail(f"--calibration {args.calibration}: {exc}")
    try:
        tagmap = TagMap.from_dict(json.loads(Path(args.tagmap).read_text(encoding="utf-8")))
    except (SchemaError, OSError, ValueError) as exc:
        return _fail(f"--tagmap {args.tagmap}: {exc}")
    imu = []
    try:
        if args.imu:
            fmt = ImuCsvFormat(parse_columns(args.imu_columns), args.imu_units, args.imu_accel_unit,
                               args.imu_gyro_unit, args.imu_mag_unit, args.imu_quat_unit, args.imu_time_unit,
                               args.imu_offset)
            imu = read_bno055_csv(args.imu, fmt)
        skipped: list[str] = []
        frames = (read_video(args.src, fps=args.fps) if args.kind == "video"
                  else read_images(args.src, fps=args.fps, skipped=skipped))
        first = next(frames, None)
    except FootageError as exc:
        return _fail(str(exc))
    if first is None:
        return _fail(f"{args.src}: no frames")
    h, w = first.image.shape[:2]
    if tuple(calibration.camera.image_size) != (w, h):
        cw, ch = calibration.camera.image_size
        return _fail(f"the calibration ({args.calibration}) is for {cw}x{ch} images, the footage is {w}x{h}: "
                     "calibrate at the footage's size")
    log.info("importing %s %s (%dx%d), camera from a %s file, %s tag map%s", args.kind, args.src, w, h, kind,
             tagmap.family, f", IMU from {args.imu} ({len(imu)} samples)" if args.imu else ", no IMU")
    t_origin = first.t_s  # footage time of the first frame -> recording T0_NS
    t_lo = t_origin + args.start
    t_hi = None if args.duration is None else t_lo + args.duration

    def ns(t_s: float) -> int:
        return T0_NS + int(round((t_s - t_origin) * 1e9))

    try:
        rec = Recorder(out, calibration, tagmap, image_format="jpeg", jpeg_quality=args.jpeg_quality,
                       blocking=True, overwrite=True)
    except RecorderError as exc:
        return _fail(str(exc), 1)
    wall0 = time.perf_counter()
    n_frames = n_imu = 0
    k = 0
    t_first = t_last = None
    try:
        for fr in itertools.chain([first], frames):
            if fr.t_s < t_lo:
                continue
            if t_hi is not None and fr.t_s >= t_hi:
                break
            t_ns = ns(fr.t_s)
            while k < len(imu) and imu[k].t_ns <= int(round(fr.t_s * 1e9)):  # samples up to the frame
                s = imu[k]
                k += 1
                if s.t_ns * 1e-9 >= t_lo:
                    rec.write_imu(replace(s, t_ns=ns(s.t_ns * 1e-9)))
                    n_imu += 1
            image = fr.image
            if args.grey and image.ndim == 3:
                image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
            encoded = fr.encoded if not args.grey or fr.image.ndim == 2 else None
            rec.write_frame(Frame(t_ns=t_ns, image=image, seq=n_frames), encoded)
            n_frames += 1
            t_first = fr.t_s if t_first is None else t_first
            t_last = fr.t_s
            if not rec.active:
                break
        while k < len(imu) and (t_hi is None or imu[k].t_ns * 1e-9 < t_hi) and t_last is not None \
                and imu[k].t_ns * 1e-9 <= t_last + 0.5:  # the IMU a little past the last frame
            if imu[k].t_ns * 1e-9 >= t_lo:
                rec.write_imu(replace(imu[k], t_ns=ns(imu[k].t_ns * 1e-9)))
                n_imu += 1
            k += 1
    except FootageError as exc:
        rec.close()
        out.unlink(missing_ok=True)
        return _fail(str(exc))
    finally:
        status = rec.close()
    wall = time.perf_counter() - wall0
    if n_frames == 0:
        out.unlink(missing_ok=True)
        return _fail("no frame in the chosen span (--start / --duration)")
    span = (t_last - t_first) if n_frames > 1 else 0.0
    if args.imu and n_imu == 0:
        log.warning("no IMU sample falls within the footage: check --imu-offset and --imu-time-unit")
    summary = {
        "out": str(out), "state": status["state"], "frames": n_frames, "imu_samples": n_imu,
        "imu": "bno055" if n_imu else "none", "image_size": [w, h], "calibration_from": kind,
        "family": tagmap.family, "duration_s": round(span, 3), "wall_s": round(wall, 3),
        "speedup": round(span / wall, 2) if wall > 0 and span > 0 else None,
        "skipped": [] if args.kind == "video" else skipped, "bytes": status.get("bytes"),
    }
    print(json.dumps(summary))
    return 0 if status["state"] == "stopped" else 1
