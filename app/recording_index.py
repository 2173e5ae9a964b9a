"""The recordings folder's listing from a kept index, so ``GET /recordings`` never re-reads a file.

Describing a recording that was cut short means reading all of it (it has no MCAP summary):
with a few large files and parallel listings that stalled the whole API. Here a file is
described once: when a recording stops, from the recorder's own counts (no read at all); a
file found in the folder (at start, or copied in later) by one background thread, one file
at a time, in a child process at a lower CPU priority (reading a large file costs CPU; in
the server's own process its GIL would slow every request). Entries are keyed by (size, mtime, inode), so a
file that changes is described again, once. The index is kept in ``.seapose-index.json`` in
the folder (atomic writes), so a restart does not read the files again either. A listing is
a ``scandir`` and a dictionary lookup per file; an entry still waiting for its description
says ``"pending": true``.
"""

from __future__ import annotations

import json
import logging
import os
import queue
import subprocess
import sys
import threading
from collections.abc import Callable
from pathlib import Path

log = logging.getLogger(__name__)

INDEX_FILE = ".seapose-index.json"
_SCHEMA = "seapose.recording-index/1"
DESCRIBE_TIMEOUT_S = 1800.0  # a child still reading one file after this is stopped
_CHILD_NICE = 10  # the describer yields the CPU to the server and its pipeline


def _key(st: os.stat_result) -> list[int]:
    return [int(st.st_size), int(st.st_mtime_ns), int(st.st_ino)]


def _default_describe(path: Path) -> dict:
    from drivers.recording.reader import describe_recording

    return describe_recording(path)


class RecordingIndex:
    """Cached descriptions of the ``*.mcap`` files of one folder.

    Parameters
    ----------
    folder : Path
        The recordings folder.
    describe : callable, optional
        ``path -> {"name", "bytes", "duration_s", "channels", "complete", "error"}`` (default
        ``drivers.recording.reader.describe_recording``, run in a child process); runs only in the
        background thread.
    persist : bool
        Keep the index in ``folder/.seapose-index.json``.
    """

    def __init__(self, folder: Path, *, describe: Callable[[Path], dict] | None = None, persist: bool = True):
        self.folder = Path(folder)
        self._describe = describe
        self._child: subprocess.Popen | None = None
        self._persist = persist
        self._lock = threading.Lock()
        self._entries: dict[str, dict] = {}  # name -> {"key": [...], "info": {...}}
        self._queued: set[str] = set()
        self._queue: queue.Queue = queue.Queue()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.described = 0  # files read so far (for tests and status)
        self._load()

    # -- persistence --------------------------------------------------------------------------
    @property
    def index_path(self) -> Path:
        return self.folder / INDEX_FILE

    def _load(self) -> None:
        if not self._persist:
            return
        try:
            doc = json.loads(self.index_path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            return
        except (OSError, ValueError) as exc:
            log.warning("recordings index %s unreadable (%s); describing the files again",
                        self.index_path, exc)
            return
        if (not isinstance(doc, dict) or doc.get("schema") != _SCHEMA
                or not isinstance(doc.get("entries"), dict)):
            return
        for name, e in doc["entries"].items():
            if isinstance(e, dict) and isinstance(e.get("key"), list) and isinstance(e.get("info"), dict):
                self._entries[name] = {"key": e["key"], "info": e["info"]}

    def _save(self) -> None:
        if not self._persist:
            return
        with self._lock:
            doc = {"schema": _SCHEMA, "entries": dict(self._entries)}
        try:
            from core.files import atomic_write_bytes

            atomic_write_bytes(self.index_path, json.dumps(doc, separators=(",", ":")).encode())
        except OSError as exc:  # a listing still works from memory
            log.warning("cannot write the recordings index %s: %s", self.index_path, exc)

    # -- the background describer -------------------------------------------------------------
    def start(self) -> RecordingIndex:
        """Start the describer thread and queue every file the index does not know yet."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="recording-index", daemon=True)
            self._thread.start()
        self.scan(exclude=None)
        return self

    def stop(self) -> None:
        self._stop.set()
        self._queue.put(None)
        child = self._child
        if child is not None and child.poll() is None:
            child.kill()
        if self._thread is not None:
            self._thread.join(5)

    def _describe_file(self, path: Path) -> dict:
        if self._describe is not None:
            return self._describe(path)
        root = str(Path(__file__).resolve().parents[1])
        paths = (root, os.environ.get("PYTHONPATH"))
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in paths if p))
        child = subprocess.Popen([sys.executable, "-m", "app.recording_index", str(path)], env=env,
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        self._child = child
        try:
            out, err = child.communicate(timeout=DESCRIBE_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            child.kill()
            child.communicate()
            raise OSError(f"describing took more than {DESCRIBE_TIMEOUT_S:.0f} s") from None
        finally:
            self._child = None
        if child.returncode != 0:
            if self._stop.is_set():
                raise OSError("stopped")
            tail = err.decode(errors="replace").strip().splitlines()[-1:] or ["no message"]
            raise OSError(f"the describer failed ({child.returncode}): {tail[0]}")
        return json.loads(out)

    def _run(self) -> None:
        while not self._stop.is_set():
            name = self._queue.get()
            if name is None:
                continue
            path = self.folder / name
            try:
                st = os.lstat(path)
                info = self._describe_file(path)
            except OSError as exc:
                if self._stop.is_set():
                    break
                info = {"name": name, "bytes": None, "duration_s": None, "channels": {}, "complete": False,
                        "error": str(exc)}
                st = None
            except Exception as exc:  # noqa: BLE001 - one odd file must not stop the listing
                log.exception("describing %s", path)
                info = {"name": name, "bytes": None, "duration_s": None, "channels": {}, "complete": False,
                        "error": f"{type(exc).__name__}: {exc}"}
                st = None
            self.described += 1
            with self._lock:
                self._queued.discard(name)
                if st is not None:
                    self._entries[name] = {"key": _key(st), "info": info}
            self._save()

    # -- API ----------------------------------------------------------------------------------
    def put(self, path: Path, info: dict) -> None:
        """Record ``info`` for ``path`` as it is now (the recorder's figures at stop)."""
        path = Path(path)
        try:
            st = os.lstat(path)
        except OSError:
            return
        with self._lock:
            self._entries[path.name] = {"key": _key(st), "info": dict(info, name=path.name, bytes=st.st_size)}
        self._save()

    def scan(self, exclude: Path | None) -> list[dict]:
        """The folder's recordings (sorted by name) from the index; unknown or changed files are
        queued for the background thread and listed as ``pending``. ``exclude``: the file being
        recorded (its figures come from the recorder)."""
        items = []
        try:
            entries = sorted(os.scandir(self.folder), key=lambda e: e.name)
        except FileNotFoundError:
            return []
        for de in entries:
            if not de.name.endswith(".mcap") or (exclude is not None and de.name == exclude.name):
                continue
            try:
                if not de.is_file(follow_symlinks=False):
                    continue  # a symbolic link or folder named *.mcap is not ours to read
                st = de.stat(follow_symlinks=False)
            except OSError:
                continue
            key = _key(st)
            with self._lock:
                e = self._entries.get(de.name)
                if e is not None and e["key"] == key:
                    items.append(dict(e["info"], pending=False))
                    continue
                if de.name not in self._queued:
                    self._queued.add(de.name)
                    self._queue.put(de.name)
            items.append({"name": de.name, "bytes": st.st_size, "duration_s": None, "channels": {},
                          "complete": None, "error": None, "pending": True})
        with self._lock:  # forget files that are gone
            names = {i["name"] for i in items} | ({exclude.name} if exclude is not None else set())
            gone = [n for n in self._entries if n not in names]
            for n in gone:
                del self._entries[n]
        if gone:
            self._save()
        return items


def main(argv: list[str]) -> int:
    """``python -m app.recording_index FILE``: print the description of FILE as JSON (the child)."""
    try:
        os.nice(_CHILD_NICE)
    except OSError:
        pass
    sys.stdout.write(json.dumps(_default_describe(Path(argv[0]))) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
