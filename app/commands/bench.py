"""`seapose bench [--json]`: speed and accuracy figures of this machine, one JSON object last.

Each part runs on its own and reports its own error, so one broken part never hides
the others' numbers:

- ``render``: simulated 640x480 frames per second (tank, clear and murky water);
- ``detect``: per-frame AprilTag detection time (whole frame at decimate 1, 2 and 3, and
  tracking mode around a predicted pose) and multi-tag PnP time, with corner error against
  the simulator;
- ``detect_water``: the pipeline's detection on the turbid scenarios (``turbid``, ``turbid_wall``)
  against the AprilTag library at full resolution with no margin floor (recall of mapped tags,
  false detections against the simulator's truth, detection CPU per frame), beside the settings
  used before the water front end (decimate 3, margin >= 20, decimated regions) on the same frames;
- ``ekf``: one propagation step and one 4-tag frame update, microseconds;
- ``uart``: ``imu_uart_hz`` through the BNO055 driver against the emulator at 115200
  baud (burst read, with 2 % injected 0x07, and the per-vector baseline);
- ``replay``: a simulated tank recording replayed headless, speed-up over real time on
  every CPU and on one (pinned, where the OS allows), and the EKF's accuracy;
- ``import``: ``seapose import`` of a simulated 640x480 30 fps video (mp4) and of a folder of its
  frames as JPEG stills, speed-up over real time;
- ``vision``: a camera-only tank run (no IMU): the vision-only estimator's and the tag-only pose's
  position error against the simulator (median, 90th percentile) and their frame-to-frame jitter;
- ``serve`` (only with ``--only serve``): CPU per frame of ``seapose serve`` on a tank recording with
  0, 1 and 3 dashboards against ``seapose replay`` on the same file (``app.servebench``);
- ``load`` (only with ``--load``): 10 SSE + 3 MJPEG clients + 20 REST req/s;
- ``stress`` (only with ``--only stress``, minutes): the live server's pipeline on ``sim-uart``
  with CPU burners, IMU gaps and UART jitter, scored against ground truth and against the
  same scenario replayed offline (``app.stress``).
"""

from __future__ import annotations

import json
import logging
import tempfile
import time
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

HELP = "measure render, detection, EKF, UART, replay and import speed (and accuracy) on this machine"
PARTS = ("render", "detect", "detect_water", "ekf", "uart", "replay", "import", "vision")


def add_arguments(p) -> None:
    p.add_argument("--json", action="store_true", help="print only the JSON object")
    p.add_argument("--only", default=",".join(PARTS),
                   help=f"comma-separated parts (default: {','.join(PARTS)}; also: serve, load, stress)")
    p.add_argument("--quick", action="store_true", help="shorter runs (less precise)")
    p.add_argument("--load", action="store_true", help="also run the 60 s server load test")
    p.add_argument("--replay-seconds", type=float, default=60.0, help="length of the replayed recording")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--stress-seconds", type=float, default=50.0,
                   help="stress: length of the live run and of its replayed reference, s")
    p.add_argument("--stress-burners", type=int, default=2, help="stress: CPU-burning processes")
    p.add_argument("--stress-stamping", choices=("chip", "arrival"), default="chip",
                   help="stress: how the live IMU source stamps samples (arrival: as before the chip clock)")
    p.add_argument("--stress-reader", choices=("process", "thread"), default="process",
                   help="stress: the live IMU source in its own process (as serve runs it) or a thread")
    p.add_argument("--recording", type=Path, default=None,
                   help="serve part: a tank recording to use instead of simulating one")


def _frames(scenario: str, seconds: float, seed: int, water: bool | None = None):
    from core.samples import Frame
    from drivers.sim.rig import SimRig

    rig = SimRig(scenario, seed=seed, duration_s=seconds, realtime=False, water=water)
    t0 = time.perf_counter()
    frames = [e for e in rig.events() if isinstance(e, Frame)]
    wall = time.perf_counter() - t0
    return rig, frames, wall


def bench_render(quick: bool, seed: int) -> dict:
    out = {}
    for name, water in (("clear", False), ("murky", True)):
        _, frames, wall = _frames("tank", 3.0 if quick else 8.0, seed, water)
        out[f"tank_{name}_fps"] = round(len(frames) / wall, 1)
    out["note"] = "whole simulator: rendering, IMU model and event ordering, one core"
    return out


def bench_detect(quick: bool, seed: int) -> dict:
    import cv2

    from fusion.detect import DetectorOptions, TagDetector
    from fusion.pipeline import PipelineOptions
    from fusion.tag_pose import estimate_camera_pose
    from fusion.tag_tracking import TrackingDetector, TrackingOptions

    rig, frames, _ = _frames("tank", 4.0 if quick else 10.0, seed)
    cam, tags = rig.calibration.camera, rig.tagmap.by_id()

    def corner_err(f, dets):
        T = f.T_world_cam_true.inverse()
        errs = []
        for d in dets:
            if d.id in tags:
                uv, _ = cv2.projectPoints(tags[d.id].corners_world(), cv2.Rodrigues(T.R)[0], T.t, cam.K,
                                          cam.dist)
                errs.append(float(np.abs(d.corners_px - uv.reshape(4, 2)).max()))
        return errs

    out: dict = {"frames": len(frames), "image_size": list(cam.image_size)}

    def summary(results, ms):
        errs = [e for f, r in zip(frames, results, strict=True) for e in corner_err(f, r)]
        return {"ms_per_frame": round(ms, 2), "detections": sum(len(r) for r in results),
                "corner_err_px_median": round(float(np.median(errs)), 3),
                "corner_err_px_p95": round(float(np.percentile(errs, 95)), 3),
                "corner_err_px_max": round(float(np.max(errs)), 3)}

    by_dec = {}
    for dec in (1.0, 2.0, 3.0):
        det = TagDetector(DetectorOptions(quad_decimate=dec))
        t0 = time.perf_counter()
        results = by_dec[dec] = [det.detect(f.gray) for f in frames]
        out[f"full_decimate_{dec:g}"] = summary(results, (time.perf_counter() - t0) / len(frames) * 1e3)
    opts = PipelineOptions().detector
    track = TrackingDetector(opts, rig.tagmap, cam, TrackingOptions())
    t0 = time.perf_counter()
    results = [track.detect(f.gray, f.T_world_cam_true, 0.001) for f in frames]
    out["tracking"] = {**summary(results, (time.perf_counter() - t0) / len(frames) * 1e3),
                       "decimate": opts.quad_decimate, **track.stats.to_dict(),
                       "note": "predicted pose = ground truth; in the pipeline it is the filter's"}
    results = by_dec[opts.quad_decimate]  # what the pipeline uses
    t0 = time.perf_counter()
    poses = [estimate_camera_pose(r, rig.tagmap, cam) for r in results]
    out["pose_ms_per_frame"] = round((time.perf_counter() - t0) / len(frames) * 1e3, 3)
    errs = [np.linalg.norm(p.T_world_cam.t - f.T_world_cam_true.t) for p, f in zip(poses, frames, strict=True)
            if p is not None]
    out["tag_pose_position_err_m_rms"] = round(float(np.sqrt(np.mean(np.square(errs)))), 4) if errs else None
    return out


def _legacy_detection():
    """The detection settings before the water front end, for the before/after comparison."""
    from fusion.detect import DetectorOptions
    from fusion.tag_tracking import TrackingOptions

    return (DetectorOptions(quad_decimate=3.0, quad_sigma=0.0, min_decision_margin=20.0, min_side_px=0.0),
            TrackingOptions(max_sigma_m=0.05, max_sigma_rad=np.radians(0.5), sigma_margin=0.0,
                            region_decimate=3.0, enhance=False))


def _true_ids(dets, T_world_cam, tags: dict, cam) -> set[int]:
    """Ids of the detections whose corners lie within 3 px of the truth's projection."""
    import cv2

    T = T_world_cam.inverse()
    rvec = cv2.Rodrigues(T.R)[0]
    ok = set()
    for d in dets:
        if d.id in tags:
            uv, _ = cv2.projectPoints(tags[d.id].corners_world(), rvec, T.t, cam.K, cam.dist)
            if float(np.abs(d.corners_px - uv.reshape(4, 2)).max()) < 3.0:
                ok.add(d.id)
    return ok


def bench_detect_water(quick: bool, seed: int) -> dict:
    """Recall and cost of the pipeline's detection in turbid water (see the module docstring)."""
    from core.samples import Frame
    from drivers.sim.rig import SimRig
    from fusion.detect import DetectorOptions, TagDetector
    from fusion.pipeline import Pipeline, PipelineOptions

    seconds, ref_every = (20.0, 3) if quick else (60.0, 2)
    new = PipelineOptions()
    legacy_det, legacy_track = _legacy_detection()
    old = PipelineOptions(detector=legacy_det, tracking=legacy_track)
    out: dict = {"seconds": seconds, "reference_every_n_frames": ref_every,
                 "pipeline": new.detector.to_dict()}
    for scenario in ("turbid", "turbid_wall"):
        rig = SimRig(scenario, seed=seed, duration_s=seconds, realtime=False)
        cam, tags = rig.calibration.camera, rig.tagmap.by_id()
        ref = TagDetector(DetectorOptions(quad_decimate=1.0, quad_sigma=0.0, min_decision_margin=0.0,
                                          min_side_px=0.0, min_border_px=new.detector.min_border_px))
        pipes = {"now": Pipeline(rig.calibration, rig.tagmap, new),
                 "before": Pipeline(rig.calibration, rig.tagmap, old)}
        found = {k: 0 for k in pipes}
        extra = {k: 0 for k in pipes}
        false = {k: 0 for k in pipes}
        cpu = {k: 0.0 for k in pipes}
        n_ref = frames = ref_frames = ref_frames_with_tag = 0
        for ev in rig.events():
            if not isinstance(ev, Frame):
                for p in pipes.values():
                    p.process_imu(ev)
                continue
            frames += 1
            results = {}
            for k, p in pipes.items():
                t0 = time.thread_time()
                r = p.process_frame(ev)
                cpu[k] += time.thread_time() - t0
                results[k] = r.detections
            if frames % ref_every:
                continue
            ref_frames += 1
            ref_ids = _true_ids(ref.detect(ev.gray), ev.T_world_cam_true, tags, cam)
            n_ref += len(ref_ids)
            ref_frames_with_tag += bool(ref_ids)
            for k, dets in results.items():
                ok = _true_ids(dets, ev.T_world_cam_true, tags, cam)
                found[k] += len(ok & ref_ids)
                extra[k] += len(ok - ref_ids)
                false[k] += sum(1 for d in dets if d.id in tags and d.id not in ok)
        rig.close()
        out[scenario] = {
            "frames": frames, "reference_frames": ref_frames,
            "reference_frames_with_a_tag": ref_frames_with_tag, "reference_tags": n_ref,
            **{k: {"recall": round(found[k] / n_ref, 3) if n_ref else None, "tags_beyond_reference": extra[k],
                   "false_detections": false[k], "cpu_ms_per_frame": round(cpu[k] / frames * 1e3, 2),
                   "tracking": pipes[k].detector.stats.to_dict()} for k in pipes},
        }
        b, n = out[scenario]["before"]["cpu_ms_per_frame"], out[scenario]["now"]["cpu_ms_per_frame"]
        out[scenario]["cost_ratio_now_over_before"] = round(n / b, 2) if b else None
    out["note"] = ("recall: mapped tags found, of those the library finds at full resolution with no margin "
                   "floor (same border rule), every reference frame; cpu: the whole frame step (detection, "
                   "PnP, filter) on this thread")
    return out


def bench_ekf(quick: bool, seed: int) -> dict:
    from fusion.benchmark import benchmark

    return benchmark(n_prop=500 if quick else 2000, n_frames=100 if quick else 300)


def bench_uart(quick: bool, seed: int) -> dict:
    from drivers.bno055.bench import uart_bench_summary

    return uart_bench_summary(3.0 if quick else 8.0)


def bench_replay(quick: bool, seed: int, seconds: float) -> dict:
    from app.commands.simulate import record_sim
    from drivers.recording.replay import ReplayRig
    from drivers.sim.rig import SimRig
    from fusion.pipeline import run_headless

    seconds = min(seconds, 15.0) if quick else seconds
    with tempfile.TemporaryDirectory(prefix="seapose-bench-") as tmp:
        path = Path(tmp) / "tank.mcap"
        record_sim(SimRig("tank", seed=seed, duration_s=seconds, realtime=False), path)
        s = run_headless(ReplayRig(path)).summary
        out = {"recording_s": seconds, "size_mb": round(path.stat().st_size / 1e6, 1),
               "wall_s": s["wall_s"], "speedup": s["speedup"], "frames": s["frames"],
               "detect_ms_mean": s["detect_ms_mean"], "update_ms_mean": s["update_ms_mean"]}
        one = _on_one_cpu(lambda: run_headless(ReplayRig(path)).summary)
        if one is not None:
            out["one_cpu"] = {"wall_s": one["wall_s"], "speedup": one["speedup"]}
        out["accuracy"] = s.get("accuracy") or {}
        return out


def _on_one_cpu(fn):
    """``fn()`` run with the calling thread, and so every thread it starts, pinned to one CPU (None
    where the OS has no affinity call). Run from the main thread before other threads exist, as
    ``seapose bench`` does, that is the whole replay."""
    import os

    if not hasattr(os, "sched_setaffinity"):
        return None
    before = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {min(before)})
    try:
        return fn()
    finally:
        os.sched_setaffinity(0, before)


def bench_import(quick: bool, seed: int) -> dict:
    import contextlib
    import io
    import json as _json

    import cv2

    from app.cli import main

    seconds = 5.0 if quick else 20.0
    rig, frames, _ = _frames("tank", seconds, seed)
    out: dict = {"footage_s": seconds, "image_size": [640, 480], "fps": 30.0}
    with tempfile.TemporaryDirectory(prefix="seapose-bench-") as tmp:
        d = Path(tmp)
        video = cv2.VideoWriter(str(d / "dive.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (640, 480))
        (d / "stills").mkdir()
        for i, f in enumerate(frames):
            video.write(cv2.cvtColor(f.image, cv2.COLOR_GRAY2BGR))
            cv2.imwrite(str(d / "stills" / f"cam_{1_765_000_000_000 + round(i * 1000 / 30)}.jpg"), f.image)
        video.release()
        (d / "cal.json").write_text(_json.dumps(rig.calibration.to_dict()))
        (d / "tagmap.json").write_text(_json.dumps(rig.tagmap.to_dict()))
        for kind, src in (("video", d / "dive.mp4"), ("images", d / "stills")):
            buf = io.StringIO()
            t0 = time.perf_counter()
            with contextlib.redirect_stdout(buf):
                code = main(["import", kind, str(src), "--calibration", str(d / "cal.json"), "--tagmap",
                             str(d / "tagmap.json"), "--out", str(d / f"{kind}.mcap")])
            wall = time.perf_counter() - t0
            if code != 0:
                raise RuntimeError(f"seapose import {kind} exited {code}")
            s = _json.loads(buf.getvalue().strip().splitlines()[-1])
            out[kind] = {"frames": s["frames"], "wall_s": round(wall, 3),
                         "speedup": round(s["duration_s"] / wall, 2) if wall > 0 else None}
    return out


def bench_vision(quick: bool, seed: int) -> dict:
    from drivers.sim.rig import SimRig
    from fusion.pipeline import run_headless

    seconds = 10.0 if quick else 60.0
    rig = SimRig("tank", seed=seed, duration_s=seconds, realtime=False, imu=False)
    res = run_headless(rig)
    both = [f for f in res.frames if f.tag_pose is not None and f.fused_T_world_cam is not None]
    truth = np.array([f.truth.t for f in both])
    tracks = {"tag_only": np.array([f.tag_pose.T_world_cam.t for f in both]),
              "vision_only": np.array([f.fused_T_world_cam.t for f in both])}
    out: dict = {"run_s": seconds, "frames": res.summary["frames"],
                 "frames_with_estimate": res.summary["frames_with_estimate"], "frames_compared": len(both)}
    for name, track in tracks.items():
        err = np.linalg.norm(track - truth, axis=1)
        jitter = np.sqrt(np.mean(np.sum(np.diff(track - truth, 2, axis=0) ** 2, axis=1)))
        out[name] = {"median_mm": round(1e3 * float(np.median(err)), 3),
                     "p90_mm": round(1e3 * float(np.percentile(err, 90)), 3),
                     "jitter_mm": round(1e3 * float(jitter), 3)}
    out["note"] = "frames with a tag pose; jitter: RMS second difference of the error track"
    return out


def bench_serve(quick: bool, seed: int, recording: Path | None = None) -> dict:
    from app.servebench import run_serve_bench

    return run_serve_bench(quick, seed, recording=recording)


def bench_load(quick: bool, seed: int) -> dict:
    from app.loadtest import run_benchmark

    return run_benchmark(15.0 if quick else 60.0)


def bench_stress(args) -> dict:
    from app.stress import StressOptions, run_stress

    if not args.stress_seconds > 0 or args.stress_burners < 0:
        raise ValueError("--stress-seconds must be > 0 and --stress-burners >= 0")
    return run_stress(StressOptions(duration_s=args.stress_seconds, seed=args.seed,
                                    burners=args.stress_burners, stamping=args.stress_stamping,
                                    reader_process=args.stress_reader == "process"))


def run(args) -> int:
    parts = [p.strip() for p in args.only.split(",") if p.strip()]
    if args.load and "load" not in parts:
        parts.append("load")
    extra = ("serve", "load", "stress")
    unknown = [p for p in parts if p not in (*PARTS, *extra)]
    if unknown:
        print(json.dumps({"error": f"unknown part(s) {unknown}; choose from {[*PARTS, *extra]}"}))
        return 2
    funcs = {"render": bench_render, "detect": bench_detect, "detect_water": bench_detect_water,
             "ekf": bench_ekf, "uart": bench_uart, "import": bench_import, "vision": bench_vision,
             "load": bench_load}
    out: dict = {"machine": _machine()}
    failed = False
    for part in parts:
        t0 = time.perf_counter()
        try:
            if part == "replay":
                out[part] = bench_replay(args.quick, args.seed, args.replay_seconds)
            elif part == "stress":
                out[part] = bench_stress(args)
            elif part == "serve":
                out[part] = bench_serve(args.quick, args.seed, args.recording)
            else:
                out[part] = funcs[part](args.quick, args.seed)
        except Exception as exc:  # noqa: BLE001 - one failing part must not hide the others
            log.exception("bench part %s failed", part)
            out[part] = {"error": f"{type(exc).__name__}: {exc}"}
            failed = True
        log.info("bench %s: %.1f s", part, time.perf_counter() - t0)
        if not args.json:
            print(f"{part}: {json.dumps(out[part])}")
    uart = out.get("uart", {})
    if "imu_uart_hz" in uart:
        out["imu_uart_hz"] = uart["imu_uart_hz"]
    print(json.dumps(out))
    return 1 if failed else 0


def _machine() -> dict:
    import os
    import platform

    return {"python": platform.python_version(), "machine": platform.machine(), "cpus": os.cpu_count(),
            "loadavg_1min": round(os.getloadavg()[0], 2)}
