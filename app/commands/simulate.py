"""`seapose simulate --scenario NAME [--duration S] [--seed N] --out FILE.mcap`: a simulated run to MCAP."""

from __future__ import annotations

import json
import logging
import sys
import time
from pathlib import Path

log = logging.getLogger(__name__)

HELP = "write a simulated rig run (IMU, PNG frames, ground truth) to an MCAP recording"


def add_arguments(p) -> None:
    p.add_argument("--scenario", default="tank", help="simulated scenario (default: tank)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="seconds (default: the scenario's)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, metavar="FILE.mcap")
    p.add_argument("--image-format", choices=("png", "jpeg"), default="jpeg",
                   help="frame compression (default: jpeg, 3x smaller and ~2x faster to replay than "
                        "lossless png)")
    p.add_argument("--family", default=None,
                   help="draw the scenario's tags in this AprilTag family (default: tag36h11)")
    p.add_argument("--no-imu", action="store_true", help="a camera-only recording: no /imu channel")
    p.add_argument("--imu-model", choices=("scenario", "modelled", "datasheet"), default="scenario",
                   help="the simulated BNO055's errors: the scenario's own (default; datasheet for the "
                        "turbid ones), modelled (white noise, biases and their walk only), or datasheet "
                        "(also 1 %% scale-factor and cross-axis errors, larger biases and drift)")
    p.add_argument("--fps", type=float, default=30.0, help="camera frame rate (default 30)")
    p.add_argument("--force", action="store_true", help="overwrite FILE.mcap if it exists")
    p.add_argument("--true-tagmap", metavar="FILE.json", default=None,
                   help="also write the tag map the simulator draws (the truth: a scenario's recording "
                        "may carry a hand-measured one), e.g. to score a survey or replay against it")


def run(args) -> int:
    from drivers.recording.writer import RecorderError
    from drivers.sim.rig import SimRig

    if args.duration is not None and not args.duration > 0:
        print("seapose simulate: --duration must be > 0", file=sys.stderr)
        return 2
    out = Path(args.out)
    if out.exists() and not args.force:
        print(f"seapose simulate: {out} exists (use --force to overwrite)", file=sys.stderr)
        return 2
    from drivers.sim.imu_model import ImuNoiseParams

    imu_noise = {"scenario": None, "modelled": ImuNoiseParams(),
                 "datasheet": ImuNoiseParams.datasheet()}[args.imu_model]
    try:
        rig = SimRig(args.scenario, seed=args.seed, duration_s=args.duration, realtime=False,
                     family=args.family, imu=not args.no_imu, fps=args.fps, imu_noise=imu_noise)
    except (KeyError, ValueError) as exc:
        print(f"seapose simulate: {exc}", file=sys.stderr)
        return 2
    if args.true_tagmap is not None:
        from core.files import atomic_write_bytes

        doc = json.dumps(rig.scenario.tagmap.to_dict(), indent=1) + "\n"
        try:
            atomic_write_bytes(Path(args.true_tagmap), doc.encode())
        except OSError as exc:
            print(f"seapose simulate: cannot write {args.true_tagmap}: {exc}", file=sys.stderr)
            return 1
    wall0 = time.perf_counter()
    try:
        status = record_sim(rig, out, image_format=args.image_format)
    except RecorderError as exc:
        rig.close()
        print(f"seapose simulate: {exc}", file=sys.stderr)
        return 1
    status["wall_s"] = round(time.perf_counter() - wall0, 3)
    status["scenario"] = args.scenario
    status["seed"] = args.seed
    status["family"] = rig.tagmap.family
    status["imu"] = "bno055" if rig.imu_enabled else "none"
    print(json.dumps(status))
    return 0 if status["state"] == "stopped" else 1


def record_sim(rig, path: Path, *, image_format: str = "jpeg", calibration=None, **recorder_kw) -> dict:
    """``rig``'s whole run into a new recording at ``path`` (overwritten), ground truth included,
    under ``calibration`` (default the rig's); closes both. The recorder's closing status."""
    from drivers.recording.writer import Recorder

    rec = Recorder(path, calibration or rig.calibration, rig.tagmap, image_format=image_format, blocking=True,
                   overwrite=True, **recorder_kw)
    try:
        write_sim_events(rig, rec)
    finally:
        status = rec.close()
        rig.close()
    return status


def write_sim_events(rig, rec) -> None:
    """Every event of ``rig`` into ``rec``, with ground truth at each frame and IMU sample."""
    from core.samples import Frame

    truth = getattr(rig, "ground_truth", None)
    for event in rig.events():
        if isinstance(event, Frame):
            rec.write_frame(event)
            if event.T_world_cam_true is not None:
                rec.write_ground_truth(event.t_ns, event.T_world_cam_true)
        else:
            rec.write_imu(event)
            gt = truth(event.t_ns) if truth is not None else None
            if gt is not None:
                rec.write_ground_truth(event.t_ns, gt)
