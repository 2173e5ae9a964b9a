"""Every AprilTag 3 family from one table: id range, bits, and the cell layout a printed tag has.

``FAMILIES`` is the one place the families are written down; the tag map's
validation, the detector, the API (and its OpenAPI document), the tag-map editor,
the printable sheet and the simulator all read it.

A tag image is ``total_width`` x ``total_width`` cells. The tag's size ``s``
(DESIGN.md: the edge where the black and the white border meet, which is where the
detector puts the corners) spans the middle ``width_at_border`` cells, so a cell
is ``s / width_at_border`` and the whole image ``s * total_width / width_at_border``.
Families with a ``reversed_border`` (tagStandard*, tagCircle*, tagCustom48h12)
have the white ring inside that edge and the black ring outside it, and data bits
in the outer ring too.

The bit patterns are the AprilTag C library's own code tables, read through
``ctypes`` from the ``libapriltag`` that apriltag-python ships (the binding itself
does not expose them); they are drawn as the library's ``apriltag_to_image`` does,
which is the orientation of the official images (AprilRobotics/apriltag-imgs),
DESIGN.md's "upright". Cells a family does not use (outside a circle tag's disc, the
hole of tagCustom48h12) are left to the paper.

References
----------
AprilTag 3: Krogius, Haggenmiller, Olson, "Flexible Layouts for Fiducial Tags", IROS 2019;
``apriltag.h`` (``struct apriltag_family``) and ``apriltag.c`` (``apriltag_to_image``).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
from dataclasses import dataclass
from functools import cache, lru_cache
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

DEFAULT_FAMILY = "tag36h11"
BLACK, WHITE, UNUSED = 1, 0, -1  # cell values of ``TagFamily.cells``


class TagFamilyError(ValueError):
    """An unknown family, an id outside its range, or a family the installed library lacks."""


@dataclass(frozen=True)
class TagFamily:
    """One AprilTag family.

    Attributes
    ----------
    name : str                 the library's name, e.g. "tag36h11"
    n_codes : int              ids are 0 .. n_codes - 1
    bits : int                 data bits a tag
    min_hamming : int          minimum Hamming distance between two codes
    width_at_border : int      cells across the square whose edge is the tag size ``s``
    total_width : int          cells across the whole printed image
    reversed_border : bool     white ring inside the ``s`` edge, black outside
    """

    name: str
    n_codes: int
    bits: int
    min_hamming: int
    width_at_border: int
    total_width: int
    reversed_border: bool

    @property
    def max_id(self) -> int:
        return self.n_codes - 1

    @property
    def id_range(self) -> str:
        """``"0..586"``, for messages."""
        return f"0..{self.max_id}"

    def outer_size(self, size_m: float) -> float:
        """Edge of the whole printed image, for a tag of size ``size_m`` (either unit)."""
        return size_m * self.total_width / self.width_at_border

    def check_id(self, tag_id: object) -> int:
        """``tag_id`` as an int if it is one of this family's ids, else TagFamilyError."""
        if not isinstance(tag_id, int) or isinstance(tag_id, bool) or not 0 <= tag_id < self.n_codes:
            raise TagFamilyError(f"must be a {self.name} id {self.id_range}, got {tag_id!r}")
        return tag_id

    def cells(self, tag_id: int) -> np.ndarray:
        """(total_width, total_width) int8 of the upright tag: BLACK 1, WHITE 0, UNUSED -1."""
        return _cells(self.name, self.check_id(tag_id))

    def to_dict(self) -> dict:
        return {"family": self.name, "ids": [0, self.max_id], "n_codes": self.n_codes, "bits": self.bits,
                "min_hamming": self.min_hamming, "width_at_border": self.width_at_border,
                "total_width": self.total_width, "reversed_border": self.reversed_border}


# The one table (the AprilTag 3 library's families; tag36h10 is deprecated upstream and left out).
FAMILIES: dict[str, TagFamily] = {f.name: f for f in (
    TagFamily("tag36h11", 587, 36, 11, 8, 10, False),
    TagFamily("tag25h9", 35, 25, 9, 7, 9, False),
    TagFamily("tag16h5", 30, 16, 5, 6, 8, False),
    TagFamily("tagStandard41h12", 2115, 41, 12, 5, 9, True),
    TagFamily("tagStandard52h13", 48714, 52, 13, 6, 10, True),
    TagFamily("tagCircle21h7", 38, 21, 7, 5, 9, True),
    TagFamily("tagCircle49h12", 65535, 49, 12, 5, 11, True),
    TagFamily("tagCustom48h12", 42211, 48, 12, 6, 10, True),
)}
FAMILY_NAMES: tuple[str, ...] = tuple(FAMILIES)


def get_family(name: object) -> TagFamily:
    """The family called ``name``; TagFamilyError naming the known ones otherwise."""
    fam = FAMILIES.get(name) if isinstance(name, str) else None
    if fam is None:
        raise TagFamilyError(f"unknown AprilTag family {name!r} (one of {', '.join(FAMILY_NAMES)})")
    return fam


# ---------------------------------------------------------------------- the library's code tables
class _CFamily(ctypes.Structure):
    """``struct apriltag_family`` of apriltag.h (AprilTag 3)."""

    _fields_ = [("ncodes", ctypes.c_uint32), ("codes", ctypes.POINTER(ctypes.c_uint64)),
                ("width_at_border", ctypes.c_int), ("total_width", ctypes.c_int),
                ("reversed_border", ctypes.c_bool), ("nbits", ctypes.c_uint32),
                # uint32_t in the header, but the outer-ring families store negative offsets there
                ("bit_x", ctypes.POINTER(ctypes.c_int32)), ("bit_y", ctypes.POINTER(ctypes.c_int32)),
                ("h", ctypes.c_uint32), ("name", ctypes.c_char_p), ("impl", ctypes.c_void_p)]


@lru_cache(maxsize=1)
def _library() -> ctypes.CDLL:
    import apriltag

    here = Path(apriltag.__file__).parent
    candidates = sorted(here.glob("libapriltag.so*")) + sorted(here.glob("libapriltag*.dylib"))
    for path in candidates:
        try:
            return ctypes.CDLL(str(path))
        except OSError as exc:
            log.debug("cannot load %s: %s", path, exc)
    found = ctypes.util.find_library("apriltag")
    if found is None:
        raise TagFamilyError("the AprilTag C library (libapriltag, from apriltag-python) is not found")
    return ctypes.CDLL(found)


@cache
def _code_table(name: str) -> tuple[tuple[int, ...], tuple[int, ...], tuple[int, ...]]:
    """(codes, bit_x, bit_y) of family ``name`` from the library, checked against ``FAMILIES``."""
    fam = get_family(name)
    try:
        create = getattr(_library(), f"{name}_create")
    except AttributeError:
        raise TagFamilyError(f"the installed AprilTag library has no {name}") from None
    create.restype = ctypes.POINTER(_CFamily)
    c = create().contents  # a static table: kept for the process, never destroyed
    got = (c.ncodes, c.nbits, c.h, c.width_at_border, c.total_width, bool(c.reversed_border))
    want = (fam.n_codes, fam.bits, fam.min_hamming, fam.width_at_border, fam.total_width, fam.reversed_border)
    if got != want:
        raise TagFamilyError(f"the installed AprilTag library's {name} is {got}, not {want}")
    codes = tuple(int(c.codes[i]) for i in range(c.ncodes))
    n = c.nbits
    return codes, tuple(int(c.bit_x[i]) for i in range(n)), tuple(int(c.bit_y[i]) for i in range(n))


def _ring(grid: np.ndarray, width: int, value: int) -> None:
    """Set the one-cell ring of the centred ``width`` x ``width`` square of ``grid``."""
    n = grid.shape[0]
    a = (n - width) // 2
    b = a + width - 1
    grid[a, a:b + 1] = grid[b, a:b + 1] = grid[a:b + 1, a] = grid[a:b + 1, b] = value


@lru_cache(maxsize=4096)
def _cells(name: str, tag_id: int) -> np.ndarray:
    fam = FAMILIES[name]
    codes, bit_x, bit_y = _code_table(name)
    code = codes[tag_id]
    n, wab = fam.total_width, fam.width_at_border
    grid = np.full((n, n), UNUSED, np.int8)
    # the two border rings either side of the tag edge (apriltag_to_image's white ring)
    white_w, black_w = (wab, wab + 2) if fam.reversed_border else (wab + 2, wab)
    if black_w <= n:
        _ring(grid, black_w, BLACK)
    if white_w <= n:
        _ring(grid, white_w, WHITE)
    start = (n - wab) // 2
    for i in range(fam.bits):  # most significant bit first, as the library draws it
        on = (code >> (fam.bits - 1 - i)) & 1
        grid[bit_y[i] + start, bit_x[i] + start] = WHITE if on else BLACK
    grid.setflags(write=False)
    return grid
