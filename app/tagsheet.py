"""Printable AprilTag sheets of any AprilTag 3 family at exact physical size, with the size marked
and a scale bar.

Tags are drawn upright as the official AprilRobotics images (apriltag-imgs), from the
library's code tables (``core.tag_families``). ``size`` is the tag size of DESIGN.md, the
edge where the black and the white border meet, in metres: the black square (8 of the 10
cells of a tag36h11 image; the outer cell is the white border), or for the families with a
reversed border (tagStandard*, tagCircle*, tagCustom48h12) the outer edge of the white
ring, inside the black ring, with data cells outside it.

Output is one PDF (vector, one page per sheet; print at 100 % / "actual size") or
PNG pages rendered at ``dpi`` with the physical size written in their metadata.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core.tag_families import BLACK, DEFAULT_FAMILY, TagFamily, TagFamilyError, get_family

log = logging.getLogger(__name__)

MM_PER_INCH = 25.4
PAPER_MM: dict[str, tuple[float, float]] = {"a4": (210.0, 297.0), "a3": (297.0, 420.0),
                                            "letter": (215.9, 279.4)}
MARGIN_MM = 12.0
GAP_MM = 6.0
LABEL_MM = 7.0
HEADER_MM = 16.0
FOOTER_MM = 22.0
SCALE_BAR_MM = (100.0, 50.0, 20.0)


class TagSheetError(ValueError):
    """The request cannot be printed (bad id, size, paper or output name)."""


def _family(name: str) -> TagFamily:
    try:
        return get_family(name)
    except TagFamilyError as exc:
        raise TagSheetError(f"--family: {exc}") from None


def tag_cells(tag_id: int, family: str = DEFAULT_FAMILY) -> np.ndarray:
    """(n, n) bool, True = black, of ``tag_id`` of ``family`` upright (apriltag-imgs orientation).

    The whole image: for tag36h11 the white border (outer ring, False) around the 8x8 black
    square; unused cells (outside a circle tag's disc) are False, left to the paper.
    """
    fam = _family(family)
    if not 0 <= tag_id < fam.n_codes:
        raise TagSheetError(f"{fam.name} ids are {fam.id_range}, got {tag_id}")
    return fam.cells(tag_id) == BLACK


def parse_ids(text: str, family: str = DEFAULT_FAMILY) -> list[int]:
    """``"0-11"``, ``"3,5,7-9"`` -> sorted unique ids; TagSheetError if malformed or out of range."""
    fam = _family(family)
    ids: set[int] = set()
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        lo, sep, hi = part.partition("-")
        try:
            a = int(lo)
            b = int(hi) if sep else a
        except ValueError:
            raise TagSheetError(f"--ids: {part!r} is not a number or a range like 0-11") from None
        if a > b:
            raise TagSheetError(f"--ids: range {part!r} runs backwards")
        if a < 0 or b >= fam.n_codes:
            raise TagSheetError(f"--ids: {fam.name} ids are {fam.id_range}, got {part!r}")
        ids.update(range(a, b + 1))
    if not ids:
        raise TagSheetError("--ids: no ids given")
    return sorted(ids)


@dataclass(frozen=True)
class Layout:
    """Where tags go on each page, in millimetres from the page's top-left corner.

    Attributes
    ----------
    paper_mm : (float, float)
        Page width, height.
    black_mm : float
        The tag size: edge of a tag's black square (of the border square, for reversed borders).
    pages : list of list of (int, float, float)
        Per page: (tag id, x, y) of that square's top-left corner.
    family : TagFamily
    """

    paper_mm: tuple[float, float]
    black_mm: float
    pages: list[list[tuple[int, float, float]]]
    family: TagFamily = get_family(DEFAULT_FAMILY)

    @property
    def cell_mm(self) -> float:
        return self.black_mm / self.family.width_at_border

    @property
    def outer_mm(self) -> float:
        """Edge of the whole tag image (the tag square, its rings and outer data cells)."""
        return self.family.outer_size(self.black_mm)

    @property
    def border_cells(self) -> int:
        """Cells of the image outside the tag square, on each side."""
        return (self.family.total_width - self.family.width_at_border) // 2


def layout(ids: list[int], size_m: float, paper: str = "a4", family: str = DEFAULT_FAMILY) -> Layout:
    """Place ``ids`` (tags of size ``size_m`` metres) on as few pages of ``paper`` as they fit."""
    fam = _family(family)
    if paper not in PAPER_MM:
        raise TagSheetError(f"--paper must be one of {', '.join(PAPER_MM)}, got {paper!r}")
    if not (math.isfinite(size_m) and 0.005 <= size_m <= 1.0):
        raise TagSheetError(f"--size is the black square's edge in metres (0.005..1), got {size_m}")
    w, h = PAPER_MM[paper]
    black = size_m * 1000.0
    outer = fam.outer_size(black)
    cell_w, cell_h = outer + GAP_MM, outer + LABEL_MM + GAP_MM
    usable_w = w - 2 * MARGIN_MM + GAP_MM
    usable_h = h - 2 * MARGIN_MM - HEADER_MM - FOOTER_MM + GAP_MM
    cols, rows = int(usable_w // cell_w), int(usable_h // cell_h)
    if cols < 1 or rows < 1:
        bigger = [p for p, (pw, ph) in PAPER_MM.items() if pw >= outer + 2 * MARGIN_MM
                  and ph >= outer + LABEL_MM + 2 * MARGIN_MM + HEADER_MM + FOOTER_MM]
        hint = f"use --paper {bigger[0]}" if bigger else "print it in pieces with another tool"
        raise TagSheetError(f"a {black:.0f} mm tag ({outer:.0f} mm with its borders) does not fit on "
                            f"{paper}: {hint}")
    x0 = (w - (cols * cell_w - GAP_MM)) / 2.0  # centre the grid horizontally
    y0 = MARGIN_MM + HEADER_MM
    per_page = cols * rows
    pages = []
    for p in range(0, len(ids), per_page):
        chunk = ids[p:p + per_page]
        page = []
        for k, tid in enumerate(chunk):
            r, c = divmod(k, cols)
            border = outer / fam.total_width * ((fam.total_width - fam.width_at_border) // 2)
            page.append((tid, x0 + c * cell_w + border, y0 + r * cell_h + border))
        pages.append(page)
    return Layout((w, h), black, pages, fam)


def _draw_page(fig, lay: Layout, page: list[tuple[int, float, float]], number: int) -> None:
    from matplotlib.patches import Rectangle

    w, h = lay.paper_mm
    ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
    ax.set_xlim(0.0, w)
    ax.set_ylim(h, 0.0)  # millimetres, y down like the page
    ax.set_axis_off()
    fam = lay.family
    cell = lay.cell_mm
    s_txt = f"{lay.black_mm:.1f} mm"
    # what to measure: the black square, or (reversed border) the white ring's outer edge
    square = "white square inside the black ring" if fam.reversed_border else "black square"
    what = "size (white square)" if fam.reversed_border else "black square"
    ax.text(MARGIN_MM, MARGIN_MM, f"AprilTag {fam.name} - {what} {s_txt} (seapose tag sheet, page "
                                  f"{number} of {len(lay.pages)})", fontsize=10, va="top", weight="bold")
    ax.text(MARGIN_MM, MARGIN_MM + 5.5, "Print at 100 % / actual size, no fit-to-page. Check the print: the "
                                        f"bar below and every {square} must measure as marked, both "
                                        "ways.", fontsize=7.5, va="top")
    n = fam.total_width
    b = lay.border_cells
    for tid, x, y in page:
        bits = tag_cells(tid, fam.name)
        x0, y0 = x - b * cell, y - b * cell  # the image's top-left corner
        for r in range(n):
            c = 0
            while c < n:  # one rectangle per horizontal run of black cells
                if not bits[r, c]:
                    c += 1
                    continue
                c1 = c
                while c1 < n and bits[r, c1]:
                    c1 += 1
                ax.add_patch(Rectangle((x0 + c * cell, y0 + r * cell), (c1 - c) * cell, cell,
                                       facecolor="black", edgecolor="none", linewidth=0, antialiased=False))
                c = c1
        o = lay.outer_mm
        ax.add_patch(Rectangle((x0, y0), o, o, fill=False, edgecolor="0.75", linewidth=0.3,
                               linestyle=(0, (2, 2))))
        ax.text(x + lay.black_mm / 2.0, y0 + o + 1.0,
                f"{fam.name} id {tid}   {what} {s_txt}   (this side down)", fontsize=7, ha="center", va="top")
    bar = next(b for b in SCALE_BAR_MM if b <= w - 2 * MARGIN_MM)
    yb = h - MARGIN_MM - 8.0
    ax.add_patch(Rectangle((MARGIN_MM, yb), bar, 2.0, facecolor="black", edgecolor="none", antialiased=False))
    for k in range(int(bar // 10) + 1):
        xt = MARGIN_MM + 10.0 * k
        ax.plot([xt, xt], [yb, yb - 2.0], color="black", linewidth=0.4)
        ax.text(xt, yb - 2.5, f"{10 * k}", fontsize=6, ha="center", va="bottom")
    ax.text(MARGIN_MM + bar + 3.0, yb + 1.0, f"{bar:.0f} mm: measure this bar", fontsize=7.5, va="center")


def render(ids: list[int], size_m: float, out: str | Path, *, paper: str = "a4",
           dpi: int = 300, family: str = DEFAULT_FAMILY) -> list[Path]:
    """Write the sheet(s); returns the files written.

    ``out`` ending in ``.pdf`` gives one multi-page PDF; ``.png`` gives one PNG per page
    (``tags.png`` for a single page, else ``tags-1.png``, ``tags-2.png``...) at ``dpi``.

    Raises
    ------
    TagSheetError
        Bad ids, size, paper, dpi or file type.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.backends.backend_pdf import PdfPages
    from matplotlib.figure import Figure

    out = Path(out)
    kind = out.suffix.lower()
    if kind not in (".pdf", ".png"):
        raise TagSheetError(f"--out must end in .pdf or .png, got {out.name!r}")
    if not 72 <= dpi <= 2400:
        raise TagSheetError(f"--dpi must be 72..2400, got {dpi}")
    lay = layout(ids, size_m, paper, family)
    w, h = lay.paper_mm
    figsize = (w / MM_PER_INCH, h / MM_PER_INCH)
    out.parent.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    if kind == ".pdf":
        meta = {"Title": f"{lay.family.name} {size_m * 1000:.1f} mm", "Creator": "seapose"}
        with PdfPages(out, metadata=meta) as pdf:
            for n, page in enumerate(lay.pages, start=1):
                fig = Figure(figsize=figsize)
                _draw_page(fig, lay, page, n)
                pdf.savefig(fig)
        written.append(out)
    else:
        for n, page in enumerate(lay.pages, start=1):
            fig = Figure(figsize=figsize)
            _draw_page(fig, lay, page, n)
            path = out if len(lay.pages) == 1 else out.with_name(f"{out.stem}-{n}{out.suffix}")
            fig.savefig(path, dpi=dpi)
            written.append(path)
    log.info("tag sheet: %d %s tags of %.1f mm on %d %s page(s)", len(ids), lay.family.name, lay.black_mm,
             len(lay.pages), paper)
    return written
