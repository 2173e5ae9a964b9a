"""The survey's results: the surveyed map with per-tag sigmas, the per-tag report (views, spread,
residuals, moves), and ``pose_errors``, which scores a surveyed map against a true one."""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence

import numpy as np
from scipy.special import chdtri

from calibration_store.schema import Tag, TagMap
from core.geometry import Pose, log_so3, rotation_angle
from fusion.survey_problem import _Problem

log = logging.getLogger(__name__)


def _results(frames, selected, solved, prior: TagMap, prior_by_id, anchors, refused, seen_count, views,
             sizes, default_size, opt):
    prob: _Problem = solved["problem"]
    cov_rest = solved["cov_rest"]
    z = solved["residual_px"]
    rep0 = {}
    tags_out: list[Tag] = []
    report_tags = []
    cov_out: dict[int, np.ndarray] = {}
    cams_p = solved["p_cam"]
    for tid in sorted(set(seen_count) | set(prior_by_id)):
        entry: dict = {"id": tid, "mapped": tid in prior_by_id, "anchor": tid in anchors,
                       "frames_seen": seen_count.get(tid, 0), "frames_adjusted": views.get(tid, 0)}
        k = solved["slot"].get(tid)
        if k is None or tid in refused:
            entry["status"] = "refused" if tid in refused else "not seen"
            if tid in refused:
                entry["reason"] = refused[tid]
            if tid in prior_by_id:
                tags_out.append(prior_by_id[tid])  # kept as mapped: the survey says nothing new of it
                entry["kept_mapped_pose"] = True
            report_tags.append(entry)
            continue
        R, p = solved["R_tag"][k], solved["p_tag"][k]
        sel = prob.obs_tag == k
        err = z[sel]
        entry["status"] = "anchor" if tid in anchors else "surveyed"
        entry["observations"] = int(sel.sum())
        entry["reprojection_rms_px"] = round(float(np.sqrt(np.mean(np.sum(err**2, axis=-1)))), 4)
        # viewing directions (tag frame) of the adjusted frames: their spread and the mean obliquity
        d = (cams_p[prob.obs_cam[sel]] - p) @ R
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        entry["viewing_spread_deg"] = round(max_pairwise_angle_deg(d), 2)
        off_normal = np.degrees(np.arccos(np.clip(d[:, 2], -1.0, 1.0)))
        entry["mean_view_off_normal_deg"] = round(float(np.mean(off_normal)), 2)
        if tid in anchors:
            C = np.zeros((6, 6))
        else:
            c = prob.tag_col[k]
            Cl = cov_rest[6 * c: 6 * c + 6, 6 * c: 6 * c + 6]
            A = np.zeros((6, 6))
            A[:3, :3] = R  # local (right) rotation -> world axes
            A[3:, 3:] = np.eye(3)
            C = A @ Cl @ A.T + np.diag([opt.sigma_floor_orientation_rad**2] * 3
                                       + [opt.sigma_floor_position_m**2] * 3)
        cov_out[tid] = C
        sig = np.sqrt(np.clip(np.diag(C), 0.0, None))
        size = sizes.get(tid, default_size)
        tags_out.append(Tag(tid, size, Pose(R, p), tuple(float(v) for v in sig[3:]),
                            tuple(float(v) for v in sig[:3])))
        # the whole 6 x 6 [rotation about world x, y, z (rad); position (m)], for a NEES of one's own
        entry["covariance"] = [[float(f"{v:.4g}") for v in row] for row in C]
        entry["sigma_position_m"] = [round(float(v), 6) for v in sig[3:]]
        entry["sigma_orientation_rad"] = [round(float(v), 7) for v in sig[:3]]
        if tid not in prior_by_id:
            entry["size_assumed_m"] = size
        else:
            T0 = prior_by_id[tid].T_world_tag
            dp = p - T0.t
            ang = rotation_angle(T0.R.T @ R)
            entry["moved_m"] = round(float(np.linalg.norm(dp)), 5)
            entry["moved_xyz_m"] = [round(float(v), 5) for v in dp]
            entry["turned_deg"] = round(math.degrees(ang), 3)
            sig_p = float(np.linalg.norm(sig[3:]))
            sig_r = float(np.linalg.norm(sig[:3]))
            entry["moved"] = bool(tid not in anchors and (
                (np.linalg.norm(dp) > opt.moved_position_m and np.linalg.norm(dp) > 3 * sig_p)
                or (ang > opt.moved_orientation_rad and ang > 3 * sig_r)))
        report_tags.append(entry)
    rep0.clear()
    tagmap = TagMap(family=prior.family, tags=tuple(sorted(tags_out, key=lambda t: t.id)))
    return report_tags, tagmap, cov_out


def max_pairwise_angle_deg(d: np.ndarray) -> float:
    """Largest angle between two of the unit vectors ``d`` (N, 3), deg (on at most 300 of them)."""
    if len(d) < 2:
        return 0.0
    if len(d) > 300:
        d = d[np.linspace(0, len(d) - 1, 300).round().astype(int)]
    c = np.clip(d @ d.T, -1.0, 1.0)
    return float(np.degrees(np.arccos(c.min())))


def pose_errors(surveyed: TagMap, truth: TagMap, covariance: dict[int, np.ndarray] | None = None,
                anchors: Sequence[int] = ()) -> dict:
    """Score ``surveyed`` against ``truth`` after the gauge: the rigid transform taking the true
    anchors onto the surveyed ones (the anchors' mapped poses); without anchors, the least-squares
    rigid fit over every common tag's position (Kabsch).

    Returns
    -------
    dict
        per tag: position error (m), angle error (deg), NEES (6 dof) when ``covariance`` has it;
        the RMS and the worst of each; and the two-sided 95 % chi-square bounds of a mean NEES.
    """
    s_by, t_by = surveyed.by_id(), truth.by_id()
    common = sorted(set(s_by) & set(t_by))
    if anchors:
        a = anchors[0]
        T_align = s_by[a].T_world_tag @ t_by[a].T_world_tag.inverse()
    else:
        P = np.array([t_by[i].T_world_tag.t for i in common])
        Q = np.array([s_by[i].T_world_tag.t for i in common])
        pc, qc = P.mean(0), Q.mean(0)
        U, _, Vt = np.linalg.svd((P - pc).T @ (Q - qc))
        D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
        R = Vt.T @ D @ U.T
        T_align = Pose(R, qc - R @ pc)
    rows = []
    for i in common:
        if i in anchors:
            continue
        Ts, Tt = s_by[i].T_world_tag, T_align @ t_by[i].T_world_tag
        dp = Ts.t - Tt.t
        dth = log_so3(Tt.R.T @ Ts.R)  # local; to world axes for the covariance's frame
        e = np.concatenate([Ts.R @ dth, dp])
        row = {"id": i, "position_error_m": float(np.linalg.norm(dp)),
               "angle_error_deg": float(np.degrees(np.linalg.norm(dth)))}
        C = None if covariance is None else covariance.get(i)
        if C is not None and np.all(np.isfinite(C)) and np.trace(C) > 0:
            row["nees"] = float(e @ np.linalg.solve(C, e))
        rows.append(row)
    pe = np.array([r["position_error_m"] for r in rows])
    ae = np.array([r["angle_error_deg"] for r in rows])
    nees = np.array([r["nees"] for r in rows if "nees" in r])
    out = {"tags": rows, "n": len(rows),
           "position_rms_m": float(np.sqrt(np.mean(pe**2))) if len(pe) else None,
           "position_max_m": float(pe.max()) if len(pe) else None,
           "angle_rms_deg": float(np.sqrt(np.mean(ae**2))) if len(ae) else None,
           "angle_max_deg": float(ae.max()) if len(ae) else None}
    if len(nees):
        k = len(nees)
        out["nees_mean"] = float(nees.mean())
        out["nees_mean_bounds_95"] = [float(chdtri(6 * k, 0.975) / k), float(chdtri(6 * k, 0.025) / k)]
        out["nees_per_tag_bound_99"] = float(chdtri(6, 0.01))
        out["nees_over_99"] = int(np.sum(nees > chdtri(6, 0.01)))
    return out
