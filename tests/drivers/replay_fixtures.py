"""Synthetic seapose recordings for the replay tests: seeded IMU + frames + ground truth, no simulator."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from calibration_store.schema import Calibration, Tag, TagMap
from core.geometry import Pose, exp_so3
from core.samples import Frame, ImuSample
from drivers.recording.writer import Recorder

IMU_PERIOD_NS = 10_000_000  # 100 Hz
FRAME_EVERY = 4  # a frame every 4th IMU sample (25 Hz)
LATENCY_NS = 35_000_000  # a frame arrives this long after its exposure


def tagmap() -> TagMap:
    return TagMap(tags=(Tag(0, 0.12, Pose.identity()), Tag(3, 0.12, Pose(np.eye(3), np.array([0.5, 0, 0])))))


def true_pose(t_ns: int) -> Pose:
    s = t_ns / 1e9
    return Pose(exp_so3(np.array([0.0, 0.0, 0.2 * s])), np.array([0.1 * s, np.sin(s), -1.0]))


def events(duration_s: float = 2.0, seed: int = 0, shape=(48, 64)) -> list:
    """IMU samples and frames in arrival order (each frame after the samples taken during its latency)."""
    rng = np.random.default_rng(seed)
    out, pending = [], []
    n = int(duration_s * 1e9 / IMU_PERIOD_NS)
    for k in range(n):
        t = k * IMU_PERIOD_NS
        if k % FRAME_EVERY == 0:
            img = (rng.random(shape) * 255).astype(np.uint8)
            pending.append(Frame(t, img, seq=k // FRAME_EVERY, T_world_cam_true=true_pose(t)))
        out.append(ImuSample(t, rng.normal(size=3), rng.normal(size=3), mag=rng.normal(size=3),
                             temp_c=float(rng.normal(25, 1))))
        while pending and pending[0].t_ns + LATENCY_NS <= t:
            out.append(pending.pop(0))
    return out


def write(path: Path, evs: list, *, calibration: Calibration | None = None, **kw) -> dict:
    """Record ``evs`` (with ground truth at each frame) through ``Recorder``; returns its final status."""
    kw.setdefault("image_format", "png")
    kw.setdefault("blocking", True)
    kw.setdefault("min_free_bytes", 0)
    rec = Recorder(path, calibration or Calibration(), tagmap(), **kw)
    for e in evs:
        if isinstance(e, Frame):
            rec.write_frame(e)
            rec.write_ground_truth(e.t_ns, e.T_world_cam_true)
        else:
            rec.write_imu(e)
    return rec.close()
