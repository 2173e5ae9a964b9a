"""`seapose replay FILE.mcap [--out-tum FILE] [--report DIR] [--tagmap FILE]`: the pipeline, headless."""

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
    p.add_argument("--report", metavar="DIR", help="accuracy report (plots, tables) when ground truth exists")
    p.add_argument("--config", type=Path, default=None,
                   help="config.toml whose [filter] and [tags] tracking the pipeline uses (default: in the "
                        "config dir; the calibration and tag map are the recording's)")
    p.add_argument("--tagmap", type=Path, default=None, metavar="FILE.json",
                   help="use this tag map instead of the recording's /tagmap (e.g. one from seapose survey)")
    p.add_argument("--speed", type=float, default=None,
                   help="pace the replay (1.0 = real time); default: as fast as possible")


def run(args) -> int:
    from app.compose import pipeline_options, run_with_outputs
    from app.config import ConfigError, load_config
    from app.outputs.tum import TumOutput
    from drivers.recording.format import RecordingError
    from drivers.recording.replay import ReplayRig

    try:
        options = pipeline_options(load_config(args.config), dead_reckoning=True)
    except ConfigError as exc:
        print(f"seapose replay: {exc}", file=sys.stderr)
        return 2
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
        rig = ReplayRig(args.file, speed=args.speed)
    except (RecordingError, ValueError) as exc:
        print(f"seapose replay: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"seapose replay: cannot read {args.file}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    try:
        # the outputs of a headless run: the TUM file (blocking: a replay loses no line)
        outputs = [TumOutput(args.out_tum, blocking=True)] if args.out_tum else []
    except OSError as exc:
        rig.close()
        rig.recording.close()
        print(f"seapose replay: cannot write {args.out_tum}: {exc.strerror or exc}", file=sys.stderr)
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
    summary["warnings"] = list(rig.warnings)
    print(json.dumps(summary))
    return 0
