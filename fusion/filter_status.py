"""The pose filter's state machine (initializing / tracking / coasting / lost) and its status document.

DESIGN.md "Filter states" says what each state promises; ``FusedEstimate`` carries the state
with the pose, and ``status()`` is the JSON of ``/api/v1/status``'s filter block.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from fusion.filter_history import HistoryEntry
from fusion.filter_types import FusedEstimate
from fusion.state import P_SL, TH_SL

log = logging.getLogger(__name__)


class FilterStatusMixin:
    """The state naming, estimates and status of ``fusion.filter.PoseFilter``.

    Reads the filter's ``options``, ``_last_accept_t``, ``_converged``, ``_initialized``,
    ``_reinit_count``/``_reinit_reason``, ``_counts``, ``_monitor``, ``_yaw`` and ``_last_update``.
    """

    def _is_tracking(self, t: int) -> bool:
        if self._last_accept_t is None:
            return False
        return (t - self._last_accept_t) * 1e-9 <= self.options.tracking_timeout_s

    def _state_name(self, e: HistoryEntry) -> str:
        P = e.P
        sig = math.sqrt(max(P[0, 0], P[1, 1], P[2, 2], 0.0))  # the position block comes first
        if not e.x.is_finite() or sig > self.options.lost_sigma_m:
            return "lost"
        if self.options.tag_updates and self._is_tracking(e.t_ns):
            if P[0, 0] + P[1, 1] + P[2, 2] <= self.options.tracking_sigma_m ** 2:
                return "tracking"
            if not self._converged:
                return "initializing"
        return "coasting"

    def _seconds_since_tag(self, t: int) -> float | None:
        return None if self._last_accept_t is None else max(0.0, (t - self._last_accept_t) * 1e-9)

    def _entry_estimate(self, e: HistoryEntry) -> FusedEstimate:
        T_world_imu = e.x.T_world_imu
        d = np.clip(np.diag(e.P), 0.0, None)
        return FusedEstimate(
            t_ns=e.t_ns, T_world_imu=T_world_imu, T_world_cam=T_world_imu @ self._T_imu_cam,
            v_world=e.x.v_world.copy(), gyro_bias=e.x.gyro_bias.copy(), accel_bias=e.x.accel_bias.copy(),
            P=e.P.copy(), sigma_position_m=np.sqrt(d[P_SL]), sigma_attitude_rad=np.sqrt(d[TH_SL]),
            state=self._state_name(e), seconds_since_tag=self._seconds_since_tag(e.t_ns),
            reset_count=self._reinit_count + (1 if self._initialized else 0),
            accel_gain=e.x.accel_gain.copy(), gyro_gain=e.x.gyro_gain.copy(),
        )


    def status(self) -> dict:
        """State, counts, last innovation statistics and reinitialisations (JSON-ready)."""
        est = self.estimate()
        return {
            "state": "initializing" if est is None else est.state,
            "seconds_since_tag": None if est is None or est.seconds_since_tag is None
            else round(est.seconds_since_tag, 3),
            "initialized": self._initialized,
            "t_ns": None if est is None else int(est.t_ns),
            "consistency": self._monitor.status(),
            "map_misfit": self._misfit.status(),
            "counts": dict(self._counts),
            "consecutive_gate_failures": self._consecutive_fail,
            "reinit_count": self._reinit_count,
            "reinit_reason": self._reinit_reason,
            "last_update": None if self._last_update is None else self._last_update.to_dict(),
            "yaw_offset_rad": self._yaw.yaw_offset_rad if self._yaw.ready else None,
            "options": self.options.to_dict(),
        }

