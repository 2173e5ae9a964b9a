"""The dashboard's survey workflow: a survey recording with live per-tag guidance, a background
solve with progress, and the result held for review until it is accepted or discarded.

States of a ``SurveySession`` (``state``):

- ``idle``: nothing recorded yet (or the last result was accepted);
- ``recording``: a survey recording runs (through ``Runtime.start_recording``, the path of
  ``POST /recordings``), and ``SurveyGuidance`` counts each tag's views from the live frames;
- ``recorded``: the recording is finished and can be solved (also after a discard);
- ``solving``: ``app.commands.survey.read_frames`` and ``fusion.survey.survey`` run in a child process
  (watched by a thread) with progress;
- ``solved``: a result waits for accept or discard;
- ``failed``: the last solve failed (its error is kept); the recording can be solved again.

The guidance (``SurveyGuidance``, its thresholds) is in ``app.survey_guidance``.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import queue
import threading
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from app.survey_guidance import SurveyGuidance
from calibration_store.schema import TagMap
from fusion.survey import SurveyOptions

log = logging.getLogger(__name__)

# Overall progress 0..1 from the stages' own (done, total): reading and detecting is the long part
# on a Pi, then the solver's stages (a refusal round restarts the passes: progress never falls).
_STAGES = (("detect tags", 0.0, 0.45), ("initialise cameras", 0.45, 0.5),
           ("adjust (pass 1 of 2)", 0.5, 0.75), ("adjust (pass 2 of 2)", 0.75, 1.0))


class SurveyConflict(RuntimeError):
    """The call does not fit the session's state (answered 409 with this message)."""


def _pose_view(pose) -> dict:
    return {"position": [float(v) for v in pose.t], "orientation_wxyz": pose.to_dict()["orientation_wxyz"]}


def result_view(result, prior: TagMap) -> dict:
    """The review table of a ``fusion.survey.SurveyResult``: per tag its prior and surveyed pose,
    1-sigma, moved distance and turn against the prior, status; refused tags with the reason."""
    rep = result.report
    surveyed = result.tagmap.by_id()
    prior_by = prior.by_id()
    tags = []
    for t in rep["tags"]:
        tid = t["id"]
        row = {"id": tid, "status": t["status"], "mapped": t["mapped"], "anchor": t["anchor"],
               "frames_adjusted": t["frames_adjusted"], "reason": t.get("reason"),
               "prior": _pose_view(prior_by[tid].T_world_tag) if tid in prior_by else None,
               "surveyed": None, "sigma_position_m": t.get("sigma_position_m"),
               "sigma_orientation_rad": t.get("sigma_orientation_rad"),
               "viewing_spread_deg": t.get("viewing_spread_deg"),
               "reprojection_rms_px": t.get("reprojection_rms_px"),
               "moved_m": t.get("moved_m"), "turned_deg": t.get("turned_deg"), "moved": bool(t.get("moved"))}
        if t["status"] in ("surveyed", "anchor") and tid in surveyed:
            row["surveyed"] = _pose_view(surveyed[tid].T_world_tag)
        tags.append(row)
    return {"tags": tags, "refused": rep["refused"], "moved": rep["moved"], "anchors": rep["anchors"],
            "gauge": rep["gauge"], "frames_adjusted": rep["frames_adjusted"],
            "reprojection_rms_px_before": rep["reprojection_rms_px_before"],
            "reprojection_rms_px_after": rep["reprojection_rms_px_after"],
            "solve_s": rep["wall_s"], "tagmap": result.tagmap.to_dict()}


def review_items(result, prior: TagMap) -> list[dict]:
    """The 3D view's survey review (``app.outputs.viz3d.survey_primitives``'s input): per tag its
    prior and surveyed pose, the world-frame position covariance and whether it moved."""
    surveyed = result.tagmap.by_id()
    prior_by = prior.by_id()
    items = []
    for t in result.report["tags"]:
        tid = t["id"]
        s = surveyed.get(tid) if t["status"] in ("surveyed", "anchor") else None
        p = prior_by.get(tid)
        if s is None and p is None:
            continue
        cov = result.covariance.get(tid)
        items.append({"id": tid, "size": (s or p).size, "prior": None if p is None else p.T_world_tag,
                      "surveyed": None if s is None else s.T_world_tag,
                      "cov_position": None if cov is None else np.asarray(cov)[3:, 3:],
                      "moved": bool(t.get("moved"))})
    return items


class SurveySession:
    """One survey at a time on a running ``app.runtime.Runtime`` (see the module docstring).

    Parameters
    ----------
    runtime : app.runtime.Runtime
    folder : Path
        Where survey recordings are written (the recordings folder: they are listed there too).
    options : SurveyOptions, optional
        The solver's options (and so the guidance's thresholds).
    """

    def __init__(self, runtime, folder: Path, options: SurveyOptions | None = None):
        self.runtime = runtime
        self.folder = Path(folder)
        self.options = options or SurveyOptions()
        self._lock = threading.RLock()  # status() is also answered from inside solve()
        self.state = "idle"
        self.path: Path | None = None
        self.guidance: SurveyGuidance | None = None
        self._thread: threading.Thread | None = None
        self._progress = 0.0
        self._stage: str | None = None
        self._error: str | None = None
        self._result = None  # (SurveyResult, prior TagMap)
        self._view: dict | None = None
        self._last_guidance: dict | None = None
        self._accepted: dict | None = None
        self._anchors: list[int] = []
        self._started_solve: float | None = None
        self.map_at_start: TagMap | None = None
        self._proc = None  # the solve's child process while it runs

    # -- recording ------------------------------------------------------------------------------
    def start(self) -> dict:
        """Start a survey recording (SurveyConflict if a recording or a solve runs)."""
        with self._lock:
            self._sync_locked()
            if self.state == "solving":
                raise SurveyConflict("a survey solve is running; wait for it")
            st = self.runtime.recording_status()
            if st is not None and st.get("state") == "recording":
                raise SurveyConflict("a recording is already running; stop it first")
            self.folder.mkdir(parents=True, exist_ok=True)
            path = self.folder / datetime.now(UTC).strftime("survey-%Y%m%d-%H%M%S.mcap")
            n = 1
            while path.exists():
                path = self.folder / datetime.now(UTC).strftime(f"survey-%Y%m%d-%H%M%S-{n}.mcap")
                n += 1
            guidance = SurveyGuidance(self.options)
            from drivers.recording.writer import RecorderError

            try:
                status = self.runtime.start_recording(path)
            except RecorderError:
                raise  # the recorder could not start (disk space, the file): the caller says which
            except RuntimeError as exc:  # one recording at a time (the runtime's lock decides)
                raise SurveyConflict(str(exc)) from None
            self.runtime.add_output(guidance)
            self.guidance, self.path = guidance, path
            self.map_at_start = self.runtime.tagmap  # accept checks that nobody changed it since
            self.state = "recording"
            self._result = self._view = self._error = self._last_guidance = None
            self._accepted = None
            self._progress, self._stage = 0.0, None
            log.info("survey recording started: %s", path)
            return status

    def stop(self) -> dict:
        """Stop the survey recording (SurveyConflict when none runs)."""
        with self._lock:
            self._sync_locked()
            if self.state != "recording":
                raise SurveyConflict("no survey recording is running")
            status = self.runtime.stop_recording()
            self._end_recording_locked()
            return status or {}

    def _end_recording_locked(self) -> None:
        if self.guidance is not None:
            self.runtime.remove_output(self.guidance)
            self._last_guidance = self.guidance.snapshot()
            self.guidance = None
        self.state = "recorded"

    def _sync_locked(self) -> None:
        """A survey recording stopped elsewhere (DELETE /recordings/current, disk full) is finished."""
        if self.state != "recording":
            return
        st = self.runtime.recording_status()
        if st is None or st.get("state") != "recording" or Path(st.get("path", "")) != self.path:
            self._end_recording_locked()

    # -- solving --------------------------------------------------------------------------------
    def solve(self, anchors: list[int]) -> dict:
        """Start the bundle adjustment of the finished recording on a thread."""
        from fusion.survey import check_anchors

        with self._lock:
            self._sync_locked()
            if self.state == "recording":
                raise SurveyConflict("the survey is still recording; stop it first")
            if self.state == "solving":
                raise SurveyConflict("a survey solve is already running")
            if self.state == "solved":
                raise SurveyConflict("a survey result waits for review: accept or discard it first")
            if self.path is None or self.state == "idle":
                raise SurveyConflict("no survey recording to solve: start and stop one first")
            from drivers.recording.format import RecordingError
            from drivers.recording.reader import Recording

            try:
                rec = Recording(self.path)
            except (RecordingError, ValueError, OSError) as exc:
                raise SurveyConflict(f"the survey recording cannot be read: {exc}") from None
            try:
                check_anchors(rec.tagmap, anchors)
            except ValueError as exc:
                rec.close()
                raise SurveyConflict(str(exc)) from None
            self.state = "solving"
            self._progress, self._stage, self._error = 0.0, "detect tags", None
            self._anchors = list(anchors)
            self._started_solve = time.monotonic()
            prior = rec.tagmap
            rec.close()
            self._thread = threading.Thread(target=self._solve, args=(prior, list(anchors)), daemon=True,
                                            name="survey-solve")
            self._thread.start()
            return self.status()

    def _tick(self, stage: str, done: int, total: int) -> None:
        lo, hi = next(((a, b) for s, a, b in _STAGES if s == stage), (None, None))
        if lo is None:
            return
        frac = 0.0 if total <= 0 else min(1.0, max(0.0, done / total))
        with self._lock:
            self._stage = stage
            self._progress = max(self._progress, lo + (hi - lo) * frac)

    def _solve(self, prior: TagMap, anchors: list[int]) -> None:
        """Watch the solve's child process: its progress messages, then its result or error."""
        ctx = multiprocessing.get_context("spawn")  # never fork a process that runs threads
        q = ctx.Queue()
        proc = ctx.Process(target=_solve_child, args=(str(self.path), anchors, self.options, q), daemon=True,
                           name="seapose-survey")
        try:
            proc.start()
        except OSError as exc:
            self._fail(f"cannot start the solve process: {exc}")
            return
        with self._lock:
            self._proc = proc
        result = error = None
        while result is None and error is None:
            try:
                msg = q.get(timeout=1.0)
            except queue.Empty:
                if not proc.is_alive():  # it died without a word (killed, out of memory)
                    error = f"the solve process exited with code {proc.exitcode}"
                continue
            if msg[0] == "progress":
                self._tick(*msg[1:])
            elif msg[0] == "result":
                result = msg[1]
            else:
                error = msg[1]
        proc.join(5.0)
        with self._lock:
            self._proc = None
        if error is not None:
            self._fail(error)
            return
        view = result_view(result, prior)
        self._show_3d(review_items(result, prior))
        with self._lock:
            self._result = (result, prior)
            self._view = view
            self._progress, self._stage = 1.0, "done"
            self.state = "solved"
        log.info("survey solved: %d tags surveyed, %d refused, %d moved",
                 sum(1 for t in view["tags"] if t["status"] == "surveyed"), len(view["refused"]),
                 len(view["moved"]))

    def _views_3d(self) -> list:
        """The runtime's 3D view outputs (``app.outputs.viz3d.Viz3D``; none without one)."""
        return [o for o in self.runtime.outputs if callable(getattr(o, "show_survey", None))]

    def _show_3d(self, items: list[dict] | None) -> None:
        for viz in self._views_3d():
            try:
                viz.show_survey(items) if items else viz.clear_survey()
            except Exception:  # noqa: BLE001 - the 3D view is a review aid; the table has it all
                log.exception("3D view: cannot show the survey")

    def _fail(self, error: str) -> None:
        log.warning("survey solve failed: %s", error)
        with self._lock:
            self._error = error
            self.state = "failed"

    # -- review ---------------------------------------------------------------------------------
    def take_result(self):
        """(SurveyResult, the map in force when the survey started) of the solved survey
        (SurveyConflict when there is none)."""
        with self._lock:
            if self.state != "solved" or self._result is None:
                raise SurveyConflict("no survey result to accept: solve a survey recording first")
            return self._result[0], self.map_at_start

    def accepted(self, saved_to: str | None) -> None:
        """The result was put in force: the session is idle again."""
        with self._lock:
            self._accepted = {"recording": None if self.path is None else self.path.name,
                              "saved_to": saved_to, "at": datetime.now(UTC).isoformat(timespec="seconds")}
            self._result = self._view = None
            self.state = "idle"
        self._show_3d(None)

    def discard(self) -> None:
        """Drop the result; the recording stays and can be solved again."""
        with self._lock:
            if self.state != "solved":
                raise SurveyConflict("no survey result to discard")
            self._result = self._view = None
            self.state = "recorded"
        self._show_3d(None)

    def status(self) -> dict:
        """The job state, the live guidance while recording (the last one after), progress, result."""
        with self._lock:
            self._sync_locked()
            guidance = self.guidance.snapshot() if self.guidance is not None else self._last_guidance
            body = {"state": self.state, "recording": None if self.path is None else self.path.name,
                    "guidance": guidance,
                    "progress": round(self._progress, 4) if self.state in ("solving", "solved") else None,
                    "stage": self._stage if self.state == "solving" else None,
                    "elapsed_s": (round(time.monotonic() - self._started_solve, 1)
                                  if self.state == "solving" and self._started_solve else None),
                    "anchors": self._anchors, "error": self._error, "result": self._view,
                    "accepted": self._accepted}
        if body["state"] == "recording":
            body["recorder"] = self.runtime.recording_status()
        return body

    def close(self, timeout: float = 5.0) -> None:
        """Server shutdown: a survey recording is stopped, a running solve killed."""
        with self._lock:
            if self.state == "recording":
                self.runtime.stop_recording()
                self._end_recording_locked()
            proc = self._proc
        if proc is not None and proc.is_alive():
            proc.kill()
        t = self._thread
        if t is not None and t.is_alive():
            t.join(timeout)


def _solve_child(path: str, anchors: list[int], options: SurveyOptions, q) -> None:
    """In the solve's child process: read and detect the recording, adjust, send the result.

    A process, not a thread of the server: the solve is pure Python and numpy for tens of seconds,
    and on the server's threads it took the GIL from the pipeline (frames fell from 10.7 to 7 a
    second on the survey scenario) and changed the BLAS thread count under the filter's own
    linear algebra (``threadpool_limits`` is process-wide); a crash here cannot take the server down.
    """
    try:
        os.nice(10)  # below the server and the recorder: on a busy host the pipeline goes first
    except OSError:
        pass
    from app.commands.survey import read_frames
    from drivers.recording.reader import Recording
    from fusion.survey import SurveyError, survey

    def progress(stage: str, done: int, total: int) -> None:
        q.put(("progress", stage, int(done), int(total)))

    try:
        rec = Recording(path)
        try:
            frames, _ = read_frames(rec, max_frames=options.max_frames, progress=progress)
        finally:
            rec.close()
        result = survey(frames, rec.tagmap, rec.calibration.camera, anchors=anchors, options=options,
                        progress=progress)
    except SurveyError as exc:
        q.put(("error", str(exc)))
        return
    except Exception as exc:  # noqa: BLE001 - reported to the page as the solve's error
        log.exception("survey solve failed")
        q.put(("error", f"{type(exc).__name__}: {exc}"))
        return
    q.put(("result", result))
