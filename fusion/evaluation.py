"""Accuracy of fused, tag-only and IMU-only camera poses against ground truth (no alignment)."""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence

import numpy as np

from core.geometry import Pose, rotation_angle

log = logging.getLogger(__name__)

CHI2_3_3SIGMA = 14.156  # chi-square, 3 dof, at 0.9973 (the 3-sigma probability)
OUTAGE_MIN_S = 3.0
OUTAGE_MAX_S = 6.0


def _position_cov(s) -> np.ndarray | None:
    """A (3, 3) position covariance from a sigma (3,), a covariance (3, 3) or a full P (the error state)."""
    if s is None:
        return None
    a = np.asarray(s, float)
    if a.shape == (3,):
        return np.diag(a**2)
    if a.shape == (3, 3):
        return a
    if a.ndim == 2 and a.shape[0] >= 3 and a.shape[0] == a.shape[1]:
        return a[:3, :3]
    raise ValueError(f"fused_sigma entries must be (3,), (3, 3) or a square P, got {a.shape}")


def hold(poses: Sequence[Pose | None]) -> list[Pose | None]:
    """Each None replaced by the last pose before it (None until the first)."""
    out, last = [], None
    for p in poses:
        last = p if p is not None else last
        out.append(last)
    return out


def _errors(est: Sequence[Pose | None], truth: Sequence[Pose]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Position error norm (m), orientation error (deg) and a valid mask, per frame."""
    n = len(truth)
    pos = np.full(n, np.nan)
    ang = np.full(n, np.nan)
    for i, (e, t) in enumerate(zip(est, truth, strict=True)):
        if e is None or t is None:
            continue
        pos[i] = float(np.linalg.norm(e.t - t.t))
        ang[i] = math.degrees(rotation_angle(e.R.T @ t.R))
    return pos, ang, np.isfinite(pos)


def _stats(pos: np.ndarray, ang: np.ndarray, valid: np.ndarray, sel: np.ndarray) -> dict:
    """RMSE/max/coverage over the frames selected by ``sel`` (bool (N,))."""
    n_sel = int(sel.sum())
    m = sel & valid
    if not np.any(m):
        return {"n_frames": n_sel, "coverage": 0.0, "position_rmse_m": None, "position_max_m": None,
                "position_median_m": None, "orientation_rmse_deg": None}
    return {
        "n_frames": n_sel,
        "coverage": round(float(m.sum()) / max(n_sel, 1), 4),
        "position_rmse_m": float(np.sqrt(np.mean(pos[m] ** 2))),
        "position_max_m": float(np.max(pos[m])),
        "position_median_m": float(np.median(pos[m])),
        "orientation_rmse_deg": float(np.sqrt(np.mean(ang[m] ** 2))),
    }


def outage_windows(t_ns: Sequence[int], tags_in_view: np.ndarray) -> list[tuple[int, int, float]]:
    """Maximal runs of frames with no tag in view: (first index, last index + 1, duration s).

    The duration runs from the last frame with tags before the run to the first one after it
    (or the run's own ends at the start/end of the recording).
    """
    t = np.asarray(t_ns, dtype=np.int64)
    out, i, n = [], 0, len(t)
    while i < n:
        if tags_in_view[i]:
            i += 1
            continue
        j = i
        while j < n and not tags_in_view[j]:
            j += 1
        t0 = t[i - 1] if i > 0 else t[i]
        t1 = t[j] if j < n else t[j - 1]
        out.append((i, j, float(t1 - t0) * 1e-9))
        i = j
    return out


def evaluate(
    t_ns: Sequence[int],
    fused: Sequence[Pose | None],
    fused_sigma: Sequence | None,
    tag_only: Sequence[Pose | None],
    imu_only: Sequence[Pose | None],
    truth: Sequence[Pose],
    tags_in_view: Sequence[bool] | None = None,
    outage_min_s: float = OUTAGE_MIN_S,
    outage_max_s: float = OUTAGE_MAX_S,
    states: Sequence[str | None] | None = None,
) -> dict:
    """Compare three estimates of ``T_world_cam`` with the truth, frame by frame.

    Parameters
    ----------
    t_ns : sequence of int (N,)
        Frame times, ns.
    fused, tag_only, imu_only : sequences of Pose or None (N,)
        ``T_world_cam`` per frame; None where the estimator has none. ``tag_only`` is held
        through gaps here (a None repeats the last pose), as an operator would see it.
    fused_sigma : sequence (N,) of sigma (3,) / covariance (3, 3) / P (square), or None
        The fused position uncertainty, for the NEES.
    truth : sequence of Pose (N,)
    tags_in_view : sequence of bool (N,) or None
        Frames with a tag-based pose; default: ``tag_only[i] is not None`` before holding.
    states : sequence of str or None (N,), optional
        The filter's state at each frame (``fusion.filter.STATES``): adds the largest error while
        "tracking" and the frames in each state.

    Returns
    -------
    dict
        ``{"n_frames", "duration_s",
        "whole_run": {"fused"|"tag_only"|"imu_only": STATS},
        "tags_in_view": {...: STATS}, "no_tags_in_view": {...: STATS},
        "outages": {"min_s", "max_s", "windows": [{"start_s", "end_s", "duration_s",
        "fused_rmse_m", "fused_max_m", "tag_only_rmse_m", "imu_only_rmse_m", ...,
        "fused_at_reacquisition_m", "fused_max_1s_after_m"}],
        "fused"|"tag_only"|"imu_only": STATS over windows of min_s..max_s,
        "fused_to_tag_only_rmse": ratio},
        "nees_position": {"mean", "median", "n", "dof": 3, "beyond_3sigma_fraction"},
        "states": {"frames": {STATE: n}, "tracking_max_error_m"}}``, where STATS is
        ``{"n_frames", "coverage", "position_rmse_m", "position_max_m", "position_median_m",
        "orientation_rmse_deg"}`` (m, deg; no alignment: the tag map defines the world).
    """
    n = len(truth)
    for name, seq in (("t_ns", t_ns), ("fused", fused), ("tag_only", tag_only), ("imu_only", imu_only)):
        if len(seq) != n:
            raise ValueError(f"{name} has {len(seq)} entries, truth has {n}")
    if tags_in_view is None:
        in_view = np.array([p is not None for p in tag_only], bool)
    else:
        in_view = np.asarray(tags_in_view, bool)
    held = hold(tag_only)
    errs = {"fused": _errors(fused, truth), "tag_only": _errors(held, truth),
            "imu_only": _errors(imu_only, truth)}
    everything = np.ones(n, bool)

    def block(sel):
        return {k: _stats(*v, sel) for k, v in errs.items()}

    t = np.asarray(t_ns, dtype=np.int64)
    windows = outage_windows(t_ns, in_view)
    sel_out = np.zeros(n, bool)
    wins = []
    for i, j, dur in windows:
        w = {"start_s": float((t[i] - t[0]) * 1e-9), "end_s": float((t[j - 1] - t[0]) * 1e-9),
             "duration_s": round(dur, 3)}
        for k, (pos, _, valid) in errs.items():
            m = valid[i:j]
            w[f"{k}_rmse_m"] = float(np.sqrt(np.mean(pos[i:j][m] ** 2))) if np.any(m) else None
            w[f"{k}_max_m"] = float(np.max(pos[i:j][m])) if np.any(m) else None
        # Reacquisition: the fused error at the last frame without tags, and the largest error in
        # the second after tags return (no overshoot: the latter is not above the former).
        pos_f, _, valid_f = errs["fused"]
        after = (t >= t[j - 1]) & (t <= t[j - 1] + 1_000_000_000)
        after[: j] = False
        w["fused_at_reacquisition_m"] = float(pos_f[j - 1]) if valid_f[j - 1] else None
        w["fused_max_1s_after_m"] = float(np.max(pos_f[after & valid_f])) if np.any(after & valid_f) else None
        wins.append(w)
        if outage_min_s <= dur <= outage_max_s:
            sel_out[i:j] = True
    outages = {"min_s": outage_min_s, "max_s": outage_max_s, "windows": wins, **block(sel_out)}
    f_r, t_r = outages["fused"]["position_rmse_m"], outages["tag_only"]["position_rmse_m"]
    outages["fused_to_tag_only_rmse"] = (f_r / t_r) if f_r is not None and t_r else None

    nees = []
    states_out = None
    if states is not None:
        if len(states) != n:
            raise ValueError(f"states has {len(states)} entries, truth has {n}")
        pos_f, _, valid_f = errs["fused"]
        tracking = np.array([s == "tracking" for s in states]) & valid_f
        counts: dict[str, int] = {}
        for st in states:
            counts[str(st)] = counts.get(str(st), 0) + 1
        states_out = {"frames": counts,
                      "tracking_max_error_m": float(np.max(pos_f[tracking])) if np.any(tracking) else None}
    if fused_sigma is not None:
        if len(fused_sigma) != n:
            raise ValueError(f"fused_sigma has {len(fused_sigma)} entries, truth has {n}")
        for e, s, tr in zip(fused, fused_sigma, truth, strict=True):
            C = _position_cov(s)
            if e is None or C is None or tr is None:
                continue
            d = e.t - tr.t
            try:
                nees.append(float(d @ np.linalg.solve(C, d)))
            except np.linalg.LinAlgError:
                continue
    return {
        "n_frames": n,
        "duration_s": float((t[-1] - t[0]) * 1e-9) if n else 0.0,
        "whole_run": block(everything),
        "tags_in_view": block(in_view),
        "no_tags_in_view": block(~in_view),
        "outages": outages,
        "nees_position": {"mean": float(np.mean(nees)) if nees else None,
                          "median": float(np.median(nees)) if nees else None, "n": len(nees), "dof": 3,
                          # 3 sigma of a 3-dof Gaussian: the NEES exceeds 14.16 with probability 0.27 %
                          "beyond_3sigma_fraction": (float(np.mean(np.asarray(nees) > CHI2_3_3SIGMA))
                                                     if nees else None)},
        "states": states_out,
    }
