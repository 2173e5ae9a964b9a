"""`seapose export FILE.mcap [--tum OUT.tum] [--rrd OUT.rrd] [--csv DIR]`: a recording for other tools."""

from __future__ import annotations

import json
import logging
import sys

log = logging.getLogger(__name__)

HELP = "export a recording: TUM trajectories (evo), a Rerun .rrd, or CSV tables"


def add_arguments(p) -> None:
    p.add_argument("file", metavar="FILE.mcap")
    p.add_argument("--tum", metavar="OUT.tum",
                   help="/estimate/pose to OUT.tum and /ground_truth/pose to OUT.ground_truth.tum")
    p.add_argument("--rrd", metavar="OUT.rrd", help="images, detections, poses and IMU series for Rerun")
    p.add_argument("--csv", metavar="DIR", help="imu.csv, detections.csv, estimate.csv, ground_truth.csv")
    p.add_argument("--no-detect", action="store_true", help="do not run the tag detector on the frames")


def run(args) -> int:
    from drivers.recording.format import RecordingError
    from drivers.recording.reader import Recording

    if not (args.tum or args.rrd or args.csv):
        print("seapose export: choose at least one of --tum, --rrd, --csv", file=sys.stderr)
        return 2
    try:
        rec = Recording(args.file)
    except RecordingError as exc:
        print(f"seapose export: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"seapose export: cannot read {args.file}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    result: dict = {"file": args.file, "truncated": rec.truncated, "warnings": list(rec.warnings)}
    try:
        if args.tum:
            from app.exporters.tum import export_tum

            result["tum"] = export_tum(rec, args.tum)
        if args.csv:
            from app.exporters.csv import export_csv

            result["csv"] = export_csv(rec, args.csv)
        if args.rrd:
            from app.exporters.rrd import export_rrd

            result["rrd"] = export_rrd(rec, args.rrd, detect=not args.no_detect)
    except OSError as exc:
        print(f"seapose export: cannot write: {exc}", file=sys.stderr)
        return 1
    finally:
        rec.close()
    print(json.dumps(result))
    return 0
