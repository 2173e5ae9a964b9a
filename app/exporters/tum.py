"""TUM trajectory files (``t_seconds tx ty tz qx qy qz qw``, one pose a line) of a recording's poses."""

from __future__ import annotations

import logging
from pathlib import Path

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


def export_tum(recording: Recording, out: str | Path) -> dict:
    """``out`` gets ``/estimate/pose``; ``<stem>.ground_truth.tum`` next to it gets ``/ground_truth/pose``.

    Returns
    -------
    dict
        ``{"estimate": {"path", "poses"} or None, "ground_truth": ... or None}``; a topic
        missing from the recording is None (and its file is not written).
    """
    out = Path(out)
    result: dict = {"estimate": None, "ground_truth": None}
    if recording.count(rf.TOPIC_ESTIMATE):
        result["estimate"] = {"path": str(out), "poses": write_poses(recording, rf.TOPIC_ESTIMATE, out)}
    else:
        log.warning("%s has no %s (a simulated or offline recording): run `seapose replay --out-tum` for "
                    "the fused estimate", recording.path.name, rf.TOPIC_ESTIMATE)
    if recording.count(rf.TOPIC_GROUND_TRUTH):
        gt = out.with_name(out.stem + ".ground_truth.tum")
        result["ground_truth"] = {"path": str(gt),
                                  "poses": write_poses(recording, rf.TOPIC_GROUND_TRUTH, gt)}
    return result
