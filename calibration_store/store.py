"""Load and save calibration.json / tagmap.json: atomic writes, a history folder, restore.

A store owns one JSON file (``calibration.json`` or ``tagmap.json``) and the
``history/`` folder next to it.

- ``load()`` never raises on a bad file: a missing file gives the defaults; a
  malformed or unknown-version file is refused with a message that names the
  field, is left byte-identical on disk, and the caller gets the defaults plus
  the error (for ``/api/v1/status``).
- ``save(value)`` validates first, then writes atomically: a temp file in the
  same directory, ``fsync`` of the file, ``os.replace``, ``fsync`` of the
  directory. A process killed at any instant leaves the old or the new file,
  never a torn one. The file it replaces is first copied (atomically too) into
  ``history/``, so every save can be undone with ``restore(entry_id)``.
- History is bounded: the last ``max_history`` entries and at most ``max_history_bytes``
  in all, oldest first, so a save loop cannot fill the card. Two entries are never
  pruned: the newest copy of the file in force (after a restore it is also in history) and
  the newest copy of the last file a calibration procedure saved (``save(..., pin=True)`` /
  ``update(..., pin=True)``: the wizards), so a loop of bad saves cannot flush the last
  good calibration.
- Savers in several processes (server, CLI) are serialised by an ``flock`` on
  a lock file in the same directory; readers need no lock.

The default directory is ``$SEAPOSE_CONFIG_DIR``, else
``$XDG_CONFIG_HOME/seapose``, else ``~/.config/seapose``.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import logging
import os
import re
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Generic, TypeVar

from calibration_store.schema import (
    CALIBRATION_SCHEMA,
    TAGMAP_SCHEMA,
    Calibration,
    CameraCalibration,
    Extrinsics,
    ImuCalibration,
    SchemaError,
    TagMap,
)
from core.files import atomic_write_bytes

log = logging.getLogger(__name__)

CALIBRATION_FILE = "calibration.json"
TAGMAP_FILE = "tagmap.json"
HISTORY_DIR = "history"
DEFAULT_MAX_HISTORY = 100  # entries kept per file; the oldest are pruned beyond this
DEFAULT_MAX_HISTORY_BYTES = 8 * 1024 * 1024  # and at most this much history per file (~3 kB an entry)
MAX_FILE_BYTES = 16 * 1024 * 1024  # refuse to parse anything larger (a calibration is ~2 kB)

T = TypeVar("T")

# history/<stem>-<seq>-<UTC time>.json: ordered by seq, not by the clock (a Pi has no RTC and may
# boot with a clock far off until NTP answers, so wall time alone could order entries wrongly).
_ENTRY_RE = re.compile(r"(?P<stem>[A-Za-z0-9_.-]+?)-(?P<seq>\d{6,})-(?P<ts>\d{8}T\d{6}\.\d{6}Z)")


class StoreError(Exception):
    """A save or restore could not be done; nothing on disk was changed."""


class UnknownEntryError(StoreError, LookupError):
    """``restore(entry_id)`` names no history entry of this store."""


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


def _json_error_message(exc: json.JSONDecodeError, data: bytes) -> str:
    if exc.pos >= len(data.rstrip()):
        return f"truncated or incomplete JSON (ends at line {exc.lineno} column {exc.colno}: {exc.msg})"
    return f"invalid JSON at line {exc.lineno} column {exc.colno}: {exc.msg}"


class JsonDocumentStore(Generic[T]):
    """One JSON document on disk with atomic save, history and restore.

    Subclasses say how to parse, dump, default and summarise the document:
    ``CalibrationStore`` and ``TagMapStore``.

    Parameters
    ----------
    path : Path
        The document (e.g. ``~/.config/seapose/calibration.json``).
    max_history : int or None
        History entries kept; the oldest are pruned beyond it. None keeps all.
    max_history_bytes : int or None
        Most bytes of history kept (the oldest entries are pruned beyond it). None: no limit.
    """

    kind = "document"

    def __init__(self, path: Path, *, max_history: int | None = DEFAULT_MAX_HISTORY,
                 max_history_bytes: int | None = DEFAULT_MAX_HISTORY_BYTES):
        self.path = Path(path).expanduser()
        if max_history is not None and max_history < 0:
            raise ValueError(f"max_history must be >= 0 or None, got {max_history}")
        if max_history_bytes is not None and max_history_bytes < 0:
            raise ValueError(f"max_history_bytes must be >= 0 or None, got {max_history_bytes}")
        self.max_history = max_history
        self.max_history_bytes = max_history_bytes

    # -- per-document behaviour (subclasses) ---------------------------------------------
    def parse(self, obj) -> T:
        """JSON object -> value; raises SchemaError naming the field."""
        raise NotImplementedError

    def dump(self, value: T) -> dict | list:
        raise NotImplementedError

    def default(self) -> T:
        raise NotImplementedError

    def summary(self, value: T) -> str:
        raise NotImplementedError

    def missing_parts(self, obj) -> tuple[str, ...]:
        """Parts a parsed JSON document (or None: no usable file) leaves to the defaults."""
        return ()

    def prepare(self, value: T) -> T:
        """Called on each ``save`` before writing (e.g. stamp ``saved_at``)."""
        return value

    def _check_type(self, value) -> None:
        raise NotImplementedError

    # -- paths ---------------------------------------------------------------------------
    @property
    def history_dir(self) -> Path:
        return self.path.parent / HISTORY_DIR

    @property
    def _lock_path(self) -> Path:
        return self.path.parent / f".{self.path.name}.lock"

    @property
    def _stem(self) -> str:
        return self.path.stem or "document"

    @property
    def _pin_path(self) -> Path:
        """Holds the SHA-256 of the last file saved with ``pin=True`` (a calibration procedure's)."""
        return self.path.parent / f".{self.path.name}.pinned"

    # -- reading -------------------------------------------------------------------------
    def decode(self, data: bytes) -> T:
        """Bytes of a file -> value, or SchemaError naming the field (``(json)`` for syntax)."""
        return self._decode(data)[0]

    def _decode(self, data: bytes) -> tuple[T, object]:
        if not data.strip():
            raise SchemaError("(document)", "file is empty")
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise SchemaError("(document)", f"not UTF-8 text (byte {exc.start})") from None
        try:
            obj = json.loads(text)
        except json.JSONDecodeError as exc:
            raise SchemaError("(json)", _json_error_message(exc, data)) from None
        except RecursionError:
            raise SchemaError("(json)", "nested too deeply") from None
        try:
            return self.parse(obj), obj
        except SchemaError:
            raise
        except (KeyError, TypeError, ValueError, IndexError, AttributeError, RecursionError) as exc:
            # the schema should name every problem; anything it misses still gets a clear refusal
            raise SchemaError("(document)", f"not a valid {self.kind}: {type(exc).__name__}: {exc}") from None

    def load(self) -> LoadResult[T]:
        """Read the file; never raises on a missing, unreadable or invalid file.

        Returns
        -------
        LoadResult
            ``ok=False`` with ``error`` (naming the field) and the defaults when
            the file is refused; the file itself is not touched.
        """
        name = self.path.name
        try:
            size = self.path.stat().st_size
            if size > MAX_FILE_BYTES:
                raise SchemaError("(document)", f"file is {size} bytes, more than a {self.kind} can be")
            data = self.path.read_bytes()
        except FileNotFoundError:
            log.info("no %s at %s; using defaults", name, self.path)
            return LoadResult(self.default(), True, None, self.path, exists=False,
                              missing=self.missing_parts(None))
        except SchemaError as exc:
            return self._refused(exc.field, str(exc))
        except OSError as exc:
            log.error("cannot read %s: %s", self.path, exc)
            return self._refused("(file)", f"cannot read: {exc.strerror or exc}")
        try:
            value, obj = self._decode(data)
        except SchemaError as exc:
            return self._refused(exc.field, str(exc))
        legacy = isinstance(value, Calibration) and data.lstrip().startswith(b"[")
        if legacy:
            log.warning("%s is Adafruit's legacy offsets list; the next save rewrites it as %s",
                        self.path, CALIBRATION_SCHEMA)
        return LoadResult(value, True, None, self.path, exists=True, legacy=legacy,
                          missing=self.missing_parts(obj))

    def _refused(self, field_name: str, problem: str) -> LoadResult[T]:
        msg = (f"{self.path.name} refused: {problem} (file {self.path} left untouched; "
               f"using defaults)")
        log.error("%s", msg)
        return LoadResult(self.default(), False, msg, self.path, exists=True, error_field=field_name,
                          missing=self.missing_parts(None))

    # -- writing -------------------------------------------------------------------------
    @contextmanager
    def _locked(self) -> Iterator[None]:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self._lock_path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            yield
        finally:
            os.close(fd)  # closing releases the flock (also when the process dies)

    def encode(self, value: T) -> bytes:
        """Value -> the file's bytes (indented JSON, trailing newline), checked to load back."""
        self._check_type(value)
        obj = self.dump(value)
        try:
            text = json.dumps(obj, indent=2, allow_nan=False)
        except ValueError as exc:
            raise SchemaError("(document)", f"cannot be written as JSON: {exc}") from None
        data = (text + "\n").encode("utf-8")
        self.decode(data)  # what we write must load: refuse before touching the disk
        return data

    def save(self, value: T, *, pin: bool = False) -> Path:
        """Validate and write ``value`` atomically; the replaced file goes to ``history/``.

        Parameters
        ----------
        value : Calibration or TagMap
        pin : bool
            This is a calibration procedure's result: its copy in history is never pruned
            until another pinned save replaces it.

        Returns
        -------
        Path
            The file written.

        Raises
        ------
        SchemaError
            ``value`` does not validate; nothing was written.
        OSError
            The directory cannot be written; the old file is still in place.
        """
        self.save_value(value, pin=pin)
        return self.path

    def save_value(self, value: T, *, pin: bool = False) -> T:
        """``save``, returning the value as written (e.g. with its ``saved_at`` stamp)."""
        self._check_type(value)
        prepared = self.prepare(value)
        data = self.encode(prepared)
        with self._locked():
            self._write_locked(data, pin=pin)
        log.info("saved %s (%s)", self.path, self.summary(prepared))
        return prepared

    def _write_locked(self, data: bytes, *, pin: bool = False) -> None:
        self._remove_stale_temps()
        try:
            previous = self.path.read_bytes()
        except FileNotFoundError:
            previous = None
        if previous is not None:
            self._archive_locked(previous)
        atomic_write_bytes(self.path, data)
        if pin:
            atomic_write_bytes(self._pin_path, hashlib.sha256(data).hexdigest().encode())
        self._prune_locked(in_force=data)

    def _remove_stale_temps(self) -> None:
        """Temp files left by a saver that was killed (we hold the lock: nobody else writes)."""
        for d in (self.path.parent, self.history_dir):
            try:
                names = os.listdir(d)
            except FileNotFoundError:
                continue
            for n in names:
                if n.endswith(".tmp") and n.startswith("." + (self.path.name if d == self.path.parent
                                                               else self._stem + "-")):
                    try:
                        os.unlink(d / n)
                        log.debug("removed stale temp file %s", d / n)
                    except FileNotFoundError:
                        pass

    def _archive_locked(self, previous: bytes) -> Path:
        hist = self.history_dir
        hist.mkdir(parents=True, exist_ok=True)
        files = self._entry_files()
        seq = _entry_sort_key(files[-1][0])[0] + 1 if files else 1
        stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S.%fZ")
        return atomic_write_bytes(hist / f"{self._stem}-{seq:06d}-{stamp}.json", previous)

    def _entry_files(self) -> list[tuple[str, Path]]:
        try:
            names = os.listdir(self.history_dir)
        except FileNotFoundError:
            return []
        out = []
        for n in names:
            if not n.endswith(".json"):
                continue
            m = _ENTRY_RE.fullmatch(n[:-5])
            if m and m.group("stem") == self._stem:
                out.append((n[:-5], self.history_dir / n))
        out.sort(key=lambda e: _entry_sort_key(e[0]))
        return out

    def _prune_locked(self, in_force: bytes | None = None) -> None:
        """Drop the oldest entries beyond ``max_history`` or ``max_history_bytes``, never the newest
        copy of the file in force nor of the last pinned (procedure's) save."""
        if self.max_history is None and self.max_history_bytes is None:
            return
        files = self._entry_files()
        sizes, digests = [], []
        for _, p in files:
            try:
                data = p.read_bytes()
            except OSError:
                data = b""
            sizes.append(len(data))
            digests.append(hashlib.sha256(data).hexdigest())
        keep_digests = set()
        if in_force is not None:
            keep_digests.add(hashlib.sha256(in_force).hexdigest())
        try:
            keep_digests.add(self._pin_path.read_text(encoding="ascii").strip())
        except (OSError, UnicodeDecodeError):
            pass
        protected = set()
        for d in keep_digests:  # the newest entry of each protected content
            idx = [i for i, di in enumerate(digests) if di == d]
            if idx:
                protected.add(idx[-1])
        count, total = len(files), sum(sizes)
        for i, (_, p) in enumerate(files):
            over_count = self.max_history is not None and count > self.max_history
            over_bytes = self.max_history_bytes is not None and total > self.max_history_bytes
            if not (over_count or over_bytes):
                break
            if i in protected:
                continue
            try:
                p.unlink()
            except FileNotFoundError:
                pass
            count -= 1
            total -= sizes[i]

    # -- history -------------------------------------------------------------------------
    def history(self) -> list[HistoryEntry]:
        """Previous versions, newest (most recently replaced) first, with the time and a summary."""
        entries = []
        for entry_id, p in reversed(self._entry_files()):
            try:
                data = p.read_bytes()
            except OSError as exc:
                log.warning("cannot read history entry %s: %s", p, exc)
                continue
            m = _ENTRY_RE.fullmatch(entry_id)
            ts = datetime.strptime(m.group("ts"), "%Y%m%dT%H%M%S.%fZ").replace(tzinfo=UTC)
            try:
                value = self.decode(data)
                summary, valid = self.summary(value), True
                saved_at = getattr(value, "saved_at", None)
            except SchemaError as exc:
                summary, valid, saved_at = f"invalid: {exc}", False, None
            entries.append(HistoryEntry(entry_id, ts.isoformat(timespec="milliseconds"), saved_at,
                                        summary, valid, p, len(data)))
        return entries

    def restore(self, entry_id: str) -> Path:
        """Put history entry ``entry_id`` back in force (the current file goes to history first).

        The entry's bytes are written as they are (its own ``saved_at`` is kept),
        so a restore can itself be undone by restoring the entry it created.

        Raises
        ------
        UnknownEntryError
            No such entry.
        StoreError
            The entry does not validate (it is kept; nothing changes).
        """
        m = _ENTRY_RE.fullmatch(entry_id) if isinstance(entry_id, str) else None
        if m is None or m.group("stem") != self._stem:
            raise UnknownEntryError(f"no history entry {entry_id!r} for {self.path.name}")
        p = self.history_dir / f"{entry_id}.json"
        with self._locked():
            try:
                data = p.read_bytes()
            except FileNotFoundError:
                raise UnknownEntryError(f"no history entry {entry_id!r} for {self.path.name}") from None
            try:
                self.decode(data)
            except SchemaError as exc:
                raise StoreError(f"history entry {entry_id} cannot be restored: {exc}") from None
            self._write_locked(data)
        log.info("restored %s from history entry %s", self.path, entry_id)
        return self.path


def _entry_sort_key(entry_id: str) -> tuple[int, str]:
    m = _ENTRY_RE.fullmatch(entry_id)
    return (int(m.group("seq")), m.group("ts")) if m else (0, "")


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
    "CALIBRATION_FILE", "CALIBRATION_SCHEMA", "TAGMAP_FILE", "TAGMAP_SCHEMA", "CalibrationStore",
    "HistoryEntry", "JsonDocumentStore", "LoadResult", "StoreError", "TagMapStore", "UnknownEntryError",
    "default_config_dir", "load_calibration", "load_tagmap", "summarize_calibration",
    "summarize_tagmap",
]
