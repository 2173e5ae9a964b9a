"""Extrinsics benchmark on the simulated rig (not a unit test): a recording whose calibration.json has a
T_imu_cam rotation 10 degrees off the true mount, then `seapose calibrate extrinsics` on it.

Usage, from the repo root:
    .venv/bin/python -m tests.fusion.extrinsics_sim_run --seed 0 --offset 0.02 --out /tmp/ext.mcap
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np

from app.commands.simulate import record_sim
from calibration_store.schema import Calibration, Extrinsics
from core.geometry import Pose, log_so3, rpy_to_rotmat
from drivers.sim.rig import SimRig

ROOT = Path(__file__).resolve().parents[2]


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--offset", type=float, default=0.02, help="true time offset, s")
    ap.add_argument("--duration", type=float, default=45.0)
    ap.add_argument("--out", default="/tmp/extrinsics_sim.mcap")
    args = ap.parse_args()
    given = Extrinsics()  # what the user believes (the default mount)
    R_err = rpy_to_rotmat(math.radians(6.0), math.radians(-6.0), math.radians(5.0))
    true_ext = Extrinsics(Pose(given.T_imu_cam.R @ R_err, given.T_imu_cam.t.copy()), args.offset)
    wrong_deg = math.degrees(float(np.linalg.norm(log_so3(R_err))))
    base = SimRig("extrinsics", seed=args.seed, duration_s=args.duration)
    rig = base.with_calibration(Calibration(camera=base.calibration.camera, extrinsics=true_ext))
    given_cal = Calibration(camera=base.calibration.camera, extrinsics=given)
    record_sim(rig, Path(args.out), image_format="png", calibration=given_cal)
    p = subprocess.run([str(ROOT / ".venv/bin/seapose"), "calibrate", "extrinsics", args.out],
                       capture_output=True, text=True, cwd=ROOT)
    if p.returncode != 0:
        print(p.stderr, file=sys.stderr)
        return 1
    out = json.loads(p.stdout.strip().splitlines()[-1])
    q = out["estimate"]["orientation_wxyz"]
    R_est = Pose.from_quat(q, [0, 0, 0]).R
    err_deg = math.degrees(float(np.linalg.norm(log_so3(R_est.T @ true_ext.T_imu_cam.R))))
    print(json.dumps({"seed": args.seed, "given_error_deg": round(wrong_deg, 3),
                      "rotation_error_deg": round(err_deg, 4),
                      "rotation_sigma_deg": out["estimate"]["rotation_sigma_deg"],
                      "time_offset_true_s": args.offset, "time_offset_s": out["estimate"]["time_offset_s"],
                      "time_offset_error_ms": round((out["estimate"]["time_offset_s"] - args.offset) * 1e3,
                                                    3),
                      "time_offset_sigma_ms": round(out["estimate"]["time_offset_sigma_s"] * 1e3, 3),
                      "frames_with_pose": out["frames_with_pose"], "frames": out["frames"]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
