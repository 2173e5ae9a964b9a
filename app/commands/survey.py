"""`seapose survey FILE.mcap --out TAGMAP.json [--anchor ID ...] [--report DIR]`: the tag map from a sweep.

Reads the recording through the replay reader, detects the tags of evenly spaced frames with the
pipeline's detector searching the whole frame (no tracking: every tag in every frame), pairs each
frame with the BNO055's gravity vector nearest its exposure, and hands the corners to
``fusion.survey``. Writes the surveyed map (DESIGN.md's tag map with per-tag sigmas), and with
``--report`` a JSON and a text report and two plots. Prints one JSON summary last on stdout.
"""

from __future__ import annotations

import json
import logging
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

HELP = "survey the tag field from a recording: a bundle adjustment of every tag seen, written as a tag map"

_IMU_MATCH_NS = 25_000_000  # an IMU sample further than this from a frame's exposure is not its tilt
_G_RANGE = (8.0, 11.5)  # m/s^2: a gravity vector outside this is not one (chip not yet fused)


def add_arguments(p) -> None:
    p.add_argument("file", metavar="FILE.mcap")
    p.add_argument("--out", required=True, metavar="TAGMAP.json", help="the surveyed tag map")
    p.add_argument("--anchor", type=int, action="append", default=[], metavar="ID",
                   help="a mapped tag held at its mapped pose (repeat for several); default: none, the "
                        "mapped poses are then a soft prior (3 cm, 2 deg) so the survey keeps the map's "
                        "world on average")
    p.add_argument("--report", metavar="DIR", help="write survey_report.json / .txt and plots there")
    p.add_argument("--max-frames", type=int, default=None,
                   help="frames detected and adjusted (default 450, evenly spread)")
    p.add_argument("--no-imu", action="store_true", help="ignore the recording's gravity vectors")
    p.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")


def run(args) -> int:
    from core.files import atomic_write_bytes
    from drivers.recording.format import RecordingError
    from drivers.recording.reader import Recording
    from fusion.survey import SurveyError, SurveyOptions, check_anchors, survey

    out = Path(args.out)
    if out.exists() and not args.force:
        print(f"seapose survey: {out} exists (use --force to overwrite)", file=sys.stderr)
        return 2
    if args.max_frames is not None and args.max_frames < 2:
        print("seapose survey: --max-frames must be >= 2", file=sys.stderr)
        return 2
    try:
        rec = Recording(args.file)
    except (RecordingError, ValueError) as exc:
        print(f"seapose survey: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"seapose survey: cannot read {args.file}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    try:
        check_anchors(rec.tagmap, args.anchor)  # before the long part
    except SurveyError as exc:
        rec.close()
        print(f"seapose survey: {exc}", file=sys.stderr)
        return 1
    options = SurveyOptions() if args.max_frames is None else SurveyOptions(max_frames=args.max_frames)
    wall0, cpu0 = time.perf_counter(), time.process_time()
    bar = _Bar(disabled=args.no_progress)
    try:
        frames, n_imu = read_frames(rec, max_frames=options.max_frames, use_imu=not args.no_imu,
                                    progress=bar.update)
    finally:
        rec.close()
    read_s = time.perf_counter() - wall0
    try:
        result = survey(frames, rec.tagmap, rec.calibration.camera, anchors=args.anchor, options=options,
                        progress=bar.update)
    except SurveyError as exc:
        bar.close()
        print(f"seapose survey: {exc}", file=sys.stderr)
        return 1
    bar.close()
    report = result.report
    report["recording"] = str(args.file)
    report["imu_samples"] = n_imu
    report["warnings"] = list(rec.warnings)
    report["read_and_detect_s"] = round(read_s, 3)
    data = (json.dumps(result.tagmap.to_dict(), indent=1) + "\n").encode()
    try:
        atomic_write_bytes(out, data)
        if args.report:
            write_report(Path(args.report), result, rec.tagmap)
    except OSError as exc:
        print(f"seapose survey: cannot write: {exc}", file=sys.stderr)
        return 1
    summary = {
        "out": str(out),
        "tags_surveyed": sum(1 for t in report["tags"] if t["status"] == "surveyed"),
        "anchors": report["anchors"],
        "refused": report["refused"],
        "moved": report["moved"],
        "reprojection_rms_px_before": round(report["reprojection_rms_px_before"], 4),
        "reprojection_rms_px_after": round(report["reprojection_rms_px_after"], 4),
        "frames_adjusted": report["frames_adjusted"],
        "wall_s": round(time.perf_counter() - wall0, 3),
        "cpu_s": round(time.process_time() - cpu0, 3),
        "read_and_detect_s": report["read_and_detect_s"],
        "solve_s": report["wall_s"],
    }
    print(json.dumps(summary))
    return 0


def read_frames(recording, *, max_frames: int = 450, use_imu: bool = True, progress=None):
    """The tags (whole-frame search, full resolution) and up vector of evenly spaced frames of a
    ``drivers.replay.Recording``: every ``ceil(frames / max_frames)``-th frame, as the adjustment
    uses at most ``max_frames`` frames (the others are not even decompressed).

    Returns
    -------
    frames : list of fusion.survey.SurveyFrame
    n_imu : int
        IMU samples with a usable gravity vector.
    """
    import cv2

    from drivers.recording import format as rf
    from fusion.detect import TagDetector
    from fusion.pipeline import PipelineOptions
    from fusion.survey import SurveyFrame

    # The pipeline's detector at full resolution and without its segmentation blur: offline,
    # accuracy comes first. On the survey scenario decimate 3 found 56 % of the floor-tag sightings
    # that full resolution finds, with corner errors p99 1.0 px against 0.24 px (README).
    detector = TagDetector(replace(PipelineOptions().detector, quad_decimate=1.0, quad_sigma=0.0))
    cal = recording.calibration
    R_cam_imu = cal.extrinsics.T_imu_cam.R.T
    offset_ns = int(round(cal.extrinsics.time_offset_s * 1e9))  # t_imu = t_cam + offset
    n_total = recording.count(rf.TOPIC_IMAGE)
    stride = max(1, -(-n_total // max(1, max_frames)))
    imu_t, imu_up = [], []
    raw = []
    n_seen = bad = 0
    topics = [rf.TOPIC_IMU, rf.TOPIC_IMAGE] if use_imu else [rf.TOPIC_IMAGE]
    for msg in recording.messages(topics):
        try:
            if msg.topic == rf.TOPIC_IMAGE:
                n_seen += 1
                if (n_seen - 1) % stride:
                    continue
                image = rf.decode_pixels(rf.decode_image(msg.data)[1])
                gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
                raw.append((msg.log_time, {d.id: d.corners_px for d in detector.detect(gray)}))
                if progress is not None and (len(raw) % 10 == 0 or n_seen == n_total):
                    progress("detect tags", n_seen, n_total)
            else:
                g = np.asarray(rf.decode_imu(msg.data).gravity, float)
                n = float(np.linalg.norm(g))
                if _G_RANGE[0] <= n <= _G_RANGE[1]:
                    imu_t.append(msg.log_time)
                    imu_up.append(g / n)
        except rf.RecordingError as exc:
            bad += 1
            if bad <= 5:
                log.warning("survey: skipping a bad message at %d ns: %s", msg.log_time, exc)
    order = np.argsort(np.asarray(imu_t, dtype=np.int64), kind="stable")
    t = np.asarray(imu_t, dtype=np.int64)[order]
    up = np.asarray(imu_up).reshape(-1, 3)[order]
    raw.sort(key=lambda r: r[0])
    frames = []
    for t_ns, tags in raw:
        up_cam = None
        if len(t):
            ti = t_ns + offset_ns
            k = int(np.clip(np.searchsorted(t, ti), 0, len(t) - 1))
            if k > 0 and abs(t[k - 1] - ti) < abs(t[k] - ti):
                k -= 1
            if abs(int(t[k]) - ti) <= _IMU_MATCH_NS:
                up_cam = R_cam_imu @ up[k]
        frames.append(SurveyFrame(t_ns=t_ns, tags=tags, up_cam=up_cam))
    if use_imu and not len(t):
        log.info("survey: the recording has no IMU gravity: no tilt prior")
    return frames, len(t)


class _Bar:
    """One tqdm bar on stderr per stage (hidden when stderr is not a terminal, or ``disabled``)."""

    def __init__(self, disabled: bool = False):
        self.disabled = disabled
        self._bar = None
        self._stage = None

    def update(self, stage: str, done: int, total: int) -> None:
        if self.disabled:
            return
        from tqdm import tqdm

        if stage != self._stage:
            self.close()
            self._stage = stage
            self._bar = tqdm(total=total, desc=stage, file=sys.stderr, disable=None, leave=False,
                             dynamic_ncols=True)
        if self._bar is not None:
            self._bar.total = total
            self._bar.n = done
            self._bar.refresh()

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
        self._bar = None
        self._stage = None


def write_report(directory: Path, result, prior) -> None:
    """survey_report.json, survey_report.txt, survey_map.png and survey_residuals.png in ``directory``."""
    from core.files import atomic_write_bytes

    directory.mkdir(parents=True, exist_ok=True)
    rep = result.report
    atomic_write_bytes(directory / "survey_report.json", (json.dumps(rep, indent=1) + "\n").encode())
    atomic_write_bytes(directory / "survey_report.txt", report_text(rep).encode())
    _plots(directory, result, prior)


def report_text(rep: dict) -> str:
    """The report as a plain-text table."""
    lines = [
        f"seapose survey of {rep.get('recording', '?')}",
        f"gauge: {rep['gauge']}" + (f" (anchors {rep['anchors']})" if rep["anchors"] else ""),
        f"frames: {rep['frames_total']} total, {rep['frames_with_tags']} with tags, "
        f"{rep['frames_adjusted']} adjusted; IMU gravity on {rep['imu_gravity_frames']}",
        f"reprojection RMS: {rep['reprojection_rms_px_before']:.3f} px before, "
        f"{rep['reprojection_rms_px_after']:.3f} px after (pixel sigma {rep['sigma_px']:.3f} px, "
        f"variance factor {rep['variance_factor']:.2f})",
    ]
    if rep.get("world_tilt_from_gravity_deg") is not None:
        lines.append(f"the map's world is {rep['world_tilt_from_gravity_deg']:.2f} deg from level "
                     "(IMU gravity)")
    lines.append("")
    lines.append(f"{'id':>4} {'status':9} {'seen':>5} {'used':>5} {'spread':>7} {'rms px':>7} "
                 f"{'sigma mm':>9} {'sigma deg':>9} {'moved mm':>9} {'turned':>7}")
    for t in rep["tags"]:
        sp = t.get("sigma_position_m")
        sr = t.get("sigma_orientation_rad")
        lines.append(
            f"{t['id']:>4} {t['status']:9} {t['frames_seen']:>5} {t['frames_adjusted']:>5} "
            f"{_f(t.get('viewing_spread_deg'), 6, 1)} {_f(t.get('reprojection_rms_px'), 7, 3)} "
            f"{_f(None if sp is None else 1e3 * float(np.linalg.norm(sp)), 9, 2)} "
            f"{_f(None if sr is None else float(np.degrees(np.linalg.norm(sr))), 9, 3)} "
            f"{_f(None if 'moved_m' not in t else 1e3 * t['moved_m'], 9, 1)} "
            f"{_f(t.get('turned_deg'), 7, 2)}" + ("  MOVED" if t.get("moved") else ""))
    if rep["refused"]:
        lines.append("")
        lines.append("refused:")
        lines += [f"  tag {r['id']}: {r['reason']}" for r in rep["refused"]]
    if rep["moved"]:
        lines.append("")
        lines.append("moved against the map:")
        lines += [f"  tag {m['id']}: {1e3 * m['moved_m']:.1f} mm, {m['turned_deg']:.2f} deg"
                  for m in rep["moved"]]
    return "\n".join(lines) + "\n"


def _f(v, width: int, prec: int) -> str:
    return f"{'-':>{width}}" if v is None else f"{v:>{width}.{prec}f}"


def _plots(directory: Path, result, prior) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rep = result.report
    surveyed = result.tagmap.by_id()
    fig, axes = plt.subplots(1, 2, figsize=(12, 5))
    for ax, (i, j, names) in zip(axes, ((0, 1, "x, y"), (0, 2, "x, z")), strict=True):
        for t in prior.tags:
            ax.plot(t.T_world_tag.t[i], t.T_world_tag.t[j], "o", mfc="none", mec="0.5", ms=7)
        for t in rep["tags"]:
            s = surveyed.get(t["id"])
            if s is None:
                continue
            c = "tab:red" if t.get("moved") else ("tab:green" if t["status"] == "anchor" else "tab:blue")
            if t["status"] == "refused":
                c = "0.6"
            ax.plot(s.T_world_tag.t[i], s.T_world_tag.t[j], "+", color=c, ms=9)
            ax.annotate(str(t["id"]), (s.T_world_tag.t[i], s.T_world_tag.t[j]), fontsize=7,
                        xytext=(3, 3), textcoords="offset points")
        ax.set_xlabel(f"world {names[0]} (m)")
        ax.set_ylabel(f"world {names[-1]} (m)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
    axes[0].set_title("o mapped, + surveyed (red: moved, green: anchor)")
    fig.tight_layout()
    fig.savefig(directory / "survey_map.png", dpi=90)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(7, 4))
    ids = [t["id"] for t in rep["tags"] if "reprojection_rms_px" in t]
    rms = [t["reprojection_rms_px"] for t in rep["tags"] if "reprojection_rms_px" in t]
    ax.bar([str(i) for i in ids], rms, color="tab:blue")
    ax.axhline(rep["reprojection_rms_px_before"], color="tab:red", ls="--",
               label=f"all, before: {rep['reprojection_rms_px_before']:.2f} px")
    ax.axhline(rep["reprojection_rms_px_after"], color="tab:green", ls="--",
               label=f"all, after: {rep['reprojection_rms_px_after']:.3f} px")
    ax.set_xlabel("tag id")
    ax.set_ylabel("corner reprojection RMS after (px)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(directory / "survey_residuals.png", dpi=90)
    plt.close(fig)
