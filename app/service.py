"""The systemd unit that runs ``seapose serve`` at boot, and its install / uninstall steps.

The service runs as a dedicated system user (default ``seapose``, home
``/var/lib/seapose``, so its configuration is ``/var/lib/seapose/.config/seapose``)
with the ``dialout`` (UART), ``video`` (camera) and, where it exists, ``gpio``
(BNO055 reset line) groups. It starts after the network is up, logs to the
journal, and restarts on failure with a back-off: ``RestartSec`` between tries,
at most ``StartLimitBurst`` starts in ``StartLimitIntervalSec`` (then systemd
gives up until ``systemctl reset-failed``); on systemd >= 254 the delay also
grows (``RestartSteps``, ``RestartMaxDelaySec``).

References
----------
systemd.service(5), systemd.unit(5), systemd.exec(5).
"""

from __future__ import annotations

import logging
import re
import shlex
import subprocess
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

log = logging.getLogger(__name__)

UNIT_NAME = "seapose.service"
UNIT_DIR = "/etc/systemd/system"
WANTED_GROUPS = ("dialout", "video", "gpio")
RESTART_SEC = 5
START_LIMIT_INTERVAL_S = 600
START_LIMIT_BURST = 10
RESTART_STEPS = 6
RESTART_MAX_DELAY_S = 120
_USER_RE = re.compile(r"^[a-z_][a-z0-9_-]{0,31}$")


class ServiceError(Exception):
    """The service cannot be installed or removed as asked; nothing further was changed."""


@dataclass(frozen=True)
class ServiceSpec:
    """What the unit runs and as whom.

    Attributes
    ----------
    user : str
        Dedicated system account (created if missing).
    exec_start : tuple of str
        The command line (absolute program path first).
    home : str
        The account's home and the unit's working directory (holds the config dir).
    groups : tuple of str
        Supplementary groups that exist on this system (a missing group would stop the unit).
    systemd_version : int or None
        Enables the growing restart delay on systemd >= 254.
    """

    user: str = "seapose"
    exec_start: tuple[str, ...] = ()
    home: str = "/var/lib/seapose"
    groups: tuple[str, ...] = ("dialout", "video")
    systemd_version: int | None = None
    extra_env: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not _USER_RE.match(self.user):
            raise ServiceError(f"--user {self.user!r} is not a valid user name (lower case, digits, _ and -)")
        if not self.exec_start or not self.exec_start[0].startswith("/"):
            raise ServiceError(f"the service needs an absolute program path, got {self.exec_start!r}")


def default_exec_start() -> tuple[str, ...]:
    """``<venv>/bin/seapose serve --source live --host 0.0.0.0`` for the seapose being run now."""
    exe = Path(sys.executable).parent / "seapose"
    prog = (str(exe),) if exe.is_file() else (sys.executable, "-m", "app")
    return (*prog, "serve", "--source", "live", "--host", "0.0.0.0")


def render_unit(spec: ServiceSpec) -> str:
    """The text of ``seapose.service``."""
    lines = [
        "# Written by `seapose install-service`; remove with `sudo seapose install-service --uninstall`.",
        f"# Configuration, calibration and API token: {spec.home}/.config/seapose (user {spec.user}).",
        "[Unit]",
        "Description=seapose underwater camera positioning (BNO055 + Pi HQ camera + AprilTags)",
        "Wants=network-online.target",
        "After=network-online.target",
        f"StartLimitIntervalSec={START_LIMIT_INTERVAL_S}",
        f"StartLimitBurst={START_LIMIT_BURST}",
        "",
        "[Service]",
        "Type=simple",
        f"User={spec.user}",
        f"Group={spec.user}",
    ]
    if spec.groups:
        lines.append(f"SupplementaryGroups={' '.join(spec.groups)}")
    lines += [
        f"WorkingDirectory={spec.home}",
        "Environment=PYTHONUNBUFFERED=1",
        *(f"Environment={k}={v}" for k, v in sorted(spec.extra_env.items())),
        f"ExecStart={shlex.join(spec.exec_start)}",
        "Restart=on-failure",
        f"RestartSec={RESTART_SEC}s",
    ]
    if spec.systemd_version is not None and spec.systemd_version >= 254:
        lines += [f"RestartSteps={RESTART_STEPS}", f"RestartMaxDelaySec={RESTART_MAX_DELAY_S}s"]
    lines += [
        "TimeoutStopSec=20s",
        "StandardOutput=journal",
        "StandardError=journal",
        "SyslogIdentifier=seapose",
        # The IMU reader raises its own priority (drivers/bno055/reader_process.py): that needs
        # CAP_SYS_NICE, and only it.
        "AmbientCapabilities=CAP_SYS_NICE",
        "NoNewPrivileges=yes",
        "PrivateTmp=yes",
        "ProtectSystem=full",
    ]
    if not spec.home.startswith("/home/"):
        lines.append("ProtectHome=read-only")  # (a user under /home keeps its config there: writable)
    lines += [
        "",
        "[Install]",
        "WantedBy=multi-user.target",
        "",
    ]
    return "\n".join(lines)


@dataclass(frozen=True)
class Step:
    """One action: a command to run, or a file to write / remove."""

    kind: str  # "run", "write", "remove"
    argv: tuple[str, ...] = ()
    path: str = ""
    text: str = ""
    may_fail: bool = False

    def describe(self) -> str:
        if self.kind == "run":
            return shlex.join(self.argv)
        if self.kind == "write":
            return f"write {self.path}"
        return f"remove {self.path}"


def existing_groups(group_file: Path = Path("/etc/group")) -> set[str]:
    try:
        return {ln.split(":", 1)[0] for ln in group_file.read_text().splitlines() if ln.strip()}
    except OSError:
        return set()


def user_home(user: str, passwd_file: Path = Path("/etc/passwd")) -> str | None:
    """The home directory of ``user``, or None if there is no such user."""
    try:
        for ln in passwd_file.read_text().splitlines():
            parts = ln.split(":")
            if len(parts) >= 6 and parts[0] == user:
                return parts[5]
    except OSError:
        pass
    return None


def systemd_version(run: Callable[[Sequence[str]], tuple[int, str]] | None = None) -> int | None:
    """``systemctl --version``'s number (252 on Pi OS Bookworm), or None."""
    try:
        out = subprocess.run(["systemctl", "--version"], capture_output=True, text=True, timeout=5,
                             check=False).stdout if run is None else run(["systemctl", "--version"])[1]
    except (OSError, subprocess.SubprocessError):
        return None
    m = re.match(r"systemd (\d+)", out or "")
    return int(m.group(1)) if m else None


def install_steps(spec: ServiceSpec, *, user_present: bool, unit_dir: str = UNIT_DIR) -> list[Step]:
    """Create or update the user and its groups, write the unit, reload systemd."""
    steps = []
    if user_present:
        if spec.groups:
            steps.append(Step("run", ("usermod", "-aG", ",".join(spec.groups), spec.user)))
    else:
        argv = ["useradd", "--system", "--user-group", "--home-dir", spec.home, "--create-home",
                "--shell", "/usr/sbin/nologin", "--comment", "seapose instrument"]
        if spec.groups:
            argv += ["--groups", ",".join(spec.groups)]
        steps.append(Step("run", (*argv, spec.user)))
    steps.append(Step("write", path=f"{unit_dir}/{UNIT_NAME}", text=render_unit(spec)))
    steps.append(Step("run", ("systemctl", "daemon-reload")))
    return steps


def uninstall_steps(unit_dir: str = UNIT_DIR) -> list[Step]:
    """Stop and disable the service, remove the unit, reload systemd (the user and its data stay)."""
    return [
        Step("run", ("systemctl", "disable", "--now", UNIT_NAME), may_fail=True),
        Step("remove", path=f"{unit_dir}/{UNIT_NAME}"),
        Step("run", ("systemctl", "daemon-reload")),
        Step("run", ("systemctl", "reset-failed", UNIT_NAME), may_fail=True),
    ]


def _run_command(argv: Sequence[str]) -> tuple[int, str]:
    try:
        p = subprocess.run(list(argv), capture_output=True, text=True, timeout=60, check=False)
    except (OSError, subprocess.SubprocessError) as exc:
        return 127, str(exc)
    return p.returncode, (p.stdout or "") + (p.stderr or "")


def execute(steps: list[Step], *, root: Path = Path("/"),
            run: Callable[[Sequence[str]], tuple[int, str]] = _run_command) -> None:
    """Carry out ``steps`` in order; ``root`` prefixes file paths (tests). Stops at the first failure.

    Raises
    ------
    ServiceError
        A step failed; the message names it and what was already done.
    """
    done: list[str] = []
    for st in steps:
        try:
            if st.kind == "run":
                rc, out = run(st.argv)
                if rc != 0 and not st.may_fail:
                    raise ServiceError(f"`{st.describe()}` failed ({rc}): {out.strip()}")
                if rc != 0:
                    log.info("%s: %s (ignored)", st.describe(), out.strip())
            elif st.kind == "write":
                path = root / st.path.lstrip("/")
                path.parent.mkdir(parents=True, exist_ok=True)
                tmp = path.with_name(f".{path.name}.tmp")
                tmp.write_text(st.text)
                tmp.chmod(0o644)
                tmp.replace(path)
            elif st.kind == "remove":
                path = root / st.path.lstrip("/")
                if path.exists():
                    path.unlink()
                else:
                    log.info("%s was not installed", st.path)
        except OSError as exc:
            raise ServiceError(f"{st.describe()}: {exc}" + (f" (done: {'; '.join(done)})" if done else "")) \
                from exc
        except ServiceError as exc:
            raise ServiceError(f"{exc}" + (f" (done: {'; '.join(done)})" if done else "")) from None
        done.append(st.describe())
