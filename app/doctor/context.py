"""What the checks look at: the root of the system checked, the user, the devices and files named."""

from __future__ import annotations

import getpass
import logging
import os
import shutil
import subprocess
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from functools import cached_property
from pathlib import Path

from app.doctor.bootconfig import BootConfig, board_from_model, read_boot_config
from calibration_store.store import default_config_dir

log = logging.getLogger(__name__)

GiB = 1024**3


def run_command(argv: Sequence[str], timeout_s: float = 10.0) -> tuple[int, str]:
    """Run ``argv``; (return code, stdout + stderr). 127 if the program is missing, 124 on timeout."""
    exe = shutil.which(argv[0])
    if exe is None:
        return 127, f"{argv[0]}: not found"
    try:
        p = subprocess.run([exe, *argv[1:]], capture_output=True, text=True, timeout=timeout_s, check=False)
    except subprocess.TimeoutExpired:
        return 124, f"{argv[0]}: timed out after {timeout_s:.0f} s"
    except OSError as exc:
        return 126, f"{argv[0]}: {exc}"
    return p.returncode, (p.stdout or "") + (p.stderr or "")


@dataclass
class DoctorContext:
    """The system under examination.

    Attributes
    ----------
    root : Path
        ``/`` for this machine, or a fixture tree (``--root``); every system path
        (``/boot/firmware/config.txt``, ``/etc/group``, ``/dev/serial0``) is read
        under it.
    user : str
        The account that will run seapose (group memberships are checked for it).
    serial_port : str
        The BNO055's UART, as configured (``/dev/serial0``).
    reset_pin : int or None
        BCM number of the BNO055 nRESET line (18).
    bno055_port : str or None
        Open the sensor on this port for the chip-id/self-test check; by default
        ``serial_port`` on the live system and nothing under a fixture root.
    config_dir : Path
        Holds calibration.json and tagmap.json.
    calibration_path, tagmap_path : Path or None
        The files to check (default: in ``config_dir``).
    recordings_dir : Path
        Where recordings go (free space is checked there).
    warn_free_bytes, fail_free_bytes : int
        Free-space thresholds (one hour of 640x480 JPEG at 30 Hz is about 3.5 GB).
    now : datetime or None
        The clock to check (default: now, UTC).
    run : callable
        Runs a command (live system only), as ``run_command``.
    """

    root: Path = Path("/")
    user: str = field(default_factory=getpass.getuser)
    serial_port: str = "/dev/serial0"
    reset_pin: int | None = 18
    bno055_port: str | None = None
    config_dir: Path = field(default_factory=default_config_dir)  # the store's (XDG) folder
    calibration_path: Path | None = None
    tagmap_path: Path | None = None
    recordings_dir: Path | None = None
    warn_free_bytes: int = 4 * GiB
    fail_free_bytes: int = GiB // 2
    now: datetime | None = None
    run: Callable[[Sequence[str]], tuple[int, str]] = run_command

    @property
    def calibration_file(self) -> Path:
        return self.calibration_path or self.config_dir / "calibration.json"

    @property
    def tagmap_file(self) -> Path:
        return self.tagmap_path or self.config_dir / "tagmap.json"

    @property
    def live(self) -> bool:
        """True when checking the machine we run on (not a fixture tree)."""
        return self.root.resolve() == Path("/")

    def path(self, system_path: str | os.PathLike) -> Path:
        """``/etc/group`` -> ``<root>/etc/group``."""
        p = Path(system_path)
        return self.root / p.relative_to("/") if p.is_absolute() else self.root / p

    def system_path(self, path: Path) -> str:
        """``<root>/boot/firmware/config.txt`` -> ``/boot/firmware/config.txt``."""
        try:
            return "/" + str(Path(path).relative_to(self.root)).lstrip("/")
        except ValueError:
            return str(path)

    def read_text(self, system_path: str) -> str | None:
        try:
            return self.path(system_path).read_text(encoding="utf-8", errors="replace")
        except (FileNotFoundError, NotADirectoryError, IsADirectoryError):
            return None
        except OSError as exc:
            log.debug("reading %s: %s", system_path, exc)
            return None

    def clock(self) -> datetime:
        return self.now or datetime.now(UTC)

    @cached_property
    def os_release(self) -> dict[str, str]:
        """``/etc/os-release`` (or ``/usr/lib/os-release``) as a dict; empty if absent."""
        text = self.read_text("/etc/os-release") or self.read_text("/usr/lib/os-release") or ""
        out = {}
        for line in text.splitlines():
            k, sep, v = line.partition("=")
            if sep and k.strip() and not k.startswith("#"):
                out[k.strip()] = v.strip().strip('"').strip("'")
        return out

    @cached_property
    def model(self) -> str | None:
        """``/proc/device-tree/model`` ("Raspberry Pi 4 Model B Rev 1.4"), or None."""
        text = self.read_text("/proc/device-tree/model")
        return text.replace("\x00", "").strip() if text else None

    @property
    def is_pi(self) -> bool:
        return bool(self.model and "raspberry pi" in self.model.lower())

    @property
    def board(self) -> str:
        return board_from_model(self.model)

    @cached_property
    def boot_dir(self) -> str | None:
        """``/boot/firmware`` (Bookworm, Ubuntu) or ``/boot`` (Bullseye and older); None if neither."""
        for d in ("/boot/firmware", "/boot"):
            if self.path(f"{d}/config.txt").is_file():
                text = self.read_text(f"{d}/config.txt") or ""
                if d == "/boot" and self.path("/boot/firmware").is_dir() and _is_moved_stub(text):
                    continue
                return d
        return None

    @cached_property
    def boot_config(self) -> BootConfig | None:
        if self.boot_dir is None:
            return None
        try:
            return read_boot_config(self.path(f"{self.boot_dir}/config.txt"), self.board)
        except OSError as exc:
            log.warning("cannot read %s/config.txt: %s", self.boot_dir, exc)
            return None

    @cached_property
    def groups(self) -> dict[str, set[str]]:
        """group name -> member user names, from ``/etc/group`` plus primary groups from ``/etc/passwd``."""
        out: dict[str, set[str]] = {}
        gid_name: dict[str, str] = {}
        for line in (self.read_text("/etc/group") or "").splitlines():
            parts = line.split(":")
            if len(parts) >= 4 and parts[0]:
                out[parts[0]] = {m for m in parts[3].split(",") if m}
                gid_name[parts[2]] = parts[0]
        for line in (self.read_text("/etc/passwd") or "").splitlines():
            parts = line.split(":")
            if len(parts) >= 4 and parts[3] in gid_name:
                out[gid_name[parts[3]]].add(parts[0])
        return out

    def user_exists(self) -> bool:
        for line in (self.read_text("/etc/passwd") or "").splitlines():
            if line.split(":", 1)[0] == self.user:
                return True
        return False

    def in_group(self, group: str) -> bool | None:
        """Is ``user`` a member of ``group``? None if the group does not exist."""
        members = self.groups.get(group)
        if members is None:
            return None
        return self.user in members

    def session_has_group(self, group: str) -> bool | None:
        """Live system, checking ourselves: does this *process* have ``group``? (None if unknown)."""
        if not self.live or self.user != getpass.getuser():
            return None
        import grp

        try:
            gid = grp.getgrnam(group).gr_gid
        except KeyError:
            return None
        return gid in os.getgroups() or gid == os.getgid()


def _is_moved_stub(text: str) -> bool:
    """Bookworm's /boot/config.txt: only a note that the file moved to /boot/firmware."""
    settings = [ln for ln in text.splitlines() if ln.strip() and not ln.strip().startswith("#")]
    return all("=" not in ln for ln in settings)
