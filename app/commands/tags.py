"""`seapose tags`: a printable sheet of AprilTags of any family (PDF or PNG) at exact size, scale bar."""

from __future__ import annotations

import argparse
import logging

from app.tagsheet import PAPER_MM, TagSheetError, layout, parse_ids, render
from core.tag_families import FAMILY_NAMES

log = logging.getLogger(__name__)

HELP = "print AprilTag markers of any family at an exact size (PDF or PNG) with a scale bar to check"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--ids", required=True, help="tag ids: 0-11, or 0,3,5-7")
    p.add_argument("--size", type=float, required=True,
                   help="edge of the black square in metres (e.g. 0.124); the tag map uses the same number")
    p.add_argument("--out", required=True, help="tags.pdf (one file) or tags.png (one PNG a page)")
    p.add_argument("--dpi", type=int, default=300, help="PNG resolution (default 300)")
    p.add_argument("--family", default=None, choices=FAMILY_NAMES,
                   help="AprilTag family (default: [tags] family of the configuration, else tag36h11)")
    p.add_argument("--config", default=None, help="config.toml (default: in the config dir)")
    p.add_argument("--paper", default="a4", choices=list(PAPER_MM), help="paper size (default a4)")


def _family(args: argparse.Namespace) -> str:
    if args.family is not None:
        return args.family
    from app.config import load_config
    from core.tag_families import DEFAULT_FAMILY

    return load_config(args.config).tags.family or DEFAULT_FAMILY


def run(args: argparse.Namespace) -> int:
    from app.config import ConfigError

    try:
        family = _family(args)
        ids = parse_ids(args.ids, family)
        lay = layout(ids, args.size, args.paper, family)
        files = render(ids, args.size, args.out, paper=args.paper, dpi=args.dpi, family=family)
    except ConfigError as exc:
        log.error("%s", exc)
        return 2
    except TagSheetError as exc:
        log.error("%s", exc)
        return 2
    except OSError as exc:
        log.error("cannot write %s: %s", args.out, exc)
        return 2
    for f in files:
        print(f)
    what = "white square (inside the black ring)" if lay.family.reversed_border else "black square"
    print(f"{len(ids)} {family} tags, {what} {lay.black_mm:.1f} mm, {len(lay.pages)} {args.paper} page(s). "
          "Print at 100 % and check the 100 mm bar with a ruler.")
    return 0
