"""The TUM output: the causal fused ``T_world_cam`` of each frame, one TUM line a frame, written on
its own thread (``seapose record --out-tum``)."""

from __future__ import annotations

import logging
from pathlib import Path

from app.outputs.base import QueuedOutput
from core.tum import tum_line
from fusion.pipeline import FrameResult

log = logging.getLogger(__name__)


class TumOutput(QueuedOutput):
    """Writes ``path`` (opened here, so a path that cannot be written is an ``OSError`` for the caller,
    before any event); ``blocking`` (offline runs) loses no line, else a full queue drops lines."""

    name = "tum"

    def __init__(self, path: str | Path, *, blocking: bool = False, max_queue: int = 256):
        super().__init__(max_queue=max_queue, blocking=blocking)
        self.path = Path(path)
        self._fh = open(self.path, "w", encoding="ascii")  # noqa: SIM115 - closed in closed()
        self.lines = 0

    def on_imu(self, sample) -> None:
        """TUM lines are per frame: IMU samples are not queued."""

    def handle(self, kind: str, event, result: FrameResult | None) -> None:
        if result is not None and result.fused_T_world_cam is not None:
            self._fh.write(tum_line(result.t_ns, result.fused_T_world_cam) + "\n")
            self.lines += 1

    def closed(self) -> None:
        if self._fh is not None:
            self._fh.close()
