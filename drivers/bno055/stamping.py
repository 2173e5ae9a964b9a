"""How well the live IMU source stamps samples: its times against the emulated chip's own.

The emulator knows when each of its fusion steps happened (``sample_times``); the host knows
when it stamped each sample it delivered. ``stamping_errors`` matches the two by the sample's
register values and summarises the error, the samples lost and repeated, and the gaps.
``measure_stamping`` runs ``LiveImuSource`` against an emulator in its own process with UART
latency jitter, an oscillator error and stalls injected, for either stamping mode.

Run ``python -m drivers.bno055.stamping [SECONDS]`` for the figures before (``arrival``) and
after (``chip``) as JSON.
"""

from __future__ import annotations

import json
import logging
import sys
import threading
import time

import numpy as np

from core.samples import ImuSample
from drivers.bno055.emulator import EmulatorProcess, Faults, sample_key

log = logging.getLogger(__name__)


def _pct(a: np.ndarray, q: float) -> float | None:
    return round(float(np.percentile(a, q)), 3) if a.size else None


def stamping_errors(stamps_ns: list[int], keys: list[tuple[int, ...]], emulator,
                    offset_ns: int = 0) -> dict:
    """Stamping error of delivered samples against the chip's true sample times.

    Parameters
    ----------
    stamps_ns : list of int
        The host's stamp of each delivered sample, in delivery order, ns.
    keys : list of tuple
        ``emulator.sample_key`` of each sample.
    emulator : Bno055Emulator or EmulatorProcess
        The chip that produced them (its ``sample_times``, monotonic ns).
    offset_ns : int
        Added to the chip's times to bring them onto the stamps' clock (the simulated rig's
        ``sim - monotonic`` offset); 0 for monotonic stamps.

    Returns
    -------
    dict
        ``n``, ``unmatched`` (no chip step has these outputs), ``abs_error_ms`` {p50, p95, max},
        ``repeated`` (the same chip step delivered again), ``missed`` (chip steps between the
        first and the last delivered that never were), ``gaps_over_25ms`` and
        ``longest_gap_ms`` (in the stamps), ``gap_error_ms_max`` (the stamped length of each
        interval against the true one, worst case).
    """
    truths = emulator.sample_times(keys) if keys else []
    err, true_t, stamp_t = [], [], []
    unmatched = 0
    for t, cand in zip(stamps_ns, truths, strict=True):
        if not cand:
            unmatched += 1
            continue
        c = min(cand, key=lambda x: abs(x + offset_ns - t)) + offset_ns
        err.append((t - c) / 1e6)
        true_t.append(c)
        stamp_t.append(t)
    e = np.abs(np.asarray(err, float))
    tt = np.asarray(true_t, np.int64)
    st = np.asarray(stamp_t, np.int64)
    out: dict = {"n": len(stamps_ns), "unmatched": unmatched,
                 "abs_error_ms": {"p50": _pct(e, 50), "p95": _pct(e, 95),
                                  "max": round(float(e.max()), 3) if e.size else None}}
    if tt.size >= 2:
        step_ns = float(np.median(np.diff(np.unique(tt))))
        uniq = np.unique(tt)
        span_slots = int(round((uniq[-1] - uniq[0]) / step_ns)) + 1
        d_stamp = np.diff(st) / 1e6
        d_true = np.diff(tt) / 1e6
        out.update({
            "repeated": int(tt.size - uniq.size),
            "missed": max(0, span_slots - int(uniq.size)),
            "gaps_over_25ms": int(np.sum(d_stamp > 25.0)),
            "longest_gap_ms": round(float(d_stamp.max()), 2),
            "gap_error_ms_max": round(float(np.max(np.abs(d_stamp - d_true))), 3),
            "true_rate_hz": round(1e9 / step_ns, 3),
        })
    return out


def measure_stamping(seconds: float, *, stamping: str = "chip", jitter_s: float = 0.002,
                     clock_error: float = 0.02, stall_s: tuple[float, ...] = (0.12,),
                     seed: int = 0) -> dict:
    """Run ``LiveImuSource`` for ``seconds`` against an emulator (own process) with faults.

    Parameters
    ----------
    stamping : "chip" or "arrival"
        The source's stamping mode.
    jitter_s : float
        Mean UART latency jitter of each transaction (``Faults.jitter_s``), s.
    clock_error : float
        The chip's oscillator error (``Bno055Emulator.clock_error``).
    stall_s : tuple of float
        Stalls (chip silent, its bytes dropped), spread evenly over the run, s each.

    Returns
    -------
    dict
        ``stamping_errors`` plus the source's ``chip_clock`` status and counters.
    """
    from drivers.bno055.live import LiveImuSource

    emu = EmulatorProcess(boot_s=0.05, faults=Faults(jitter_s=jitter_s), seed=seed,
                          clock_error=clock_error)
    stamps: list[int] = []
    keys: list[tuple[int, ...]] = []
    stop = threading.Event()
    try:
        src = LiveImuSource(emu.port, stamping=stamping, boot_timeout_s=3.0)
        try:
            first = src.read(timeout=5.0)
            if first is None:
                raise RuntimeError(f"no sample from the emulator: {src.status()}")
            time.sleep(0.5)                    # let the grid settle after the first reads
            while src.read(0.0) is not None:
                pass

            def stalls() -> None:
                for i, d in enumerate(stall_s):
                    if stop.wait(seconds * (i + 1) / (len(stall_s) + 1)):
                        return
                    emu.stall(d)

            th = threading.Thread(target=stalls, name="stamping-stalls", daemon=True)
            t0 = time.monotonic()
            th.start()
            while time.monotonic() - t0 < seconds:
                s: ImuSample | None = src.read(0.2)
                if s is not None:
                    stamps.append(int(s.t_ns))
                    keys.append(sample_key(s))
            stop.set()
            th.join(2.0)
            status = src.status()
        finally:
            src.close()
        out = stamping_errors(stamps, keys, emu)
        out.update({"stamping": stamping, "seconds": seconds, "jitter_s": jitter_s,
                    "clock_error": clock_error, "stalls_s": list(stall_s),
                    "chip_clock": status["chip_clock"],
                    "source": {k: status[k] for k in ("repeats", "missed_samples", "gaps", "longest_gap_s",
                                                      "reconnects", "transport_errors")}})
        return out
    finally:
        stop.set()
        emu.stop()


def main(argv: list[str] | None = None) -> int:
    """Print the stamping figures, arrival then chip clock, as one JSON object."""
    seconds = float(argv[0]) if argv else 10.0
    out = {mode: measure_stamping(seconds, stamping=mode, stall_s=(0.05, 0.12, 0.3))
           for mode in ("arrival", "chip")}
    sys.stdout.write(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    logging.basicConfig(level=logging.WARNING)
    sys.exit(main(sys.argv[1:]))
