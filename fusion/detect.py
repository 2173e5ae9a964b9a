"""AprilTag detection behind one small interface, in DESIGN.md's pixel and corner conventions.

Backend: the AprilTag 3 C library (``apriltag-python``, AprilRobotics' own binding).
Chosen by measurement on upstream's conformance photos (see README): it finds
46/47 of the expected detections with every corner within 0.1 px, where OpenCV's
aruco module in AprilTag mode finds none within 0.1 px.

The C library's corners are counter-clockwise from the tag's bottom-left
(``lb-rb-rt-lt``) with (0, 0) at the first pixel's *corner*; we return TL, TR,
BR, BL with pixel centres at integer coordinates (OpenCV), i.e. shifted by -0.5 px.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import apriltag
import numpy as np

from core.tag_families import DEFAULT_FAMILY, get_family

log = logging.getLogger(__name__)

# apriltag's lb, rb, rt, lt  ->  DESIGN.md's TL, TR, BR, BL
_TO_TL_TR_BR_BL = np.array([3, 2, 1, 0])
_HALF_PIXEL = 0.5


@dataclass(frozen=True)
class Detection:
    """One detected tag.

    Attributes
    ----------
    id : int
    corners_px : numpy.ndarray (4, 2)
        TL, TR, BR, BL of the upright tag, OpenCV pixel convention.
    center_px : numpy.ndarray (2,)
    hamming : int
        Bit errors corrected.
    decision_margin : float
        The library's decoding confidence; higher is better.
    """

    id: int
    corners_px: np.ndarray
    center_px: np.ndarray
    hamming: int
    decision_margin: float

    def to_dict(self) -> dict:
        return {
            "id": int(self.id),
            "corners_px": [[float(x), float(y)] for x, y in self.corners_px],
            "center_px": [float(self.center_px[0]), float(self.center_px[1])],
            "hamming": int(self.hamming),
            "decision_margin": float(self.decision_margin),
        }


@dataclass(frozen=True)
class DetectorOptions:
    """AprilTag 3 detector settings (the library's names and defaults where sensible).

    The decision margin is no test of a true decode underwater: it falls with contrast, and on
    the simulated turbid runs (``seapose bench --only detect_water``) most true detections
    score below 20 while no false one was seen at any margin with ``max_hamming`` 1. What
    separates true from false decodes is kept instead: few corrected bits (``max_hamming``), a
    quad that is a plausible tag image (``quad_ok``), and, downstream, the filter's prediction
    (``fusion.tag_tracking``) and its per-tag gate. ``min_decision_margin`` stays as a low floor
    against the library's near-blank decodes.

    Attributes
    ----------
    family : str
        AprilTag 3 family.
    threads : int
        Library threads.
    quad_decimate : float
        Quad search on an image this much smaller (1.0: full resolution). Decoding is always at
        full resolution.
    quad_sigma : float
        Gaussian blur of the segmented image, px: 0.8 halves the cost on noisy underwater frames
        and finds more tags there (sensor noise breaks the edges the quads are built from).
    refine_edges : bool
        Snap quad edges to the image gradients (the library ignores it at ``quad_decimate`` 1).
    max_hamming : int
        Most corrected bits.
    min_decision_margin : float
        Decodes below this are dropped.
    min_border_px : float
        A tag cut by the image border gets corners fitted to the border, off by pixels
        (measured up to 3.5 px on the simulated rig): drop tags with a corner this close.
    min_side_px : float
        Shortest side of a plausible tag image, px (upstream's conformance photos hold true tags
        of 5 px sides: the floor only drops degenerate quads).
    """

    family: str = DEFAULT_FAMILY  # any of core.tag_families.FAMILIES; the pipeline takes the tag map's
    threads: int = 1
    quad_decimate: float = 1.0
    quad_sigma: float = 0.0
    refine_edges: bool = True
    max_hamming: int = 1
    min_decision_margin: float = 5.0
    min_border_px: float = 4.0
    min_side_px: float = 4.0

    def __post_init__(self) -> None:
        if not (self.quad_decimate >= 1.0 and self.quad_sigma >= 0.0 and self.min_decision_margin >= 0.0
                and self.min_border_px >= 0.0 and self.min_side_px >= 0.0 and self.threads >= 1):
            raise ValueError("DetectorOptions: quad_decimate >= 1, threads >= 1, quad_sigma, "
                             "min_decision_margin, min_border_px and min_side_px >= 0")
        if not 0 <= self.max_hamming <= 3:
            raise ValueError(f"DetectorOptions.max_hamming must be 0..3, got {self.max_hamming}")

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def quad_ok(corners: np.ndarray, min_side_px: float) -> bool:
    """Whether four image corners (TL, TR, BR, BL) can be a tag seen by a camera: a convex quad
    in that winding (clockwise on screen, y down) with no side shorter than ``min_side_px``.
    A noise blob decoded by chance rarely is."""
    # plain floats: four corners, called for every decode (np.roll cost 5 % of a replay's profile)
    pts = corners.tolist()
    edges = [(pts[(i + 1) % 4][0] - pts[i][0], pts[(i + 1) % 4][1] - pts[i][1]) for i in range(4)]
    for i in range(4):  # edges TL->TR, TR->BR, BR->BL, BL->TL turn one way, and none is too short
        (ax, ay), (bx, by) = edges[i], edges[(i + 1) % 4]
        if ax * by - ay * bx <= 0 or math.hypot(ax, ay) < min_side_px:
            return False
    return True


class TagDetector:
    """Finds the tags of one family (``options.family``) in greyscale images."""

    def __init__(self, options: DetectorOptions | None = None):
        self.options = options or DetectorOptions()
        o = self.options
        get_family(o.family)  # TagFamilyError (a ValueError) naming the known families
        self._det = apriltag.apriltag(
            o.family,
            threads=o.threads,
            maxhamming=o.max_hamming,
            decimate=o.quad_decimate,
            blur=o.quad_sigma,
            refine_edges=o.refine_edges,
        )

    def to_dict(self) -> dict:
        """The settings in force (what ``seapose detect`` prints)."""
        o = self.options
        return {"family": o.family, "decimate": o.quad_decimate, "blur": o.quad_sigma,
                "refine_edges": o.refine_edges, "max_hamming": o.max_hamming,
                "min_margin": o.min_decision_margin, "min_border_px": o.min_border_px,
                "min_side_px": o.min_side_px, "threads": o.threads}

    def detect(self, gray: np.ndarray, offset: tuple[int, int] = (0, 0)) -> list[Detection]:
        """Detections in ``gray`` (H, W) uint8, sorted by id; weak decodes dropped.

        ``offset`` (x, y) is added to the corners: ``gray`` is then a region of a larger frame
        starting there (tags cut by the region's edge are dropped as by the frame's).
        """
        if gray.ndim != 2 or gray.dtype != np.uint8:
            raise ValueError(f"need a (H, W) uint8 image, got {gray.shape} {gray.dtype}")
        out = []
        h, w = gray.shape
        o = self.options
        b = o.min_border_px
        shift = np.array([offset[0] - _HALF_PIXEL, offset[1] - _HALF_PIXEL])
        for d in self._det.detect(np.ascontiguousarray(gray)):
            if d["margin"] < o.min_decision_margin:
                continue
            corners = d["lb-rb-rt-lt"][_TO_TL_TR_BR_BL]  # library pixel-corner convention
            if not quad_ok(corners, o.min_side_px):
                continue
            if b > 0:
                (x0, y0), (x1, y1) = corners.min(axis=0).tolist(), corners.max(axis=0).tolist()
                edge = b + _HALF_PIXEL  # within b px of the first or last pixel centre
                if min(x0, y0) < edge or x1 > w - edge or y1 > h - edge:
                    continue
            out.append(Detection(id=int(d["id"]), corners_px=corners + shift,
                                 center_px=np.asarray(d["center"], dtype=float) + shift,
                                 hamming=int(d["hamming"]), decision_margin=float(d["margin"])))
        out.sort(key=lambda det: det.id)
        return out
