"""`seapose detect IMAGE... [--json]`: AprilTag detections of still images, with the pipeline's settings.

By default the detector is the pipeline's: the settings of ``app.commands.serve.detector_options``
(``[tags]`` of the configuration) and the family of the tag map in force (``[tags] map``), so a
count here is what a replay will see. The settings are printed first; each can be overridden.
"""

from __future__ import annotations

import json
import logging
import sys
from dataclasses import replace
from pathlib import Path

import cv2

log = logging.getLogger(__name__)

HELP = "detect AprilTags in images with the pipeline's settings (corners TL, TR, BR, BL; OpenCV pixels)"


def add_arguments(p) -> None:
    from core.tag_families import FAMILY_NAMES

    p.add_argument("images", nargs="+", metavar="IMAGE")
    p.add_argument("--json", action="store_true", help="one JSON document on stdout (settings, detections)")
    p.add_argument("--config", type=Path, default=None, help="config.toml (default: in the config dir)")
    p.add_argument("--tagmap", type=Path, default=None,
                   help="tag map whose family to detect (default: [tags] map of the configuration)")
    p.add_argument("--family", choices=FAMILY_NAMES, default=None, help="override the tag map's family")
    p.add_argument("--decimate", type=float, default=None, help="quad_decimate (1.0 = full resolution)")
    p.add_argument("--refine-edges", choices=("on", "off"), default=None,
                   help="refine quad edges (upstream's conformance test uses off)")
    p.add_argument("--min-margin", type=float, default=None, help="drop decodes below this decision margin")
    p.add_argument("--min-border", type=float, default=None,
                   help="drop tags with a corner closer than this to the image border, px")
    p.add_argument("--max-hamming", type=int, default=None, help="bit errors corrected (0..3)")
    p.add_argument("--blur", type=float, default=None, help="quad_sigma: Gaussian blur before quads, px")


def _settings(args):
    """(DetectorOptions, where each came from) from the configuration, the tag map and the flags."""
    from app.compose import detector_options
    from app.config import load_config
    from calibration_store.store import TagMapStore

    cfg = load_config(args.config)
    tm_path = args.tagmap or Path(cfg.tags.map)
    tagmap = None
    if args.tagmap is not None or tm_path.is_file():
        res = TagMapStore(tm_path).load()
        if not res.ok:
            raise ValueError(f"tag map {tm_path}: {res.error}")
        tagmap = res.value
    opts = detector_options(cfg, tagmap)
    origin = {k: "[tags]" for k in ("decimate", "refine_edges", "min_margin", "min_border_px",
                                      "max_hamming", "blur")}
    origin["family"] = (f"tag map {tm_path}" if tagmap is not None
                        else "[tags] family" if cfg.tags.family else "default")
    refine = None if args.refine_edges is None else args.refine_edges == "on"
    overrides = {"family": ("family", args.family), "decimate": ("quad_decimate", args.decimate),
                 "refine_edges": ("refine_edges", refine),
                 "min_margin": ("min_decision_margin", args.min_margin),
                 "min_border_px": ("min_border_px", args.min_border),
                 "max_hamming": ("max_hamming", args.max_hamming), "blur": ("quad_sigma", args.blur)}
    for key, (field_name, value) in overrides.items():
        if value is not None:
            opts = replace(opts, **{field_name: value})
            origin[key] = "command line"
    return opts, origin


def run(args) -> int:
    from app.config import ConfigError
    from core.tag_families import TagFamilyError
    from fusion.detect import TagDetector

    try:
        opts, origin = _settings(args)
        det = TagDetector(opts)
    except (ConfigError, TagFamilyError, ValueError) as exc:
        print(f"seapose detect: {exc}", file=sys.stderr)
        return 2
    settings = det.to_dict()
    settings.pop("threads", None)
    results, failed = [], 0
    for path in args.images:
        gray = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
        if gray is None:
            print(f"seapose detect: cannot read image {path!r}", file=sys.stderr)
            failed += 1
            results.append({"image": path, "error": "cannot read image", "detections": []})
            continue
        dets = det.detect(gray)
        results.append({"image": path, "detections": [d.to_dict() for d in dets]})
    if args.json:
        print(json.dumps({"settings": settings, "settings_from": origin, "images": results}))
    else:
        print("detector: " + ", ".join(f"{k} {v} ({origin[k]})" if k in origin else f"{k} {v}"
                                       for k, v in settings.items()))
        for r in results:
            print(f"{r['image']}: {len(r['detections'])} tag(s)")
            for d in r["detections"]:
                c = d["center_px"]
                print(f"  id {d['id']:3d}  centre ({c[0]:7.2f}, {c[1]:7.2f})  hamming {d['hamming']}  "
                      f"margin {d['decision_margin']:.1f}")
    return 1 if failed else 0
