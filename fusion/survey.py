"""Tag-field survey: a bundle adjustment of camera poses and tag poses over a recording's tag corners.

Input is plain data (``SurveyFrame``: a time, the detected tags' corners, and the BNO055's up
direction in the camera frame when the recording has an IMU), so this module knows nothing of
MCAP or drivers; ``app/commands/survey.py`` reads the recording.

Model. Each selected frame ``i`` has a camera pose ``T_world_cam_i``; each tag ``j`` a pose
``T_world_tag_j``. A corner ``c`` (tag frame, DESIGN.md order) of tag ``j`` seen in frame ``i``
projects to ``pi(T_world_cam_i^-1 T_world_tag_j c)`` through the OpenCV plumb_bob model; its
residual against the detected pixel is divided by the corner's sigma (a global pixel sigma,
estimated from the data, inflated with range and viewing angle as ``fusion.update_tags`` does).
Rotations are perturbed on the right (``R = R0 exp(w)``), positions additively in world.

Gauge. With anchors, the anchor tags are held at their mapped pose and every other tag is free
(mapped tags start from the map). Without anchors, every mapped tag gets a prior at its mapped
pose with a tape measure's sigma (3 cm, 2 deg): the world stays the hand-measured map's on
average, where one hand-measured tag held fixed would carry its own error to the whole map
(3 deg is 16 cm at 3 m).

Gravity. Where frames have the IMU's up direction, a prior ``R_world_cam^T R_grav_world^T e_z ~
up_cam`` ties every camera's tilt to one common vertical. ``R_grav_world`` (2 parameters: the
tilt of the map's world against gravity) is estimated too, so gravity stiffens the relative
tilts of the map (a floor against a wall, a long field) without fighting the anchors' gauge, and
the report says how far the anchors' world is from level.

Solver: Levenberg-Marquardt on the Huber cost (iteratively reweighted), each step solved through
the Schur complement on the tags (the cameras' 6 x 6 blocks eliminated), the sparse Jacobian by
finite differences with one perturbation per parameter slot (14 evaluations). scipy's sparse
``least_squares`` (trf/lsmr) was measured first and did not converge in time; see the README.
The 1-sigma of each tag comes from the Gauss-Newton covariance at the solution (the reduced tag
system inverted), scaled by the a posteriori variance factor and by the correlation of nearby
frames' residuals, plus a floor for what pixel statistics cannot see (``SurveyOptions``).

Here: initial poses, frame selection and the refusal rounds. The data types are in
``fusion.survey_types``, the problem in ``fusion.survey_problem``, the solver in
``fusion.survey_solve``, the map, report and ``pose_errors`` in ``fusion.survey_report``.

References
----------
Triggs, McLauchlan, Hartley, Fitzgibbon 2000, "Bundle adjustment - a modern synthesis"
(sec. 6.1 the Schur complement, sec. 9 gauge freedom); TagSLAM (Pfrommer & Daniilidis 2019).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Sequence

import numpy as np
from threadpoolctl import threadpool_limits

from calibration_store.schema import CameraCalibration, Tag, TagMap
from core.geometry import Pose
from fusion.survey_problem import _tag_in_cam
from fusion.survey_report import _results, pose_errors
from fusion.survey_solve import _adjust, _inconsistent
from fusion.survey_types import Progress, SurveyError, SurveyFrame, SurveyOptions, SurveyResult
from fusion.tag_pose import estimate_camera_pose

log = logging.getLogger(__name__)

# the survey's public names, wherever they are written
__all__ = ["Progress", "SurveyError", "SurveyFrame", "SurveyOptions", "SurveyResult", "check_anchors",
           "pose_errors", "survey"]


def survey(frames: Sequence[SurveyFrame], prior: TagMap, camera: CameraCalibration, *,
           anchors: Sequence[int] | None = None, options: SurveyOptions | None = None,
           progress: Progress | None = None) -> SurveyResult:
    """Survey the tag field seen in ``frames``.

    Parameters
    ----------
    frames : sequence of SurveyFrame
        In time order.
    prior : TagMap
        The map in force (the recording's ``/tagmap``): anchors keep its poses, the other mapped
        tags start from them.
    camera : CameraCalibration
        Intrinsics of the frames.
    anchors : sequence of int or None
        Ids of mapped tags held fixed (the gauge). None or empty: the mapped poses are a soft
        prior (see the module docstring).
    progress : callable or None
        ``progress(stage, done, total)`` while it works.

    Raises
    ------
    SurveyError
        An anchor is not in the map or never seen, or no mapped tag is seen at all.
    """
    # One BLAS thread: the reduced systems are small, and on a loaded machine OpenBLAS's threads
    # made a 128 x 128 solve 50 times slower (34-90 ms against 0.7 ms, measured).
    with threadpool_limits(1):
        return _survey(frames, prior, camera, anchors, options or SurveyOptions(), progress)


def _survey(frames, prior: TagMap, camera: CameraCalibration, anchors, opt: SurveyOptions,
            progress) -> SurveyResult:
    wall0 = time.perf_counter()
    prior_by_id = prior.by_id()
    anchors = check_anchors(prior, anchors)
    seen_count: dict[int, int] = {}
    for f in frames:
        for tid in f.tags:
            seen_count[tid] = seen_count.get(tid, 0) + 1
    for a in anchors:
        if a not in seen_count:
            raise SurveyError(f"anchor tag {a} is never seen in the recording: it cannot fix the map")
    if not any(t in prior_by_id for t in seen_count):
        raise SurveyError("no tag of the recording's tag map is seen: nothing ties the survey to the world")
    default_size = float(np.median([t.size for t in prior.tags]))
    refused: dict[int, str] = {}

    # 1. initial poses: cameras by PnP on the tags known so far, new tags from the frame that
    #    first connects them (their first observation next to known tags).
    known: dict[int, Pose] = {t.id: t.T_world_tag for t in prior.tags}
    sizes = {t.id: t.size for t in prior.tags}
    cam0: list[Pose | None] = [None] * len(frames)
    failed: set[int] = set()
    changed = True
    while changed:  # a pass per ring of tags away from the map
        changed = False
        for i, f in enumerate(frames):
            if i in failed or all(t in known for t in f.tags):
                continue
            usable = [t for t in f.tags if t in known]
            if not usable:
                continue
            if cam0[i] is None:
                cam0[i] = _camera_from_tags(f, usable, known, sizes, camera)
                if cam0[i] is None:
                    failed.add(i)
                    continue
            for tid, px in f.tags.items():
                if tid in known:
                    continue
                T_cam_tag = _tag_in_cam(px, sizes.get(tid, default_size), camera)
                if T_cam_tag is None:
                    continue
                known[tid] = cam0[i] @ T_cam_tag
                sizes.setdefault(tid, default_size)
                changed = True
    for tid in seen_count:
        if tid not in known:
            refused[tid] = "never seen together with a tag tied to the map"

    # 2. frame selection: frames with 2+ initialised tags, evenly spread, topped up for rare tags;
    #    their cameras start from a PnP on the initial map
    eligible = [i for i, f in enumerate(frames) if i not in failed
                and sum(t in known for t in f.tags) >= opt.min_tags_per_frame]
    selected = []
    for n, i in enumerate(_select_frames(frames, eligible, opt)):
        if cam0[i] is None:
            cam0[i] = _camera_from_tags(frames[i], [t for t in frames[i].tags if t in known], known,
                                        sizes, camera)
        if cam0[i] is not None:
            selected.append(i)
        if progress and n % 20 == 0:
            progress("initialise cameras", n, len(eligible))
    views: dict[int, int] = {}
    for i in selected:
        for tid in frames[i].tags:
            if tid in known:
                views[tid] = views.get(tid, 0) + 1
    for tid in sorted(known):
        if tid in seen_count and views.get(tid, 0) < opt.min_views and tid not in anchors:
            refused.setdefault(tid, f"too few views: {views.get(tid, 0)} frames with another tag "
                                    f"(needs {opt.min_views})")
    if not selected:
        raise SurveyError(f"no frame shows {opt.min_tags_per_frame} or more tags: nothing to adjust")

    # 3. adjust; refuse the tags whose residuals stay inconsistent, and adjust again without them
    solved = None
    before = None
    for _round in range(4):
        in_ba = sorted(t for t in known if t in views and t not in refused)
        if not any(t in prior_by_id for t in in_ba):
            raise SurveyError("every mapped tag seen was refused: nothing ties the survey to the world")
        solved = _adjust(frames, selected, cam0, known, sizes, in_ba, prior_by_id, anchors, camera, opt,
                         progress)
        if before is None:
            before = solved["before"]
        worst = _inconsistent(solved, opt)
        worst = [t for t in worst if t not in anchors]
        if not worst:
            break
        for tid, rms in worst:
            refused[tid] = (f"inconsistent: its corner residuals are {rms:.1f} x the median tag's "
                            f"(limit {opt.inconsistent_rms_sigmas:g}); moved during the recording?")
        log.info("survey: refusing tag(s) %s as inconsistent, adjusting again", [t for t, _ in worst])
    report_tags, tagmap, cov = _results(frames, selected, solved, prior, prior_by_id, anchors, refused,
                                        seen_count, views, sizes, default_size, opt)
    report = {
        "anchors": anchors,
        "gauge": ("anchors held at their mapped pose" if anchors else
                  f"soft prior on every mapped tag ({opt.prior_sigma_position_m * 100:g} cm, "
                  f"{math.degrees(opt.prior_sigma_orientation_rad):g} deg): no anchor given"),
        "frames_total": len(frames),
        "frames_with_tags": sum(1 for f in frames if f.tags),
        "frames_adjusted": len(selected),
        "imu_gravity_frames": int(len(solved["problem"].grav_frames)),
        "sigma_px": solved["sigma_px"],
        "variance_factor": solved["variance_factor"],
        "frame_correlation": solved["frame_correlation"],
        "covariance_inflation": solved["covariance_inflation"],
        "reprojection_rms_px_before": before,
        "reprojection_rms_px_after": solved["rms_after"],
        "world_tilt_from_gravity_deg": solved["tilt_deg"],
        "solver": solved["solver"],
        "wall_s": round(time.perf_counter() - wall0, 3),
        "tags": report_tags,
        "refused": [{"id": t, "reason": r} for t, r in sorted(refused.items())],
        "moved": [{"id": t["id"], "moved_m": t["moved_m"], "turned_deg": t["turned_deg"]}
                  for t in report_tags if t.get("moved")],
    }
    return SurveyResult(tagmap=tagmap, report=report, covariance=cov)


def check_anchors(prior: TagMap, anchors: Sequence[int] | None) -> list[int]:
    """The sorted, distinct anchor ids; SurveyError naming one that is not in ``prior``."""
    ids = sorted({int(a) for a in (anchors or ())})
    mapped = prior.by_id()
    for a in ids:
        if a not in mapped:
            raise SurveyError(f"anchor tag {a} is not in the recording's tag map "
                              f"(mapped ids: {sorted(mapped) or 'none'})")
    return ids


def _camera_from_tags(f: SurveyFrame, usable: list[int], known: dict[int, Pose], sizes: dict[int, float],
                      camera: CameraCalibration) -> Pose | None:
    from fusion.detect import Detection

    tm = TagMap(tags=tuple(Tag(t, sizes[t], known[t]) for t in usable))
    dets = [Detection(t, np.asarray(f.tags[t], float), np.mean(f.tags[t], axis=0), 0, 100.0) for t in usable]
    res = estimate_camera_pose(dets, tm, camera)
    return None if res is None else res.T_world_cam


def _select_frames(frames: Sequence[SurveyFrame], eligible: list[int], opt: SurveyOptions) -> list[int]:
    """At most ``max_frames`` of ``eligible``, evenly spread, plus frames for tags left with few views."""
    if len(eligible) <= opt.max_frames:
        return eligible
    pick = set(np.asarray(eligible)[np.linspace(0, len(eligible) - 1, opt.max_frames).round().astype(int)]
               .tolist())
    views: dict[int, int] = {}
    for i in pick:
        for t in frames[i].tags:
            views[t] = views.get(t, 0) + 1
    by_tag: dict[int, list[int]] = {}
    for i in eligible:
        for t in frames[i].tags:
            by_tag.setdefault(t, []).append(i)
    want = 3 * opt.min_views
    for t, idx in by_tag.items():
        if views.get(t, 0) < want:
            extra = np.asarray(idx)[np.linspace(0, len(idx) - 1, min(want, len(idx))).round().astype(int)]
            pick.update(extra.tolist())
    return sorted(pick)
