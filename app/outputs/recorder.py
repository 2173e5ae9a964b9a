"""The recorder output: every event, the fused estimate and the ground truth into an MCAP file.

The MCAP writer (``drivers.recording.writer.Recorder``) already queues to its own thread and
drops (counted) when its queue is full, so this output never blocks the pipeline unless the
recorder was made ``blocking`` for an offline run.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

from app.outputs.base import OutputContext
from core.geometry import Pose
from core.samples import Frame, ImuSample
from drivers.recording.writer import Recorder
from fusion.pipeline import FrameResult

log = logging.getLogger(__name__)


class RecorderOutput:
    """Feeds a ``Recorder``: ``/imu`` with ``/estimate/pose`` at each sample, ``/camera/image`` with
    the frame's ``/ground_truth/pose`` (simulated sources).

    Parameters
    ----------
    recorder : Recorder
        An open recording (the calibration and tag map are written when it is made).
    ground_truth : callable (t_ns) -> Pose or None, optional
        Also record the truth at each IMU sample (the simulator's ``ground_truth``).
    """

    name = "recorder"

    def __init__(self, recorder: Recorder, *, ground_truth: Callable[[int], Pose | None] | None = None):
        self.recorder = recorder
        self.ground_truth = ground_truth
        self.context: OutputContext | None = None

    def start(self, context: OutputContext) -> None:
        if self.context is not None and (context.calibration is not self.context.calibration
                                         or context.tagmap is not self.context.tagmap):
            log.warning("calibration or tag map changed during the recording %s: the file keeps the "
                        "ones in force when it started", self.recorder.path.name)
        self.context = context

    def on_imu(self, sample: ImuSample) -> None:
        rec = self.recorder
        rec.write_imu(sample)
        est = self.context.estimate() if self.context is not None else None
        if est is not None:
            rec.write_estimate(sample.t_ns, est.T_world_cam)
        if self.ground_truth is not None:
            gt = self.ground_truth(sample.t_ns)
            if gt is not None:
                rec.write_ground_truth(sample.t_ns, gt)

    def on_frame(self, frame: Frame, result: FrameResult) -> None:
        self.recorder.write_frame(frame, frame.encoded)
        if frame.T_world_cam_true is not None:
            self.recorder.write_ground_truth(frame.t_ns, frame.T_world_cam_true)

    @property
    def active(self) -> bool:
        return self.recorder.active

    def health(self) -> dict:
        st = self.recorder.status()
        return {"state": st["state"], "rate_hz": None, "counts": st["messages"],
                "dropped": st["dropped_total"], "errors": 1 if st["error"] else 0,
                "last_error": st["error"], "path": st["path"]}

    def close(self) -> dict:
        """Finish the file; returns the recorder's final ``status()``."""
        return self.recorder.close()
