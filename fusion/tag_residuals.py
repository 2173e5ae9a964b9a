"""Moved-tag watch: per-tag corner residuals against the fused camera pose, and the tags that stay off.

A bumped tag keeps its old pose in the map. Its corners then sit off their predicted pixels in
every frame, by roughly ``f * displacement / range``, while the other tags' residuals stay at
the detector's noise. ``TagResidualMonitor`` keeps, per mapped tag, the last ``window`` frames'
corner RMS (px) against the fused ``T_world_cam`` and a range-scaled displacement estimate (m),
and names a tag as moved when the median of its window is both above ``min_bias_px`` and
``ratio`` times the median of the other tags' medians: biased against the others, not just a
noisy frame or a poor filter state (which raises every tag's residuals alike).

It takes plain data (a pose, detections with ``id`` and ``corners_px``), so the pipeline feeds it
and the filter is untouched.
"""

from __future__ import annotations

import logging
import threading
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from calibration_store.schema import CameraCalibration, TagMap
from core.geometry import Pose
from fusion.tag_geometry import tag_geometry

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TagResidualOptions:
    """When a tag counts as moved."""

    window: int = 90  # frames of one tag kept (3 s of views at 30 fps)
    min_views: int = 30  # a tag is judged only with this many views in its window
    min_bias_px: float = 1.5  # its median corner RMS must exceed this ...
    ratio: float = 4.0  # ... and this many times the other tags' typical one
    min_others: int = 2  # tags to compare against (seen in the window too)

    def __post_init__(self) -> None:
        if not (self.window >= self.min_views >= 3):
            raise ValueError("need window >= min_views >= 3")
        if not (self.min_bias_px > 0 and self.ratio > 1 and self.min_others >= 1):
            raise ValueError("need min_bias_px > 0, ratio > 1, min_others >= 1")


class TagResidualMonitor:
    """Per-tag residual statistics over a sliding window of frames.

    Parameters
    ----------
    tagmap : TagMap
    camera : CameraCalibration
        Intrinsics of the frames.
    options : TagResidualOptions
    """

    def __init__(self, tagmap: TagMap, camera: CameraCalibration, options: TagResidualOptions | None = None):
        self.options = options or TagResidualOptions()
        self.camera = camera
        self._geometry = tag_geometry(tagmap)
        self._rms: dict[int, deque[float]] = {}
        self._disp: dict[int, deque[float]] = {}
        self._lock = threading.Lock()  # fed by the pipeline thread, read by status requests

    def add_frame(self, T_world_cam: Pose, detections: Sequence) -> None:
        """Residuals of every mapped tag in ``detections`` against ``T_world_cam`` (a fused, trusted pose)."""
        mapped = [d for d in detections if int(d.id) in self._geometry]
        if not mapped:
            return
        obj = np.concatenate([self._geometry[int(d.id)][0] for d in mapped])
        T_cam_world = T_world_cam.inverse()
        p_cam = T_cam_world.apply(obj)
        if (p_cam[:, 2] <= 0.05).any():
            return  # a pose that puts seen tags behind the camera is not one to judge tags by
        uv, _ = cv2.projectPoints(p_cam.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), self.camera.K,
                                  self.camera.dist)
        uv = uv.reshape(-1, 4, 2)
        # np.mean / np.linalg.norm's numbers without their overhead (this runs at every frame)
        centre = p_cam.reshape(-1, 4, 3).sum(axis=1) / 4
        rng = np.sqrt((centre * centre).sum(axis=1))
        f = 0.5 * (self.camera.fx + self.camera.fy)
        w = self.options.window
        r = np.stack([np.asarray(d.corners_px, float).reshape(4, 2) for d in mapped]) - uv
        rms = np.sqrt((r * r).sum(axis=2).sum(axis=1) / 4)
        with self._lock:
            for k, d in enumerate(mapped):
                tid = int(d.id)
                self._rms.setdefault(tid, deque(maxlen=w)).append(float(rms[k]))
                self._disp.setdefault(tid, deque(maxlen=w)).append(float(rms[k] * rng[k] / f))

    def suspects(self) -> list[dict]:
        """Tags whose residuals stay biased against the others, the worst first.

        Returns
        -------
        list of dict
            ``{"id", "bias_px", "others_px", "views", "offset_m"}``: the tag's median corner RMS,
            the other tags' typical one, the views judged, and the displacement that explains it.
        """
        o = self.options
        with self._lock:
            rms = {t: np.array(v) for t, v in self._rms.items() if len(v) >= o.min_views}
            disp = {t: np.array(self._disp[t]) for t in rms}
        med = {t: float(np.median(v)) for t, v in rms.items()}
        out = []
        for tid, m in med.items():
            others = [v for t, v in med.items() if t != tid]
            if len(others) < o.min_others:
                continue
            typical = float(np.median(others))
            if m > o.min_bias_px and m > o.ratio * typical:
                out.append({"id": tid, "bias_px": round(m, 2), "others_px": round(typical, 2),
                            "views": len(rms[tid]), "offset_m": round(float(np.median(disp[tid])), 4)})
        out.sort(key=lambda s: -s["bias_px"])
        return out

    def status(self) -> dict:
        """``{"suspect_moved": [...], "tags_watched": n}`` for ``/api/v1/status``."""
        suspects = self.suspects()
        with self._lock:
            n = len(self._rms)
        return {"suspect_moved": suspects, "tags_watched": n}


def moved_tag_warning(suspect: dict) -> str:
    """The operator's line for one suspect (``TagResidualMonitor.suspects`` item)."""
    return (f"tag {suspect['id']} looks moved: its corners sit {suspect['bias_px']:.1f} px off the map "
            f"(about {100 * suspect['offset_m']:.1f} cm) where the other tags fit to "
            f"{suspect['others_px']:.1f} px; survey the tag field (seapose survey) to remap it")
