"""Frames of a recording with their tag detections (shared by the .rrd and CSV exporters)."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from drivers.recording import format as rf
from drivers.recording.reader import Recording
from fusion.detect import Detection, DetectorOptions, TagDetector


@dataclass(frozen=True)
class DetectedFrame:
    """One ``/camera/image`` message: sensor time, compressed bytes, decoded pixels, detections."""

    t_ns: int
    seq: int
    encoded: bytes
    image: np.ndarray
    detections: list[Detection]


def detected_frames(recording: Recording, options: DetectorOptions | None = None, *,
                    detect: bool = True) -> Iterator[DetectedFrame]:
    """Every frame in arrival order, with the pipeline's tag detector run on it (unless not ``detect``)."""
    import cv2

    det = TagDetector(options or DetectorOptions()) if detect else None
    for k, msg in enumerate(recording.messages([rf.TOPIC_IMAGE])):
        _, data = rf.decode_image(msg.data)
        image = rf.decode_pixels(data)
        gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        seq = msg.sequence if recording.use_sequence else k
        yield DetectedFrame(msg.log_time, seq, data, image, det.detect(gray))
