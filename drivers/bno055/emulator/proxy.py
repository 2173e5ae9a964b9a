"""The emulated BNO055 in its own process, and the proxy the host side holds.

The chip is its own hardware, so in end-to-end runs it should not share an interpreter (and
its GIL and lock) with the host under test. ``EmulatorProcess`` starts
``python -m drivers.bno055.emulator`` (``child_main`` here) and talks JSON lines over its stdin
and stdout (no multiprocessing, so it works under any ``__main__``); its methods mirror the
``Bno055Emulator`` switches. The child runs on the host's clock: an injected clock does not
cross the process boundary.
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib
import json
import logging
import os
import select
import subprocess
import sys
import threading

from drivers.bno055.emulator.faults import Faults
from drivers.bno055.emulator.pty_transport import Bno055Emulator

log = logging.getLogger(__name__)

# The child stands in for hardware, which no load on the host slows: it asks for a priority
# above the IMU reader's (nice -10), so a stress run starves the host under test, not the chip
# (at nice 0 beside two CPU burners and other work it stepped at 53 Hz instead of 100).
CHIP_NICE = -15


def _resolve(spec: str):
    """``"package.module:function"`` -> the function."""
    mod, _, name = spec.partition(":")
    return getattr(importlib.import_module(mod), name)


def child_main() -> int:
    """``python -m drivers.bno055.emulator``: the child of ``EmulatorProcess``.

    Reads one JSON line of set-up ({"motion", "motion_args", "emulator"}) from stdin, answers
    {"ok": port}, then one JSON request ({"method", "args"}) per line, one JSON answer each.
    """

    def answer(ok: bool, value) -> None:
        sys.stdout.write(json.dumps({"ok": value} if ok else {"error": value}) + "\n")
        sys.stdout.flush()

    logging.basicConfig(level=logging.WARNING, format="emulator %(levelname)s %(name)s: %(message)s")
    try:
        os.setpriority(os.PRIO_PROCESS, 0, CHIP_NICE)
    except OSError as e:  # no CAP_SYS_NICE: the chip competes with the host (stats say so)
        log.warning("emulated chip left at nice %d (%s): a busy host can starve it",
                    os.getpriority(os.PRIO_PROCESS, 0), e.strerror or e)
    try:
        setup = json.loads(sys.stdin.readline())
        motion = _resolve(setup["motion"])(*setup.get("motion_args", [])) if setup.get("motion") else None
        kw = dict(setup.get("emulator", {}))
        if kw.get("faults") is not None:
            kw["faults"] = Faults(**kw["faults"])
        if kw.get("mount_axis") is not None:
            kw["mount_axis"] = tuple(kw["mount_axis"])
        emu = Bno055Emulator(motion, **kw).start()
    except Exception as e:  # reported to the parent, which raises
        answer(False, f"{type(e).__name__}: {e}")
        return 1
    answer(True, emu.port)
    try:
        for line in sys.stdin:
            req = json.loads(line)
            method, args = req.get("method"), req.get("args", [])
            if method == "stop":
                break
            try:
                if method == "stats":
                    value = {**emu.stats, "nice": os.getpriority(os.PRIO_PROCESS, 0)}
                elif method == "set_faults":
                    value = emu.set_faults(**args[0])
                elif method == "reconnect":
                    value = emu.reconnect(power_cycled=bool(args[0]))
                elif method == "sample_times":
                    value = emu.sample_times(args[0])
                elif method == "fusion_hz":
                    value = emu.fusion_hz
                elif method == "set_motion_attr":
                    setattr(emu.motion, str(args[0]), args[1])
                    value = None
                elif method in ("force_status", "stall", "disconnect", "reset_chip"):
                    value = getattr(emu, method)(*args)
                else:
                    raise ValueError(f"unknown emulator call {method!r}")
                answer(True, value)
            except Exception as e:  # reported to the caller, which raises
                answer(False, f"{type(e).__name__}: {e}")
    finally:
        emu.stop()
    answer(True, None)
    return 0


class EmulatorProcess:
    """A ``Bno055Emulator`` in its own process: the chip is its own hardware, so it should not
    share an interpreter (and its lock) with the host under test.

    The child is ``python -m drivers.bno055.emulator`` talking JSON lines over its stdin and
    stdout (no multiprocessing, so it works under any ``__main__``).

    Parameters
    ----------
    motion : str or None
        ``"package.module:function"``, called *in the child* as ``function(*motion_args)``; it
        returns the motion callable. None: the emulator's level chip at rest.
    motion_args : list
        JSON-able arguments for it.
    **emulator_kw
        JSON-able ``Bno055Emulator`` keyword arguments (``faults`` as a dict of ``Faults`` fields).

    Attributes
    ----------
    port : str
        The pty link the host opens.
    """

    def __init__(self, motion: str | None = None, motion_args: list | None = None, **emulator_kw):
        faults = emulator_kw.get("faults")
        if isinstance(faults, Faults):
            emulator_kw["faults"] = dataclasses.asdict(faults)
        # the repository root (the folder that holds drivers/), so the child imports this tree
        root = os.path.abspath(os.path.join(os.path.dirname(__file__), os.pardir, os.pardir, os.pardir))
        env = dict(os.environ)
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        self._lock = threading.Lock()
        self._proc = subprocess.Popen([sys.executable, "-m", "drivers.bno055.emulator"],
                                      stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1,
                                      env=env, cwd=root)
        try:
            self.port: str = self._request({"motion": motion, "motion_args": list(motion_args or []),
                                            "emulator": emulator_kw}, timeout=60.0)
        except BaseException:
            self._kill()
            raise

    def _request(self, msg: dict, timeout: float = 10.0):
        with self._lock:
            if self._proc.poll() is not None:
                raise RuntimeError(f"the BNO055 emulator process has exited ({self._proc.returncode})")
            self._proc.stdin.write(json.dumps(msg) + "\n")
            self._proc.stdin.flush()
            ready, _, _ = select.select([self._proc.stdout], [], [], timeout)
            line = self._proc.stdout.readline() if ready else ""
        if not line:
            raise RuntimeError(f"no answer from the BNO055 emulator process to {msg.get('method', 'set-up')}")
        reply = json.loads(line)
        if "error" in reply:
            raise RuntimeError(f"BNO055 emulator process: {reply['error']}")
        return reply["ok"]

    def _call(self, method: str, *args):
        return self._request({"method": method, "args": list(args)})

    @property
    def stats(self) -> dict:
        """The child emulator's counters (a copy), and ``nice``: the child's niceness."""
        return self._call("stats")

    def set_faults(self, **switches) -> None:
        """Set ``Faults`` fields, e.g. ``set_faults(overrun_rate=0.02)``."""
        self._call("set_faults", switches)

    def force_status(self, status: int, count: int = 1) -> None:
        self._call("force_status", status, count)

    def stall(self, seconds: float) -> None:
        self._call("stall", seconds)

    def disconnect(self) -> None:
        self._call("disconnect")

    def reconnect(self, *, power_cycled: bool = True) -> None:
        self._call("reconnect", power_cycled)

    def reset_chip(self) -> None:
        self._call("reset_chip")

    def sample_times(self, keys) -> list[list[int]]:
        """``Bno055Emulator.sample_times`` of the child (one request for all keys)."""
        return self._request({"method": "sample_times", "args": [[list(k) for k in keys]]}, timeout=30.0)

    @property
    def fusion_hz(self) -> float:
        """The child chip's true fusion rate (its oscillator error included), Hz."""
        return float(self._call("fusion_hz"))

    def set_motion_attr(self, name: str, value) -> None:
        """Set an attribute of the child's motion object (e.g. a clock offset known only later)."""
        self._call("set_motion_attr", name, value)

    def stop(self) -> None:
        """Stop the child (within a few seconds; killed if it hangs)."""
        try:
            self._call("stop")
        except (RuntimeError, OSError, ValueError):
            pass
        self._kill()

    def _kill(self) -> None:
        with contextlib.suppress(OSError):
            self._proc.stdin.close()
        try:
            self._proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait(timeout=2.0)
        with contextlib.suppress(OSError):
            self._proc.stdout.close()

