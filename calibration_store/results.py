"""What the calibration and tag-map stores return and raise: ``LoadResult``, ``HistoryEntry``,
``StoreError`` (``calibration_store.store`` has them all)."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Generic, TypeVar

from calibration_store.schema import Calibration, TagMap

log = logging.getLogger(__name__)

T = TypeVar("T")


class StoreError(Exception):
    """A save or restore could not be done; nothing on disk was changed."""


class UnknownEntryError(StoreError, LookupError):
    """``restore(entry_id)`` names no history entry of this store."""


@dataclass(frozen=True)
class LoadResult(Generic[T]):
    """What ``load()`` found.

    Attributes
    ----------
    value : Calibration or TagMap
        The document in force: the file's content, or the defaults when the
        file is missing or refused.
    ok : bool
        False when a file exists but was refused (then ``error`` says why).
    error : str or None
        Why the file was refused, naming the field, e.g.
        ``"calibration.json refused: camera.K[0][0]: fx must be > 0, got -1.0 ..."``.
    path : Path
        The file that was read (or would be).
    exists : bool
        A file was found at ``path``.
    error_field : str or None
        The field the error names (``"schema"``, ``"camera.K[0][0]"``, ``"(json)"``...).
    legacy : bool
        The file is Adafruit's bare list of 22 BNO055 offsets; the next save
        writes it in the ``seapose.calibration/1`` format (the old one goes to history).
    missing : tuple of str
        Parts the file does not hold, so defaults stand in for them (for
        ``seapose doctor`` and status): ``"camera"``, ``"imu"``,
        ``"imu.bno055_offsets"``, ``"extrinsics"`` for a calibration, ``"tags"``
        for a tag map; everything when there is no usable file.
    """

    value: T
    ok: bool
    error: str | None
    path: Path
    exists: bool = True
    error_field: str | None = None
    legacy: bool = False
    missing: tuple[str, ...] = ()

    @property
    def calibration(self) -> Calibration:
        """``value``, for a calibration store."""
        if not isinstance(self.value, Calibration):
            raise TypeError(f"this LoadResult holds a {type(self.value).__name__}, not a Calibration")
        return self.value

    @property
    def tagmap(self) -> TagMap:
        """``value``, for a tag-map store."""
        if not isinstance(self.value, TagMap):
            raise TypeError(f"this LoadResult holds a {type(self.value).__name__}, not a TagMap")
        return self.value

    @property
    def is_default(self) -> bool:
        """The value is the defaults (no file, or a refused one)."""
        return not self.exists or not self.ok


@dataclass(frozen=True)
class HistoryEntry:
    """One previous version of the file, kept in ``history/``.

    Attributes
    ----------
    id : str
        Pass to ``restore()``; also the file name without ``.json``.
    archived_at : str
        ISO 8601 UTC instant the version was replaced (moved into history).
    saved_at : str or None
        The version's own ``saved_at`` (calibration only), when it has one.
    summary : str
        One line for lists, e.g. ``"camera 640x480 fx=620.5 fy=619.3 rms=0.20 px; imu offsets, ..."``.
    valid : bool
        The version passes validation (only valid entries can be restored).
    path : Path
    size_bytes : int
    """

    id: str
    archived_at: str
    saved_at: str | None
    summary: str
    valid: bool
    path: Path
    size_bytes: int

    def to_dict(self) -> dict:
        return {"id": self.id, "archived_at": self.archived_at, "saved_at": self.saved_at,
                "summary": self.summary, "valid": self.valid, "size_bytes": self.size_bytes}
