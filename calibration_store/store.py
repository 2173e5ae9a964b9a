"""Load and save calibration.json / tagmap.json: ``CalibrationStore`` and ``TagMapStore``.

Each is a ``calibration_store.document_store.JsonDocumentStore`` (atomic writes, a bounded
history folder, restore, a lock between processes: see there) of one document of
``calibration_store.schema``. Every store name is importable from here.

The default directory is ``$SEAPOSE_CONFIG_DIR``, else
``$XDG_CONFIG_HOME/seapose``, else ``~/.config/seapose``.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path

from calibration_store.document_store import (
    DEFAULT_MAX_HISTORY,
    DEFAULT_MAX_HISTORY_BYTES,
    HISTORY_DIR,
    MAX_FILE_BYTES,
    JsonDocumentStore,
)
from calibration_store.results import HistoryEntry, LoadResult, StoreError, UnknownEntryError
from calibration_store.schema import (
    CALIBRATION_SCHEMA,
    TAGMAP_SCHEMA,
    Calibration,
    CameraCalibration,
    Extrinsics,
    ImuCalibration,
    TagMap,
)
from core.files import atomic_write_bytes  # noqa: F401  (callers elsewhere import it from here)

log = logging.getLogger(__name__)

CALIBRATION_FILE = "calibration.json"
TAGMAP_FILE = "tagmap.json"


def default_config_dir(env: Mapping[str, str] | None = None) -> Path:
    """The seapose configuration directory.

    Parameters
    ----------
    env : mapping, optional
        Environment to read (default ``os.environ``): ``SEAPOSE_CONFIG_DIR``
        wins, then ``XDG_CONFIG_HOME`` (only if absolute, as the XDG spec says)
        + ``/seapose``, then ``~/.config/seapose``.
    """
    env = os.environ if env is None else env
    explicit = env.get("SEAPOSE_CONFIG_DIR")
    if explicit:
        return Path(explicit).expanduser()
    xdg = env.get("XDG_CONFIG_HOME")
    if xdg and os.path.isabs(xdg):
        return Path(xdg) / "seapose"
    home = env.get("HOME")
    base = Path(home) if home else Path.home()
    return base / ".config" / "seapose"


def summarize_calibration(cal: Calibration) -> str:
    """One line: camera size/focal/RMS, IMU offsets and levels, extrinsic, saved_at."""
    c = cal.camera
    rms = "n/a" if c.rms_px is None else f"{c.rms_px:.2f} px"
    lv = cal.imu.levels
    offs = "offsets" if cal.imu.bno055_offsets is not None else "no offsets"
    t = cal.extrinsics.T_imu_cam.t
    return (f"camera {c.image_size[0]}x{c.image_size[1]} fx={c.fx:.1f} fy={c.fy:.1f} rms={rms}"
            f" flip={c.flip}; imu {offs}, levels sys{lv.get('sys', 0)} g{lv.get('gyro', 0)}"
            f" a{lv.get('accel', 0)} m{lv.get('mag', 0)}; T_imu_cam t=[{t[0]:.3f}, {t[1]:.3f}, {t[2]:.3f}]"
            f" m; saved {cal.saved_at or 'n/a'}")


def summarize_tagmap(tm: TagMap) -> str:
    """One line: family, number of tags, ids and sizes."""
    ids = sorted(t.id for t in tm.tags)
    if not ids:
        return f"{tm.family}: no tags"
    sizes = sorted({round(t.size, 4) for t in tm.tags})
    id_text = ", ".join(str(i) for i in ids) if len(ids) <= 8 else f"{ids[0]}..{ids[-1]}"
    size_text = ", ".join(f"{s:g}" for s in sizes[:4]) + (" ..." if len(sizes) > 4 else "")
    return f"{tm.family}: {len(ids)} tags (ids {id_text}), size {size_text} m"


class CalibrationStore(JsonDocumentStore[Calibration]):
    """``calibration.json`` (``seapose.calibration/1``, or Adafruit's legacy list when loading).

    Parameters
    ----------
    path : Path, optional
        Default ``default_config_dir(env) / "calibration.json"``.
    env : mapping, optional
        Environment for the default path (default ``os.environ``).
    max_history : int or None
        History entries kept (default 100).
    max_history_bytes : int or None
        Most bytes of history kept (default 8 MiB).

    Examples
    --------
    >>> store = CalibrationStore()
    >>> res = store.load()          # never raises
    >>> if not res.ok: status_warning(res.error)
    >>> store.update(camera=new_camera)   # camera wizard's Accept
    """

    kind = "calibration"

    def __init__(self, path: Path | None = None, *, env: Mapping[str, str] | None = None,
                 max_history: int | None = DEFAULT_MAX_HISTORY,
                 max_history_bytes: int | None = DEFAULT_MAX_HISTORY_BYTES):
        super().__init__(path if path is not None else default_config_dir(env) / CALIBRATION_FILE,
                         max_history=max_history, max_history_bytes=max_history_bytes)

    def parse(self, obj) -> Calibration:
        return Calibration.from_dict(obj)

    def dump(self, value: Calibration) -> dict:
        return value.to_dict()

    def default(self) -> Calibration:
        return Calibration()

    def summary(self, value: Calibration) -> str:
        return summarize_calibration(value)

    def prepare(self, value: Calibration) -> Calibration:
        return value.stamped()

    def missing_parts(self, obj) -> tuple[str, ...]:
        if isinstance(obj, list):  # Adafruit's legacy file: IMU offsets only
            return ("camera", "extrinsics")
        if not isinstance(obj, dict):
            return ("camera", "imu", "imu.bno055_offsets", "extrinsics")
        out = [k for k in ("camera", "imu") if k not in obj]
        imu = obj.get("imu")
        if not isinstance(imu, dict) or imu.get("bno055_offsets") is None:
            out.append("imu.bno055_offsets")
        if "extrinsics" not in obj:
            out.append("extrinsics")
        return tuple(out)

    def _check_type(self, value) -> None:
        if not isinstance(value, Calibration):
            raise TypeError(f"CalibrationStore saves a Calibration, got {type(value).__name__}")

    def update(self, *, camera: CameraCalibration | None = None, imu: ImuCalibration | None = None,
               extrinsics: Extrinsics | None = None, pin: bool = False) -> Path:
        """Replace some parts of the file in force and save (read-modify-write under the lock).

        Parts not given are kept from the current file, so the IMU wizard and the
        camera wizard do not overwrite each other's results. If the current file is
        refused, the defaults are used for the other parts (the refused file goes
        to history, so nothing is lost) and a warning is logged.

        ``pin``: the result of a calibration procedure (a wizard), kept in history until the
        next pinned save (see the module docstring).

        Returns
        -------
        Path
            The file written.
        """
        parts = {k: v for k, v in (("camera", camera), ("imu", imu), ("extrinsics", extrinsics))
                 if v is not None}
        with self._locked():
            res = self.load()
            if not res.ok:
                log.warning("updating %s over a refused file (kept in history): %s", self.path, res.error)
            prepared = self.prepare(replace(res.calibration, **parts))
            self._write_locked(self.encode(prepared), pin=pin)
        log.info("updated %s (%s) in %s", ", ".join(parts) or "nothing", self.summary(prepared), self.path)
        return self.path


class TagMapStore(JsonDocumentStore[TagMap]):
    """``tagmap.json`` (``seapose.tagmap/1``); the default is an empty tag36h11 map.

    Parameters
    ----------
    path : Path, optional
        Default ``default_config_dir(env) / "tagmap.json"``.
    env : mapping, optional
    max_history : int or None
    """

    kind = "tag map"

    def __init__(self, path: Path | None = None, *, env: Mapping[str, str] | None = None,
                 max_history: int | None = DEFAULT_MAX_HISTORY,
                 max_history_bytes: int | None = DEFAULT_MAX_HISTORY_BYTES):
        super().__init__(path if path is not None else default_config_dir(env) / TAGMAP_FILE,
                         max_history=max_history, max_history_bytes=max_history_bytes)

    def parse(self, obj) -> TagMap:
        return TagMap.from_dict(obj)

    def dump(self, value: TagMap) -> dict:
        return value.to_dict()

    def default(self) -> TagMap:
        return TagMap()

    def summary(self, value: TagMap) -> str:
        return summarize_tagmap(value)

    def missing_parts(self, obj) -> tuple[str, ...]:
        return () if isinstance(obj, dict) and obj.get("tags") else ("tags",)

    def _check_type(self, value) -> None:
        if not isinstance(value, TagMap):
            raise TypeError(f"TagMapStore saves a TagMap, got {type(value).__name__}")


def load_calibration(path: Path | None = None) -> LoadResult[Calibration]:
    """Shorthand for ``CalibrationStore(path).load()``."""
    return CalibrationStore(path).load()


def load_tagmap(path: Path | None = None) -> LoadResult[TagMap]:
    """Shorthand for ``TagMapStore(path).load()``."""
    return TagMapStore(path).load()


__all__ = [
    "CALIBRATION_FILE", "CALIBRATION_SCHEMA", "DEFAULT_MAX_HISTORY", "DEFAULT_MAX_HISTORY_BYTES",
    "HISTORY_DIR", "MAX_FILE_BYTES", "TAGMAP_FILE", "TAGMAP_SCHEMA", "CalibrationStore", "HistoryEntry",
    "JsonDocumentStore", "LoadResult", "StoreError", "TagMapStore", "UnknownEntryError",
    "default_config_dir", "load_calibration", "load_tagmap", "summarize_calibration", "summarize_tagmap",
]
