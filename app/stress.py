"""`seapose bench --only stress`: the live server's pipeline under a busy CPU and a bad UART.

The scenario is first simulated into a recording (offline, no stress). The live path is then
the server's: a ``Runtime`` on the ``sim-uart`` source (the IMU of the simulated rig through
the BNO055 emulator in its own process, a pty and the real driver, stamped by its chip
clock), in real time, with the recording's frames replayed at real time as the camera (a
camera is hardware of its own: rendering the frames here would load the very CPU under
test), while

- ``burners`` processes spin on the CPU (a neighbour that takes every core it can get);
- the emulated chip stalls (``gaps_s``: it answers nothing for that long, an IMU gap);
- each UART transaction is delayed by a random latency (``jitter_s`` mean);
- the chip's oscillator is off by ``clock_error``.

Each frame is scored against the simulator's ground truth (carried by the frames) with the
filter's own covariance at the frame: position RMSE and max, NEES (3 dof), the share of
frames beyond the 3-sigma region, the largest error while the filter says ``tracking``, the
reinitialisations and why. The recording then goes through the replay path offline, as fast
as it goes, twice: as recorded, and with the IMU holes the injected stalls left in the live
stream cut out of it too. The second is the reference of the ratio (target: live within 1.5 x
replay): a hole in the IMU costs what physics says wherever it is processed (inside a tag
outage, a velocity error grows through it), so only the same holes leave the CPU's and the
live path's share in the ratio; the first ratio is reported beside it. The IMU stream
is scored too: the rate received, the gaps, and the stamping error against the emulator's true
sample times.
"""

from __future__ import annotations

import contextlib
import logging
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

_GAP_S = 0.025     # an IMU interval longer than this counts as a gap (2.5 chip periods)


@dataclass(frozen=True)
class StressOptions:
    """What the stress run does.

    Attributes
    ----------
    scenario : str
        Simulated scene (``tank``: tags on a pool floor, two 3-6 s outages in a loop).
    duration_s : float
        Length of the live run (real time) and of the replayed reference, s.
    seed : int
    burners : int
        CPU-burning neighbour processes during the live run.
    jitter_s : float
        Mean extra latency of each UART transaction (``Faults.jitter_s``), s.
    gaps_s : tuple of float
        IMU gaps (chip stalls) injected, spread evenly over the live run, s each.
    clock_error : float
        The emulated chip's oscillator error.
    stamping : str
        The live IMU source's stamping mode (``chip`` or ``arrival``, for a before/after).
    reader_process : bool
        The live IMU source in a process of its own (as ``serve`` runs it) or, False, as a
        thread of the server's interpreter (to measure what the GIL costs it).
    replay : bool
        Also run the offline reference.
    """

    scenario: str = "tank"
    duration_s: float = 50.0
    seed: int = 0
    burners: int = 2
    jitter_s: float = 0.001
    gaps_s: tuple[float, ...] = (0.05, 0.12, 0.3, 0.2)
    clock_error: float = 0.01
    stamping: str = "chip"
    reader_process: bool = True
    replay: bool = True


@dataclass
class _Scores:
    """Per-frame records of one run (live or replay); an ``app.outputs.base.Output``.

    ``reinit_reason`` is asked (rarely: at a reinitialisation) why the filter started again."""

    t_ns: list[int] = field(default_factory=list)
    err_m: list[float | None] = field(default_factory=list)
    nees: list[float | None] = field(default_factory=list)
    state: list[str | None] = field(default_factory=list)
    tags: list[bool] = field(default_factory=list)
    reinit_reasons: list[str] = field(default_factory=list)
    before_imu: int = 0
    n_imu: int = 0
    reinit_reason: Callable[[], str | None] = lambda: None
    name: str = "stress-scores"

    def start(self, context) -> None:
        pass

    def on_imu(self, sample) -> None:
        self.n_imu += 1

    def on_frame(self, frame, r) -> None:
        """Score one ``FrameResult`` with the filter's own state and covariance at the frame.

        Frames before the first IMU sample reached the pipeline (the chip still booting while
        the camera already runs) are counted, not scored."""
        if self.n_imu == 0:
            self.before_imu += 1
            return
        self.t_ns.append(int(r.t_ns))
        self.tags.append(r.tag_pose is not None)
        self.state.append(r.fused_state)
        if r.fused_T_world_cam is None or r.truth is None:
            self.err_m.append(None)
            self.nees.append(None)
        else:
            d = r.fused_T_world_cam.t - r.truth.t
            self.err_m.append(float(np.linalg.norm(d)))
            C = r.fused_cov_position
            try:
                self.nees.append(None if C is None else float(d @ np.linalg.solve(C, d)))
            except np.linalg.LinAlgError:
                self.nees.append(None)
        if getattr(r.update, "reason", None) == "reinitialized":
            self.reinit_reasons.append(str(self.reinit_reason()))

    def health(self) -> dict:
        return {"state": "running", "frames": len(self.t_ns)}

    def close(self) -> None:
        pass

    def summary(self) -> dict:
        # a frame whose NEES passes the chi-square(3) quantile at 0.9973 is "beyond 3 sigma",
        # as fusion.evaluation counts it
        from fusion.evaluation import CHI2_3_3SIGMA, outage_windows

        err = np.array([np.nan if e is None else e for e in self.err_m], float)
        nees = np.array([np.nan if v is None else v for v in self.nees], float)
        ok = np.isfinite(err)
        tracking = ok & np.array([s == "tracking" for s in self.state], bool)
        t = np.asarray(self.t_ns, np.int64)
        outages = []
        for i, j, dur in outage_windows(self.t_ns, np.asarray(self.tags, bool)):
            m = ok[i:j]
            outages.append({"start_s": round(float((t[i] - t[0]) * 1e-9), 2), "duration_s": round(dur, 2),
                            "fused_max_m": round(float(err[i:j][m].max()), 4) if m.any() else None})
        nv = nees[np.isfinite(nees)]
        return {
            "frames": len(self.t_ns),
            "frames_before_imu": self.before_imu,
            "frames_with_estimate": int(ok.sum()),
            "tags_in_view_fraction": round(float(np.mean(self.tags)), 3) if self.tags else None,
            "position_rmse_m": round(float(np.sqrt(np.mean(err[ok] ** 2))), 4) if ok.any() else None,
            "position_max_m": round(float(err[ok].max()), 4) if ok.any() else None,
            "nees_position_mean": round(float(nv.mean()), 3) if nv.size else None,
            "nees_position_median": round(float(np.median(nv)), 3) if nv.size else None,
            "beyond_3sigma_fraction": round(float(np.mean(nv > CHI2_3_3SIGMA)), 4) if nv.size else None,
            "max_error_while_tracking_m": round(float(err[tracking].max()), 4) if tracking.any() else None,
            "states": dict(Counter(s or "none" for s in self.state)),
            "reinit_count": len(self.reinit_reasons),
            "reinit_reasons": dict(Counter(self.reinit_reasons)),
            "outages": outages,
        }


class _TapRig:
    """A ``Rig`` that passes another's events through and keeps each IMU sample's stamp and
    register key (for the stamping error)."""

    def __init__(self, rig):
        self.rig = rig
        self.calibration = rig.calibration
        self.tagmap = rig.tagmap
        self.imu_t_ns: list[int] = []
        self.imu_keys: list[tuple[int, ...]] = []
        self.ended = threading.Event()

    def events(self):
        from core.samples import ImuSample
        from drivers.bno055.emulator import sample_key

        try:
            for ev in self.rig.events():
                if isinstance(ev, ImuSample):
                    self.imu_t_ns.append(int(ev.t_ns))
                    self.imu_keys.append(sample_key(ev))
                yield ev
        finally:
            self.ended.set()

    def status(self) -> dict:
        return self.rig.status()

    def close(self) -> None:
        self.rig.close()


def imu_stream_stats(t_ns: list[int]) -> dict:
    """Rate, gaps (intervals over 25 ms) and the longest interval of a stream of IMU stamps."""
    t = np.asarray(t_ns, np.int64)
    if t.size < 2:
        return {"samples": int(t.size), "rate_hz": None, "gaps": 0, "longest_gap_ms": None}
    d = np.diff(t) / 1e6
    big = np.argsort(d)[::-1][:8]
    return {"samples": int(t.size), "rate_hz": round(float((t.size - 1) / ((t[-1] - t[0]) * 1e-9)), 2),
            "gaps": int(np.sum(d > _GAP_S * 1e3)), "longest_gap_ms": round(float(d.max()), 1),
            "non_increasing": int(np.sum(d <= 0)),
            "largest_gaps": [{"at_s": round(float((t[i] - t[0]) * 1e-9), 2), "ms": round(float(d[i]), 1)}
                             for i in sorted(big) if d[i] > _GAP_S * 1e3]}


@contextlib.contextmanager
def cpu_burners(n: int):
    """``n`` processes that spin on the CPU until the block ends (each stopped by its handle)."""
    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"], stdin=subprocess.DEVNULL)
             for _ in range(max(0, int(n)))]
    try:
        yield procs
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=2.0)


def record_scenario(opts: StressOptions, path: Path) -> None:
    """Simulate the scenario (offline, as fast as it renders) into an MCAP recording."""
    from app.commands.simulate import record_sim
    from drivers.sim.rig import SimRig

    record_sim(SimRig(opts.scenario, seed=opts.seed, duration_s=opts.duration_s, realtime=False), path)


def run_live(opts: StressOptions, recording: Path) -> dict:
    """The live path under stress: Runtime + sim-uart, real time, for ``opts.duration_s``.

    The frames are the recording's, replayed at real time (the camera is hardware of its own:
    rendering them here would load the CPU under test); the IMU is the emulated chip's."""
    from app.runtime import Runtime
    from drivers.bno055.emulator import Faults
    from drivers.bno055.stamping import stamping_errors
    from drivers.recording.replay import ReplayRig
    from drivers.sim_uart import SimUartRig

    scores = _Scores()
    with cpu_burners(opts.burners):
        rig = SimUartRig(opts.scenario, seed=opts.seed, duration_s=opts.duration_s,
                         faults=Faults(jitter_s=opts.jitter_s), clock_error=opts.clock_error,
                         stamping=opts.stamping, reader_process=opts.reader_process,
                         frames=ReplayRig(recording, speed=1.0))
        tap = _TapRig(rig)
        runtime = Runtime(tap, outputs=(scores,))
        scores.reinit_reason = lambda: (runtime.status().get("filter") or {}).get("reinit_reason")
        stop = threading.Event()

        stalls: list[tuple[int, float]] = []  # (samples received when it began, its length)

        def inject_gaps() -> None:
            for i, g in enumerate(opts.gaps_s):
                if stop.wait(opts.duration_s * (i + 1) / (len(opts.gaps_s) + 1)):
                    return
                log.info("stress: IMU gap of %.0f ms", g * 1e3)
                stalls.append((len(tap.imu_t_ns), g))
                rig.emulator.stall(g)

        injector = threading.Thread(target=inject_gaps, name="stress-gaps", daemon=True)
        t0 = time.monotonic()
        try:
            runtime.start()
            injector.start()
            tap.ended.wait(opts.duration_s + 30.0)
            wall = time.monotonic() - t0
            stop.set()
            status = runtime.status()
            # the emulator is still up until the rig closes: ask it for the true sample times now
            stamping = stamping_errors(tap.imu_t_ns, tap.imu_keys, rig.emulator,
                                       offset_ns=rig.clock_offset_ns)
        finally:
            stop.set()
            runtime.stop()
            injector.join(2.0)
    src = status.get("source", {}).get("imu", {})
    return {
        **scores.summary(),
        "wall_s": round(wall, 1),
        # False: the pipeline fell so far behind real time that the run was cut, its backlog unread
        "completed": tap.ended.is_set(),
        "imu": {**imu_stream_stats(tap.imu_t_ns), "stamping_error": stamping,
                "source": {k: src.get(k) for k in ("stamping", "rate_hz", "repeats", "missed_samples", "gaps",
                                                   "longest_gap_s", "transport_errors", "reconnects",
                                                   "chip_clock")}},
        "frames_hz": status.get("rates", {}).get("frames_hz"),
        "filter_counts": (status.get("filter") or {}).get("counts"),
        "injected_holes_ns": injected_holes(tap.imu_t_ns, stalls),
    }


def injected_holes(t_ns: list[int], stalls: list[tuple[int, float]]) -> list[tuple[int, int]]:
    """The interval of the received IMU stream each injected stall left empty.

    ``stalls`` holds, per stall, how many samples had been received when it began and its
    length; its hole is the first interval of at least half that length from there on (the
    samples already on the wire arrive first). The stamps are the recording's clock (the
    simulated rig's), so a hole applies to the recording as it stands."""
    t = np.asarray(t_ns, np.int64)
    holes = []
    for k, g in stalls:
        d = np.diff(t[max(k - 2, 0):])
        i = np.flatnonzero(d >= 0.5 * g * 1e9)
        if i.size:
            j = max(k - 2, 0) + int(i[0])
            holes.append((int(t[j]), int(t[j + 1])))
    return holes


def run_replay(recording: Path, holes: list[tuple[int, int]] = ()) -> dict:
    """The recording replayed offline as fast as it goes, as ``seapose replay`` runs it,
    without the IMU samples strictly inside ``holes`` ((start, end) ns)."""
    from core.samples import Frame
    from drivers.recording.replay import ReplayRig
    from fusion.pipeline import Pipeline

    scores = _Scores()
    imu_t: list[int] = []
    rig = ReplayRig(recording)
    pipe = Pipeline(rig.calibration, rig.tagmap)
    scores.reinit_reason = lambda: pipe.filter.status().get("reinit_reason")
    try:
        for ev in rig.events():
            if isinstance(ev, Frame):
                scores.on_frame(ev, pipe.process_frame(ev))
            elif not any(a < ev.t_ns < b for a, b in holes):
                imu_t.append(int(ev.t_ns))
                pipe.process_imu(ev)
                scores.on_imu(ev)
    finally:
        rig.close()
    return {**scores.summary(), "imu": imu_stream_stats(imu_t)}


def run_stress(opts: StressOptions | None = None) -> dict:
    """Live under stress, then the offline reference; the JSON of ``seapose bench --only stress``."""
    opts = opts or StressOptions()
    out: dict = {"options": {"scenario": opts.scenario, "duration_s": opts.duration_s, "seed": opts.seed,
                             "burners": opts.burners, "jitter_s": opts.jitter_s, "gaps_s": list(opts.gaps_s),
                             "clock_error": opts.clock_error, "stamping": opts.stamping,
                             "reader_process": opts.reader_process}}
    with tempfile.TemporaryDirectory(prefix="seapose-stress-") as tmp:
        recording = Path(tmp) / f"{opts.scenario}.mcap"
        t0 = time.monotonic()
        record_scenario(opts, recording)
        out["record_wall_s"] = round(time.monotonic() - t0, 1)
        out["live"] = run_live(opts, recording)
        if opts.replay:
            out["replay"] = run_replay(recording)
            out["replay_same_holes"] = run_replay(recording, out["live"]["injected_holes_ns"])
            lr = out["live"]["position_rmse_m"]
            for key, ref in (("live_to_replay_rmse", "replay_same_holes"),
                             ("live_to_clean_replay_rmse", "replay")):
                rr = out[ref]["position_rmse_m"]
                out[key] = round(lr / rr, 3) if lr is not None and rr else None
            out["target"] = {"live_to_replay_rmse_max": 1.5, "reinit_from_cpu": 0}
    return out
