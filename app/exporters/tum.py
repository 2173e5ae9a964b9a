"""TUM trajectory files (``t_seconds tx ty tz qx qy qz qw``, one pose a line) of a recording's poses."""

from __future__ import annotations

import logging
from pathlib import Path

from core.geometry import Pose
from core.tum import tum_line
from drivers.recording import format as rf
from drivers.recording.reader import Recording

log = logging.getLogger(__name__)


def write_poses(recording: Recording, topic: str, out: str | Path) -> int:
    """Write every pose of ``topic`` (sorted by sensor time) to ``out``; returns the line count."""
    rows = []
    for msg in recording.messages([topic]):
        _, pose, _ = rf.decode_pose(msg.data, topic)
        rows.append((msg.log_time, pose))
    rows.sort(key=lambda r: r[0])
    with open(out, "w", encoding="ascii") as fh:
        for t_ns, pose in rows:
            fh.write(tum_line(t_ns, pose) + "\n")
    return len(rows)


TRACKS = ("fused", "tags", "imu")
_TRACK_TOPICS = {"fused": rf.TOPIC_ESTIMATE, "tags": rf.TOPIC_TAG_POSE}


def replayed_track(recording: Recording, track: str, options=None) -> list[tuple[int, Pose]]:
    """(t_ns, ``T_world_cam``) of ``track`` computed by running the pipeline over ``recording``: the
    causal fused pose at each frame, the tag-only pose of each frame with a fix, or the IMU alone
    dead-reckoned from the first fix (``imu``)."""
    from drivers.recording.replay import ReplayRig
    from fusion.pipeline import PipelineOptions, run_headless

    rig = ReplayRig(recording.path)
    try:
        res = run_headless(rig, options=options or PipelineOptions(dead_reckoning=True))
    finally:
        rig.close()
        rig.recording.close()
    pick = {"fused": lambda f: f.fused_T_world_cam, "imu": lambda f: f.imu_only_T_world_cam,
            "tags": lambda f: None if f.tag_pose is None else f.tag_pose.T_world_cam}[track]
    return [(f.t_ns, pick(f)) for f in res.frames if pick(f) is not None]


def export_tum(recording: Recording, out: str | Path, track: str = "fused", options=None) -> dict:
    """``out`` gets the ``track`` (``fused``: ``/estimate/pose``, ``tags``: ``/estimate/tag_pose``, as
    recorded live; computed by a replay of the recording when it has no such channel, and always for
    ``imu``, the IMU dead-reckoned alone from the first fix); ``<stem>.ground_truth.tum`` next to it
    gets ``/ground_truth/pose``.

    Returns
    -------
    dict
        ``{"estimate": {"path", "poses", "track", "source"} or None, "ground_truth": ... or None}``;
        ground truth missing from the recording is None (and its file is not written).
    """
    if track not in TRACKS:
        raise ValueError(f"track must be one of {', '.join(TRACKS)}, got {track!r}")
    out = Path(out)
    result: dict = {"estimate": None, "ground_truth": None}
    topic = _TRACK_TOPICS.get(track)
    if topic is not None and recording.count(topic):
        result["estimate"] = {"path": str(out), "poses": write_poses(recording, topic, out), "track": track,
                              "source": topic}
    else:
        log.info("%s: the %s track is not recorded; replaying the recording to compute it",
                 recording.path.name, track)
        rows = replayed_track(recording, track, options)
        with open(out, "w", encoding="ascii") as fh:
            for t_ns, pose in rows:
                fh.write(tum_line(t_ns, pose) + "\n")
        result["estimate"] = {"path": str(out), "poses": len(rows), "track": track, "source": "replay"}
    if recording.count(rf.TOPIC_GROUND_TRUTH):
        gt = out.with_name(out.stem + ".ground_truth.tum")
        result["ground_truth"] = {"path": str(gt),
                                  "poses": write_poses(recording, rf.TOPIC_GROUND_TRUTH, gt)}
    return result
