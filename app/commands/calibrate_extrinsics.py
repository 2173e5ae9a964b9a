"""`seapose calibrate extrinsics RECORDING.mcap [--save]`: camera-IMU rotation and time offset from motion."""

from __future__ import annotations

import json
import logging
import math
import sys
import time
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

HELP = ("estimate the camera-IMU mounting rotation (T_imu_cam) and time offset from a recording "
        "(gyro rates vs the camera's rotation rates seen through the tags)")


def add_arguments(p) -> None:
    p.add_argument("recording", metavar="RECORDING.mcap", help="a seapose recording with /imu and frames")
    p.add_argument("--save", action="store_true",
                   help="write the rotation and time offset into calibration.json (translation kept)")
    p.add_argument("--calibration", metavar="FILE", default=None,
                   help="calibration.json to update with --save (default: the one in the config dir)")
    p.add_argument("--max-offset", type=float, default=0.2, metavar="S",
                   help="search the time offset within +-S seconds (default 0.2)")
    p.add_argument("--min-tags", type=int, default=1, metavar="N",
                   help="use frames whose pose comes from at least N tags (default 1; single tags "
                        "must be unambiguous)")


def collect(path: str | Path, min_tags: int = 1, max_ambiguity: float = 0.3):
    """Gyro samples and tag-based camera orientations of a recording.

    Returns
    -------
    (t_imu_ns (N,), gyro (N, 3), t_cam_ns (M,), R_world_cam list (M,) of (3, 3) or None, calibration)
    """
    from core.samples import Frame
    from drivers.recording.replay import ReplayRig
    from fusion.detect import DetectorOptions, TagDetector
    from fusion.tag_pose import estimate_camera_pose

    rig = ReplayRig(path)
    try:
        det = TagDetector(DetectorOptions())
        t_imu, gyro, t_cam, R_wc = [], [], [], []
        for ev in rig.events():
            if isinstance(ev, Frame):
                tp = estimate_camera_pose(det.detect(ev.gray), rig.tagmap, rig.calibration.camera)
                ok = (tp is not None and tp.n_tags >= min_tags
                      and (tp.n_tags > 1 or tp.ambiguity < max_ambiguity))
                t_cam.append(int(ev.t_ns))
                R_wc.append(tp.T_world_cam.R if ok else None)
            else:
                t_imu.append(int(ev.t_ns))
                gyro.append(np.asarray(ev.gyro, float))
        return (np.array(t_imu, dtype=np.int64), np.array(gyro).reshape(-1, 3),
                np.array(t_cam, dtype=np.int64), R_wc, rig.calibration)
    finally:
        rig.close()


def run(args) -> int:
    from calibration_store.store import CalibrationStore
    from core.geometry import log_so3
    from fusion.extrinsics import ExtrinsicsError, estimate_extrinsics

    path = Path(args.recording)
    if not path.is_file():
        print(f"seapose calibrate extrinsics: {path}: no such file", file=sys.stderr)
        return 2
    if not 0 < args.max_offset <= 1.0:
        print("seapose calibrate extrinsics: --max-offset must be in (0, 1] s", file=sys.stderr)
        return 2
    wall0 = time.perf_counter()
    try:
        t_imu, gyro, t_cam, R_wc, calibration = collect(path, args.min_tags)
    except Exception as exc:  # a damaged or foreign file: say so, never a traceback
        log.debug("reading %s failed", path, exc_info=True)
        print(f"seapose calibrate extrinsics: cannot read {path}: {exc}", file=sys.stderr)
        return 1
    n_pose = sum(R is not None for R in R_wc)
    try:
        est = estimate_extrinsics(t_imu, gyro, t_cam, R_wc, max_offset_s=args.max_offset)
    except ExtrinsicsError as exc:
        print(f"seapose calibrate extrinsics: {exc} ({len(t_imu)} IMU samples, {n_pose}/{len(t_cam)} "
              "frames with a tag pose)", file=sys.stderr)
        return 1
    given = calibration.extrinsics
    change_deg = math.degrees(float(np.linalg.norm(log_so3(given.T_imu_cam.R.T @ est.R_imu_cam))))
    out = {
        "recording": path.name,
        "imu_samples": int(len(t_imu)),
        "frames": int(len(t_cam)),
        "frames_with_pose": int(n_pose),
        "estimate": est.to_dict(),
        "given": {"T_imu_cam": given.T_imu_cam.to_dict(), "time_offset_s": float(given.time_offset_s)},
        "rotation_change_deg": change_deg,
        "time_offset_change_s": float(est.time_offset_s - given.time_offset_s),
        "wall_s": round(time.perf_counter() - wall0, 3),
        "saved": None,
    }
    sig = est.to_dict()["rotation_sigma_deg"]
    print(f"R_imu_cam: {est.to_dict()['orientation_wxyz']} (wxyz), 1-sigma {max(sig):.3f} deg; "
          f"{change_deg:.2f} deg from the calibration given")
    print(f"time offset (t_imu = t_cam + offset): {est.time_offset_s * 1e3:.2f} ms "
          f"+- {est.time_offset_sigma_s * 1e3:.2f} ms; gyro bias {np.round(est.gyro_bias, 5).tolist()} rad/s")
    if args.save:
        store = CalibrationStore(Path(args.calibration) if args.calibration else None)
        current = store.load()
        base = current.calibration.extrinsics if current.ok else given
        written = store.update(extrinsics=est.applied_to(base))
        out["saved"] = str(written)
        print(f"saved to {written}")
    print(json.dumps(out))
    return 0
