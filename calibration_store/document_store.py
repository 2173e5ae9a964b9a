"""One JSON document on disk with atomic writes, a history folder and restore: the machinery of
``calibration_store.store``'s ``CalibrationStore`` and ``TagMapStore``.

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
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import logging
import os
import re
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import UTC, datetime
from pathlib import Path
from typing import Generic, TypeVar

from calibration_store.results import HistoryEntry, LoadResult, StoreError, UnknownEntryError
from calibration_store.schema import CALIBRATION_SCHEMA, Calibration, SchemaError
from core.files import atomic_write_bytes

log = logging.getLogger(__name__)

HISTORY_DIR = "history"
DEFAULT_MAX_HISTORY = 100  # entries kept per file; the oldest are pruned beyond this
DEFAULT_MAX_HISTORY_BYTES = 8 * 1024 * 1024  # and at most this much history per file (~3 kB an entry)
MAX_FILE_BYTES = 16 * 1024 * 1024  # refuse to parse anything larger (a calibration is ~2 kB)

T = TypeVar("T")

# history/<stem>-<seq>-<UTC time>.json: ordered by seq, not by the clock (a Pi has no RTC and may
# boot with a clock far off until NTP answers, so wall time alone could order entries wrongly).
_ENTRY_RE = re.compile(r"(?P<stem>[A-Za-z0-9_.-]+?)-(?P<seq>\d{6,})-(?P<ts>\d{8}T\d{6}\.\d{6}Z)")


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
