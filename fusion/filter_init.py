"""(Re)initialisation of the pose filter from a tag pose: the initial covariance and gravity alignment.

The first good tag pose (several tags, or one unambiguous tag) starts the state; a diverged or
lost state starts again from one (``_good_fix`` says which poses are good enough). Biases
learnt before are kept unless the old state had run away.
"""

from __future__ import annotations

import bisect
import logging
import math

import numpy as np

from core.geometry import skew
from fusion.ekf import chi2_gate, ekf_update
from fusion.filter_history import HistoryEntry
from fusion.filter_types import FrameUpdate
from fusion.propagate import readings_at
from fusion.state import (
    BA_SL,
    BG_SL,
    DIM,
    KA_SL,
    KG_SL,
    P_SL,
    TH_SL,
    V_SL,
    NominalState,
    inject,
    reset_covariance,
)

log = logging.getLogger(__name__)


class InitialisationMixin:
    """The (re)initialisation of ``fusion.filter.PoseFilter``.

    Sets the filter's ``_hist``/``_times`` (through ``ImuHistoryMixin``), ``_initialized``,
    ``_converged``, the gate-failure counters, ``_last_accept_t`` and the reinit figures.
    """

    def _initialize(self, t: int, tag_pose, t_cam_ns: int, latency: float, reinit: bool,
                    why: str = "") -> FrameUpdate:
        o = self.options
        prefix = "reinit_failed" if reinit else "not_initialized"
        if tag_pose is None:
            return FrameUpdate(t_cam_ns, False, f"{prefix}: no tag pose", latency_s=latency)
        if not self._resolved(tag_pose, o.init_max_ambiguity):
            return FrameUpdate(t_cam_ns, False, f"{prefix}: ambiguous single tag", n_tags=1,
                               latency_s=latency)
        widen = self._fix_widening(tag_pose)
        if widen is None:
            return FrameUpdate(t_cam_ns, False, f"{prefix}: reprojection {tag_pose.reproj_rms_px:.1f} px",
                               n_tags=tag_pose.n_tags, latency_s=latency)
        k = bisect.bisect_right(self._times, t) - 1
        if k < 0 and self._hist:
            return FrameUpdate(t_cam_ns, False, f"{prefix}: frame older than the IMU history",
                               latency_s=latency)
        T_world_imu = tag_pose.T_world_cam @ self._T_imu_cam.inverse()
        old = self._hist[k].x if (reinit and k >= 0) else None
        # keep what was learnt of the biases, unless the old state had run away
        sane = (old is not None and old.is_finite() and np.all(np.abs(old.gyro_bias) < 0.1)
                and np.all(np.abs(old.accel_bias) < 1.0))
        sane = sane and bool(np.all(np.abs(old.accel_gain) < 0.1) and np.all(np.abs(old.gyro_gain) < 0.1))
        gb = old.gyro_bias if sane else None
        ab = old.accel_bias if sane else None
        ka = old.accel_gain if sane else None
        kg = old.gyro_gain if sane else None
        x = NominalState.from_pose(T_world_imu, gyro_bias=gb, accel_bias=ab, accel_gain=ka, gyro_gain=kg)
        P = self._initial_covariance(x, tag_pose, widen)
        # a fix whose tags miss each other carries the map error it implies (``fix_map_cov``): the
        # window may have no verdict yet, and a clustered fix 13 cm off leaves only about 1 px
        C_map = self._misfit.fix_map_cov(tag_pose, self._monitor.scale)
        if C_map is not None:
            P[P_SL, P_SL] += C_map
        if o.init_gravity_align:
            x, P = self._gravity_align(x, P, k)
        # Drop everything up to the new entry: its states (if any) belong to the old estimate.
        if k >= 0:
            accel, gyro = readings_at(self._hist[k], self._next(k), t)
            keep_from = k + 1
        else:
            accel = self._hist[0].accel if self._hist else np.array([0.0, 0.0, o.noise.gravity])
            gyro = self._hist[0].gyro if self._hist else np.zeros(3)
            keep_from = 0
        e = HistoryEntry(t, accel, gyro, x, P, imu=not self._hist or self._hist[-1].t_ns == t)
        self._hist = [e] + [h for h in self._hist[keep_from:] if h.t_ns > t]
        for h in self._hist[1:]:
            h.frame, h.q_att = None, None
        self._times = [h.t_ns for h in self._hist]
        self._repropagate(0)
        self._initialized = True
        self._converged = False
        self._init_tags = tag_pose.n_tags
        self._consecutive_fail = 0
        self._first_fail_t = None
        self._last_accept_t = t
        self._counts["accepted"] += 1
        if widen > 1.0:
            log.warning("%s from %d tags that fit no one pose (%.1f px RMS): the tag map looks off by "
                        "centimetres, its covariance widened %.0f x; survey the tag field (seapose survey)",
                        "reinitialised" if reinit else "initialised", tag_pose.n_tags, tag_pose.reproj_rms_px,
                        widen)
        if reinit:
            self._reinit_count += 1
            self._reinit_reason = why
            log.warning("filter reinitialised from a %d-tag pose: %s", tag_pose.n_tags, why)
        else:
            log.info("filter initialised from a %d-tag pose", tag_pose.n_tags)
        return FrameUpdate(t_cam_ns, True, "reinitialized" if reinit else "initialized", tag_pose.n_tags,
                           4 * tag_pose.n_tags, float(tag_pose.reproj_rms_px), float("nan"), float("nan"),
                           True, 0, latency, self._entry_estimate(e))

    def _fix_widening(self, tag_pose) -> float | None:
        """How many times a fix's 1-sigma is widened to initialise from it, or None: refused.

        A fix whose corners fit its pose within ``init_max_reproj_px`` is taken as it is (1). Up to
        ``inconsistent_fix_max_reproj_px``, a fix of at least ``inconsistent_fix_min_tags`` tags is
        taken widened: each of its tags fits, no one pose fits them all, which is a map off by
        centimetres (a tape-measured one), not a false tag (the tag pose drops a tag the others
        disagree with). Refusing it left a lost filter metres off for seconds on the simulated
        ``survey`` map (tags off by up to 5 cm and 3 deg) while that fix was 6 cm from the truth.
        Widened by its misfit over the pixel sigma its covariance assumes, twice: a map error
        moves a tag's four corners together, so four corners weigh as one.
        """
        o = self.options
        if tag_pose is None:
            return None
        rms = float(tag_pose.reproj_rms_px)
        if rms <= o.init_max_reproj_px:
            return 1.0
        if tag_pose.n_tags >= o.inconsistent_fix_min_tags and rms <= o.inconsistent_fix_max_reproj_px:
            return max(1.0, 2.0 * rms / max(o.pixel_sigma_px, 1.0))
        return None

    def _initial_covariance(self, x: NominalState, tag_pose, widen: float = 1.0) -> np.ndarray:
        o = self.options
        P = np.zeros((DIM, DIM))
        R_ic = self._T_imu_cam.R
        C = np.asarray(tag_pose.cov_cam, float) * (widen * max(o.pixel_sigma_px, 1.0)) ** 2
        C_th = R_ic @ C[:3, :3] @ R_ic.T  # dtheta_imu = R_imu_cam dtheta_cam
        Jt = x.R_world_imu @ skew(self._T_imu_cam.t)
        C_p = C[3:, 3:] + Jt @ C_th @ Jt.T
        P[TH_SL, TH_SL] = C_th + np.eye(3) * math.radians(0.3) ** 2
        P[P_SL, P_SL] = C_p + np.eye(3) * 0.005**2
        P[V_SL, V_SL] = np.eye(3) * o.init_sigma_velocity**2
        P[BG_SL, BG_SL] = np.eye(3) * o.noise.gyro_bias_prior**2
        P[BA_SL, BA_SL] = np.eye(3) * o.noise.accel_bias_prior**2
        P[KA_SL, KA_SL] = np.eye(9) * o.noise.accel_gain_prior**2
        P[KG_SL, KG_SL] = np.eye(9) * o.noise.gyro_gain_prior**2
        return 0.5 * (P + P.T)

    def _gravity_align(self, x: NominalState, P: np.ndarray, k: int) -> tuple[NominalState, np.ndarray]:
        """If the last 0.2 s of IMU samples are still, update attitude and accel bias with their mean."""
        if k < 0:
            return x, P
        t_end = self._hist[k].t_ns
        lo = bisect.bisect_left(self._times, t_end - 200_000_000)
        win = self._hist[lo:k + 1]
        if len(win) < 5:
            return x, P
        A = np.array([h.accel for h in win])
        W = np.array([h.gyro for h in win])
        g = self.options.noise.gravity
        if abs(np.linalg.norm(A.mean(axis=0)) - g) > 0.2 or np.max(np.linalg.norm(W, axis=1)) > 0.05 \
                or np.max(np.std(A, axis=0)) > 0.1:
            return x, P
        z = A.mean(axis=0)
        g_imu = x.R_world_imu.T @ np.array([0.0, 0.0, g])
        # The reading is (I + K)^-1 f + b, to first order f - K f + b.
        H = np.zeros((3, DIM))
        H[:, TH_SL] = skew(g_imu)
        H[:, BA_SL] = np.eye(3)
        H[:, KA_SL] = -np.kron(np.eye(3), g_imu[None, :])
        # Residual motion of a hand-held or floating rig: 0.05 m/s^2 per axis.
        R = np.eye(3) * (0.05**2 + self.options.noise.accel_noise_density**2 * 100.0 / len(win))
        try:
            res = ekf_update(np.zeros(DIM), P, H, z - (g_imu - x.accel_gain @ g_imu + x.accel_bias), R)
        except np.linalg.LinAlgError:
            return x, P
        return inject(x, res.x), reset_covariance(res.P, res.x[TH_SL])

    def _outvoted(self, tag_pose, e: HistoryEntry) -> bool:
        """True when a state not yet ``tracking`` is contradicted by a fix of more tags than it
        began from: their positions disagree beyond the gate of both covariances together.

        An update cannot mend a state that far off (it is linearised there): on an unseen
        ``turbid_wall`` seed a lone far tag's pose started the filter 94 cm off, its own frames
        then shrank the covariance to 6 cm while the error stayed 70-80 cm, the first three-tag
        frame's update moved it a third of the way, and the filter read ``tracking`` 46 cm off with
        a 3 cm sigma. The fix with more tags is the one to start again from."""
        o = self.options
        if self._converged or tag_pose is None or tag_pose.n_tags < 2 or tag_pose.n_tags <= self._init_tags:
            return False
        widen = self._fix_widening(tag_pose)
        if widen is None or not e.x.is_finite():
            return False
        gate = chi2_gate(3, o.gate_probability)
        m2 = self._fix_m2(tag_pose, e, widen)
        if m2 is None or m2 <= gate:
            return False
        # the map error the fix carries only lowers the distance: paid for when it could matter
        C_map = self._misfit.fix_map_cov(tag_pose, self._monitor.scale)
        if C_map is not None:
            m2 = self._fix_m2(tag_pose, e, widen, C_map)
        return m2 is not None and m2 > gate

    def _fix_m2(self, tag_pose, e: HistoryEntry, widen: float = 1.0, C_more: np.ndarray | None = None
                ) -> float | None:
        """The squared Mahalanobis distance of a fix's camera position from the state's at ``e``,
        under both covariances (the fix's at ``widen`` x its pixel sigma, plus ``C_more``); None
        when singular."""
        d = tag_pose.T_world_cam.t - (e.x.p_world_imu + e.x.R_world_imu @ self._T_imu_cam.t)
        s = widen * max(self.options.pixel_sigma_px, 1.0)
        C = e.P[P_SL, P_SL] + np.asarray(tag_pose.cov_cam, float)[3:, 3:] * s**2
        if C_more is not None:
            C = C + C_more
        try:
            return float(d @ np.linalg.solve(C, d))
        except np.linalg.LinAlgError:
            return None

    def _resolved(self, tag_pose, max_ambiguity: float) -> bool:
        """Several tags, or one whose IPPE choice the pixel noise settles (``TagPoseResult.resolved``)."""
        o = self.options
        return tag_pose.resolved(max_ambiguity, o.pixel_sigma_px * self._monitor.scale,
                                 o.single_tag_alt_probability)

    def _good_fix(self, tag_pose, e: HistoryEntry | None) -> bool:
        """A tag pose good enough to reinitialise from: several tags, or one unambiguous tag that
        agrees with the prediction at ``e`` (a state lost to its covariance agrees with anything;
        without ``e``, a state that diverged, a single tag is never enough)."""
        o = self.options
        widen = self._fix_widening(tag_pose)
        if widen is None:
            return False
        if tag_pose.n_tags > 1:
            return True
        if not self._resolved(tag_pose, o.reinit_max_ambiguity) or e is None or not e.x.is_finite():
            return False
        m2 = self._fix_m2(tag_pose, e)
        return m2 is not None and m2 <= chi2_gate(3, o.gate_probability)

