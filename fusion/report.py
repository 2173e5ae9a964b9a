"""PNG plots of one evaluated run: trajectories (top, side), error with its 3-sigma band, innovations."""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from core.geometry import Pose  # noqa: E402
from fusion.evaluation import _position_cov, hold, outage_windows  # noqa: E402

log = logging.getLogger(__name__)

_STYLE = {"truth": ("k", "-", 1.6), "fused": ("tab:blue", "-", 1.1), "tag_only": ("tab:orange", ".", 0.0),
          "imu_only": ("tab:red", "--", 0.9)}


def _xyz(poses: Sequence[Pose | None]) -> np.ndarray:
    return np.array([p.t if p is not None else [np.nan] * 3 for p in poses], float).reshape(-1, 3)


def _shade_outages(ax, t_s: np.ndarray, in_view: np.ndarray, t_ns) -> None:
    for i, j, _ in outage_windows(t_ns, in_view):
        ax.axvspan(t_s[max(i - 1, 0)], t_s[min(j, len(t_s) - 1)], color="0.85", lw=0, zorder=0)


def write_report(
    out_dir: str | Path,
    *,
    t_ns: Sequence[int],
    fused: Sequence[Pose | None],
    fused_sigma: Sequence | None,
    tag_only: Sequence[Pose | None],
    imu_only: Sequence[Pose | None],
    truth: Sequence[Pose],
    tags_in_view: Sequence[bool] | None = None,
    innovations: Sequence[dict | None] | None = None,
) -> list[Path]:
    """Write ``trajectory_top.png``, ``trajectory_side.png``, ``error.png`` and ``innovations.png``.

    Parameters are those of ``fusion.evaluation.evaluate``; ``innovations`` holds one
    ``FrameUpdate.to_dict()`` (or None) per frame. Returns the paths written.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = t_ns[0] if len(t_ns) else 0
    t_s = (np.asarray(t_ns, dtype=np.int64) - t0) * 1e-9
    in_view = (np.array([p is not None for p in tag_only]) if tags_in_view is None
               else np.asarray(tags_in_view, bool))
    series = {"truth": _xyz(truth), "fused": _xyz(fused), "tag_only": _xyz(tag_only),
              "imu_only": _xyz(imu_only)}
    paths = []
    for name, (a, b), labels in (("trajectory_top.png", (0, 1), ("x (m)", "y (m)")),
                                 ("trajectory_side.png", (0, 2), ("x (m)", "z (m)"))):
        fig, ax = plt.subplots(figsize=(7, 5.5))
        for key, xyz in series.items():
            if np.all(np.isnan(xyz)):
                continue
            c, ls, lw = _STYLE[key]
            if ls == ".":
                ax.plot(xyz[:, a], xyz[:, b], ".", color=c, ms=2, label=key.replace("_", "-"))
            else:
                ax.plot(xyz[:, a], xyz[:, b], ls, color=c, lw=lw, label=key.replace("_", "-"))
        ax.set_xlabel(labels[0])
        ax.set_ylabel(labels[1])
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
        ax.set_title("camera trajectory, " + ("top view" if b == 1 else "side view"))
        fig.tight_layout()
        paths.append(out / name)
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)

    # Error over time with the fused 3-sigma band.
    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    truth_xyz = series["truth"]
    held = _xyz(hold(tag_only))
    err_f = np.linalg.norm(series["fused"] - truth_xyz, axis=1)
    err_t = np.linalg.norm(held - truth_xyz, axis=1)
    err_i = np.linalg.norm(series["imu_only"] - truth_xyz, axis=1)
    ax = axes[0]
    _shade_outages(ax, t_s, in_view, t_ns)
    ax.plot(t_s, err_t, color="tab:orange", lw=0.8, label="tag-only (held)")
    ax.plot(t_s, err_f, color="tab:blue", lw=1.0, label="fused")
    if not np.all(np.isnan(err_i)):
        ax.plot(t_s, err_i, color="tab:red", lw=0.8, ls="--", label="IMU-only")
    ax.set_ylabel("position error (m)")
    ax.set_yscale("log")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8, loc="upper left")
    ax.set_title("error vs ground truth (grey: no tag in view)")
    ax = axes[1]
    _shade_outages(ax, t_s, in_view, t_ns)
    d = series["fused"] - truth_xyz
    sig = np.full((len(t_s), 3), np.nan)
    if fused_sigma is not None:
        for i, s in enumerate(fused_sigma):
            C = _position_cov(s)
            if C is not None:
                sig[i] = np.sqrt(np.clip(np.diag(C), 0, None))
    for k, c in enumerate(("tab:red", "tab:green", "tab:blue")):
        ax.plot(t_s, d[:, k], color=c, lw=0.8, label="xyz"[k])
        ax.fill_between(t_s, -3 * sig[:, k], 3 * sig[:, k], color=c, alpha=0.12, lw=0)
    ax.set_ylabel("fused error (m), 3-sigma band")
    ax.set_xlabel("time (s)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=3, loc="upper left")
    fig.tight_layout()
    paths.append(out / "error.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    # Innovations.
    fig, axes = plt.subplots(2, 1, figsize=(9, 5), sharex=True)
    rms = np.full(len(t_s), np.nan)
    mah = np.full(len(t_s), np.nan)
    gate = np.full(len(t_s), np.nan)
    acc = np.zeros(len(t_s), bool)
    for i, u in enumerate(innovations or []):
        if not u:
            continue
        rms[i] = u.get("innovation_rms_px") if u.get("innovation_rms_px") is not None else np.nan
        mah[i] = u.get("mahalanobis") if u.get("mahalanobis") is not None else np.nan
        gate[i] = u.get("gate") if u.get("gate") is not None else np.nan
        acc[i] = bool(u.get("accepted"))
    axes[0].plot(t_s[acc], rms[acc], ".", ms=2, color="tab:blue", label="accepted")
    axes[0].plot(t_s[~acc], rms[~acc], "x", ms=3, color="tab:red", label="rejected")
    axes[0].set_ylabel("innovation RMS (px)")
    axes[0].grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    axes[1].plot(t_s, mah, ".", ms=2, color="tab:blue", label="Mahalanobis distance")
    axes[1].plot(t_s, gate, "-", lw=0.8, color="tab:red", label="gate")
    axes[1].set_ylabel("sqrt(NIS)")
    axes[1].set_xlabel("time (s)")
    axes[1].grid(alpha=0.3)
    axes[1].legend(fontsize=8)
    fig.tight_layout()
    paths.append(out / "innovations.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    log.info("report written to %s", out)
    return paths
