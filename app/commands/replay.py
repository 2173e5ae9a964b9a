"""`seapose replay FILE.mcap [--out-tum FILE] [--out-tum-tags FILE] [--report DIR] [--tagmap FILE]
[--mavlink URL] [--foxglove PORT]`: the pipeline over a recording, headless (a recording without
``/imu`` runs vision-only and says so); with a MAVLink or Foxglove output it plays at real time
(unless ``--speed`` says otherwise), so a simulator or a viewer sees the dive as it happened."""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path

log = logging.getLogger(__name__)

HELP = "run the pipeline over a recording as fast as it can; prints one JSON summary last"


def add_arguments(p) -> None:
    p.add_argument("file", metavar="FILE.mcap")
    p.add_argument("--out-tum", metavar="FILE", help="causal fused T_world_cam, one line a frame (TUM)")
    p.add_argument("--out-tum-tags", metavar="FILE",
                   help="tag-only T_world_cam, one line a frame with a fix (TUM)")
    p.add_argument("--report", metavar="DIR", help="accuracy report (plots, tables) when ground truth exists")
    p.add_argument("--config", type=Path, default=None,
                   help="config.toml whose [filter] and [tags] tracking the pipeline uses (default: in the "
                        "config dir; the calibration and tag map are the recording's)")
    p.add_argument("--tagmap", type=Path, default=None, metavar="FILE.json",
                   help="use this tag map instead of the recording's /tagmap (e.g. one from seapose survey)")
    p.add_argument("--speed", type=float, default=None,
                   help="pace the replay (1.0 = real time); default: as fast as possible, or real time "
                        "with --mavlink / --foxglove")
    p.add_argument("--mavlink", metavar="URL", default=None,
                   help="also send the fused pose over MAVLink (udpout:HOST:14550, tcp:HOST:5760, ...; "
                        "the other settings from [outputs.mavlink])")
    p.add_argument("--foxglove", metavar="PORT", type=int, default=None,
                   help="also serve the replay to the Foxglove app on this WebSocket port")


def run(args) -> int:
    from dataclasses import replace

    from app.compose import (
        family_problem,
        foxglove_output,
        mavlink_output,
        pipeline_options,
        run_with_outputs,
    )
    from app.config import ConfigError, load_config
    from app.outputs.tum import TumOutput
    from drivers.recording.format import TOPIC_IMU, RecordingError
    from drivers.recording.replay import ReplayRig

    live_outputs = args.mavlink is not None or args.foxglove is not None
    try:
        overrides = {"outputs.mavlink.url": args.mavlink}
        if args.foxglove is not None:
            overrides.update({"outputs.foxglove.enabled": True, "outputs.foxglove.port": args.foxglove})
        cfg = load_config(args.config, overrides=overrides)
        options = pipeline_options(cfg, dead_reckoning=True)
    except ConfigError as exc:
        print(f"seapose replay: {exc}", file=sys.stderr)
        return 2
    speed = args.speed if args.speed is not None or not live_outputs else 1.0
    tagmap = None
    if args.tagmap is not None:
        from calibration_store.schema import SchemaError, TagMap

        try:
            tagmap = TagMap.from_dict(json.loads(args.tagmap.read_text(encoding="utf-8")))
        except (OSError, ValueError) as exc:  # SchemaError and JSONDecodeError are ValueErrors
            where = "" if isinstance(exc, SchemaError | OSError) else " (not JSON)"
            print(f"seapose replay: --tagmap {args.tagmap}{where}: {exc}", file=sys.stderr)
            return 2
    try:
        rig = ReplayRig(args.file, speed=speed)
    except (RecordingError, ValueError) as exc:
        print(f"seapose replay: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"seapose replay: cannot read {args.file}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    warnings = []
    problem = family_problem(cfg, tagmap or rig.tagmap, "--tagmap" if tagmap else "the recording")
    if problem is not None:
        # the recording's tag map is what its tags are: replay it with that family
        warnings.append(problem + "; replayed with that map's")
        log.warning("%s", warnings[-1])
        options = replace(options, family=None)
    if rig.recording.count(TOPIC_IMU) == 0:
        log.warning("%s has no /imu: it runs without an IMU, vision-only (tag poses with a "
                    "motion model)", args.file)
    try:
        # the outputs of a headless run: the TUM files (blocking: a replay loses no line)
        outputs = [TumOutput(args.out_tum, blocking=True)] if args.out_tum else []
        if args.out_tum_tags:
            outputs.append(TumOutput(args.out_tum_tags, blocking=True, track="tags"))
    except OSError as exc:
        rig.close()
        rig.recording.close()
        print(f"seapose replay: cannot write {exc.filename}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    try:
        # live outputs drop rather than hold the replay back (a slow link must not slow the pipeline)
        live = [o for o in (mavlink_output(cfg), foxglove_output(cfg, strict=True)) if o is not None]
        for o in live:
            if o.name == "mavlink":
                o.open()  # a link that cannot open is refused here, not found out after the replay
        outputs += live
    except (OSError, ValueError, ImportError) as exc:
        rig.close()
        rig.recording.close()
        print(f"seapose replay: {exc}", file=sys.stderr)
        return 2
    try:
        result = run_with_outputs(rig, outputs, options=options, report_dir=args.report, tagmap=tagmap)
    finally:
        rig.close()
        rig.recording.close()
    summary = dict(result.summary)
    summary["file"] = args.file
    summary["tagmap"] = str(args.tagmap) if args.tagmap is not None else "recording"
    summary["truncated"] = rig.recording.truncated
    summary["warnings"] = warnings + list(rig.warnings)
    if summary.get("imu") == "none":
        summary["warnings"].append("no IMU in the recording: ran vision-only")
    summary["outputs"] = {o.name: o.health() for o in outputs}
    print(json.dumps(summary))
    return 0
