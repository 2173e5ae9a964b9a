"""Replay reports of finished recordings, made on demand in a background process, one at a time.

A report is what ``seapose replay FILE.mcap --report DIR`` makes (the same pipeline, the
same command): the JSON summary it prints last (counts, speed, filter state, accuracy
when the recording has ground truth) and the report's plots. It runs in a child
process, so the server's threads keep their CPU share and a crash cannot take the server
down; it is killed after ``timeout_s``. Each result is kept in ``DIR/report.json`` next to
the plots, so it is still there after a restart.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

log = logging.getLogger(__name__)

REPORTS_DIRNAME = ".reports"  # under the recordings folder; hidden, so never listed as a recording
RESULT_FILE = "report.json"


class ReportBusy(RuntimeError):
    """Another report is being made (one at a time: the Pi has four cores and a dive to record)."""


def reports_dir(recordings_dir: Path) -> Path:
    return Path(recordings_dir) / REPORTS_DIRNAME


class ReportJobs:
    """The report of each recording: made by ``start``, read by ``status``.

    Parameters
    ----------
    recordings_dir : Path
        Where the recordings are; reports go to ``recordings_dir/.reports/NAME/``.
    timeout_s : float
        A replay still running after this long is killed and reported as failed.
    command : list of str or None
        The replay command before its arguments (default: this Python's ``-m app replay``).
    """

    def __init__(self, recordings_dir: Path, *, timeout_s: float = 900.0, command: list[str] | None = None):
        self.root = reports_dir(recordings_dir)
        self.timeout_s = float(timeout_s)
        self.command = command or [sys.executable, "-m", "app", "replay"]
        self._lock = threading.Lock()
        self._running: dict | None = None  # {"name", "proc", "started", "thread"}

    def _dir(self, name: str) -> Path:
        return self.root / name

    def start(self, name: str, path: Path) -> dict:
        """Start the replay of ``path`` (recording ``name``); raises ReportBusy if one runs."""
        with self._lock:
            if self._running is not None:
                raise ReportBusy(f"a report of {self._running['name']} is being made; wait for it")
            out = self._dir(name)
            shutil.rmtree(out, ignore_errors=True)
            (out / "plots").mkdir(parents=True, exist_ok=True)
            cmd = [*self.command, str(path), "--report", str(out / "plots")]
            log.info("replay report of %s: %s", name, " ".join(cmd))
            # the child's output goes to files: a pipe nobody reads could fill and stall it
            stdout = open(out / "stdout.txt", "wb")  # noqa: SIM115 - closed by the watcher
            stderr = open(out / "stderr.txt", "wb")  # noqa: SIM115
            try:
                proc = subprocess.Popen(cmd, stdout=stdout, stderr=stderr, stdin=subprocess.DEVNULL,
                                        cwd=str(Path(__file__).resolve().parent.parent),
                                        preexec_fn=_lower_priority if os.name == "posix" else None)
            except OSError:
                stdout.close()
                stderr.close()
                raise
            job = {"name": name, "proc": proc, "started": time.time(), "files": (stdout, stderr)}
            job["thread"] = threading.Thread(target=self._watch, args=(job, out), daemon=True,
                                             name=f"report-{name}")
            self._running = job
            job["thread"].start()
            return self._running_status(job)

    def _watch(self, job: dict, out: Path) -> None:
        proc: subprocess.Popen = job["proc"]
        try:
            proc.wait(timeout=self.timeout_s)
            error = None if proc.returncode == 0 else f"replay exited with code {proc.returncode}"
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
            error = f"the replay took longer than {self.timeout_s:.0f} s and was stopped"
        finally:
            for fh in job["files"]:
                fh.close()
        result = {"name": job["name"], "state": "done" if error is None else "failed", "error": error,
                  "started_at": job["started"], "elapsed_s": round(time.time() - job["started"], 1),
                  "summary": None}
        if error is None:
            try:
                last = (out / "stdout.txt").read_text(encoding="utf-8").strip().splitlines()[-1]
                result["summary"] = json.loads(last)
            except (OSError, IndexError, ValueError) as exc:
                result.update(state="failed", error=f"the replay printed no summary: {exc}")
        if result["state"] == "failed":
            tail = _tail(out / "stderr.txt")
            if tail:
                result["error"] += f": {tail}"
            log.warning("replay report of %s failed: %s", job["name"], result["error"])
        try:
            (out / RESULT_FILE).write_text(json.dumps(result), encoding="utf-8")
        except OSError:
            log.exception("cannot write the report of %s", job["name"])
        with self._lock:
            self._running = None

    def _running_status(self, job: dict) -> dict:
        return {"name": job["name"], "state": "running", "started_at": job["started"],
                "elapsed_s": round(time.time() - job["started"], 1), "timeout_s": self.timeout_s,
                "summary": None, "error": None, "plots": []}

    def status(self, name: str) -> dict:
        """``state``: none, running, done or failed; with the summary and the plots' names when done."""
        with self._lock:
            job = self._running
            if job is not None and job["name"] == name:
                return self._running_status(job)
        out = self._dir(name)
        try:
            result = json.loads((out / RESULT_FILE).read_text(encoding="utf-8"))
        except FileNotFoundError:
            return {"name": name, "state": "none", "summary": None, "error": None, "plots": []}
        except (OSError, ValueError) as exc:
            return {"name": name, "state": "failed", "summary": None, "plots": [],
                    "error": f"the stored report cannot be read: {exc}"}
        result["plots"] = self.plots(name)
        return result

    def plots(self, name: str) -> list[str]:
        d = self._dir(name) / "plots"
        if not d.is_dir():
            return []
        return sorted(p.name for p in d.glob("*.png") if p.is_file() and not p.is_symlink())

    def plot_path(self, name: str, plot: str) -> Path | None:
        """The plot file, or None (the name is one ``plots`` lists: nothing else can be asked for)."""
        if plot not in self.plots(name):
            return None
        return self._dir(name) / "plots" / plot

    def busy(self) -> str | None:
        with self._lock:
            return None if self._running is None else self._running["name"]

    def forget(self, name: str) -> None:
        """Remove the report of a deleted recording (not while it is being made)."""
        with self._lock:
            if self._running is not None and self._running["name"] == name:
                raise ReportBusy(f"a report of {name} is being made; delete it once it is done")
            shutil.rmtree(self._dir(name), ignore_errors=True)

    def close(self) -> None:
        """Stop a running replay (server shutdown)."""
        with self._lock:
            job = self._running
        if job is not None and job["proc"].poll() is None:
            job["proc"].kill()


def _lower_priority() -> None:
    """In the child: below the server and the recorder, so a report never costs a live frame."""
    try:
        os.nice(10)
    except OSError:
        pass


def _tail(path: Path, n: int = 300) -> str:
    try:
        text = path.read_text(encoding="utf-8", errors="replace").strip()
    except OSError:
        return ""
    return text[-n:].splitlines()[-1] if text else ""
