"""`seapose install-service`: the unit's contents, systemd's own verifier, install/uninstall steps."""

from __future__ import annotations

import argparse
import shutil
import subprocess

import pytest

from app.commands import install_service as cmd
from app.service import (
    UNIT_NAME,
    ServiceError,
    ServiceSpec,
    execute,
    install_steps,
    render_unit,
    uninstall_steps,
)

EXEC = ("/opt/seapose/.venv/bin/seapose", "serve", "--source", "live", "--host", "0.0.0.0")


def _unit(**kw) -> dict[str, list[str]]:
    text = render_unit(ServiceSpec(exec_start=EXEC, **kw))
    keys: dict[str, list[str]] = {}
    for line in text.splitlines():
        if "=" in line and not line.startswith("#"):
            k, _, v = line.partition("=")
            keys.setdefault(k, []).append(v)
    return keys


def test_unit_runs_live_as_dedicated_user_with_groups_and_backoff():
    u = _unit(groups=("dialout", "video", "gpio"), systemd_version=252)
    assert u["User"] == ["seapose"] and u["Group"] == ["seapose"]
    assert u["SupplementaryGroups"] == ["dialout video gpio"]
    assert u["ExecStart"] == [" ".join(EXEC)]
    assert u["Restart"] == ["on-failure"] and u["RestartSec"] == ["5s"]
    assert u["StartLimitIntervalSec"] == ["600"] and u["StartLimitBurst"] == ["10"]
    assert u["After"] == ["network-online.target"] and u["Wants"] == ["network-online.target"]
    assert u["StandardOutput"] == ["journal"] and u["StandardError"] == ["journal"]
    assert u["WantedBy"] == ["multi-user.target"]
    assert "RestartSteps" not in u  # systemd 252 (Pi OS Bookworm) does not know it
    u = _unit(systemd_version=254)
    assert u["RestartSteps"] == ["6"] and u["RestartMaxDelaySec"] == ["120s"]


def test_user_under_home_keeps_a_writable_home():
    assert "ProtectHome" in _unit()
    assert "ProtectHome" not in _unit(user="pi", home="/home/pi")


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
def test_systemd_accepts_the_unit(tmp_path):
    exe = tmp_path / "seapose"
    exe.write_text("#!/bin/sh\n")
    exe.chmod(0o755)
    unit = tmp_path / UNIT_NAME
    unit.write_text(render_unit(ServiceSpec(exec_start=(str(exe), "serve"), systemd_version=252)))
    p = subprocess.run(["systemd-analyze", "verify", str(unit)], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    assert UNIT_NAME not in p.stderr, p.stderr  # no warning about our unit (unknown keys, bad values)


def test_bad_user_and_relative_program_are_refused():
    with pytest.raises(ServiceError, match="user name"):
        ServiceSpec(user="Root; rm", exec_start=EXEC)
    with pytest.raises(ServiceError, match="absolute"):
        ServiceSpec(exec_start=("seapose", "serve"))


def test_install_creates_the_user_or_adds_groups():
    spec = ServiceSpec(exec_start=EXEC, groups=("dialout", "video"))
    steps = install_steps(spec, user_present=False)
    assert steps[0].argv[0] == "useradd" and "--system" in steps[0].argv and steps[0].argv[-1] == "seapose"
    assert steps[0].argv[steps[0].argv.index("--groups") + 1] == "dialout,video"
    assert [s.kind for s in steps] == ["run", "write", "run"]
    assert steps[-1].argv == ("systemctl", "daemon-reload")
    steps = install_steps(spec, user_present=True)
    assert steps[0].argv == ("usermod", "-aG", "dialout,video", "seapose")


def test_execute_writes_unit_and_runs_in_order(tmp_path):
    calls = []
    steps = install_steps(ServiceSpec(exec_start=EXEC), user_present=False)
    execute(steps, root=tmp_path, run=lambda argv: (calls.append(tuple(argv)), (0, ""))[1])
    unit = tmp_path / "etc/systemd/system" / UNIT_NAME
    assert unit.read_text() == render_unit(ServiceSpec(exec_start=EXEC))
    assert (unit.stat().st_mode & 0o777) == 0o644
    assert [c[0] for c in calls] == ["useradd", "systemctl"]

    calls.clear()

    def not_loaded(argv):  # disable / reset-failed of a unit systemd never loaded fail, and that is fine
        calls.append(tuple(argv))
        return (1, "not loaded") if argv[1] in ("disable", "reset-failed") else (0, "")

    execute(uninstall_steps(), root=tmp_path, run=not_loaded)
    assert not unit.exists()
    assert calls[0] == ("systemctl", "disable", "--now", UNIT_NAME)


def test_a_failed_step_stops_and_says_what_was_done(tmp_path):
    steps = install_steps(ServiceSpec(exec_start=EXEC), user_present=True)

    def run(argv):
        return (0, "") if argv[0] == "usermod" else (1, "Failed to connect to bus")

    with pytest.raises(ServiceError, match="daemon-reload.*done: usermod"):
        execute(steps, root=tmp_path, run=run)


def _args(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    cmd.add_arguments(p)
    return p.parse_args(list(argv))


def test_dry_run_prints_and_changes_nothing(capsys, monkeypatch):
    monkeypatch.setattr("app.service.execute", lambda *a, **k: pytest.fail("dry run executed"))
    assert cmd.run(_args("--dry-run")) == 0
    out = capsys.readouterr().out
    assert "[Service]" in out and "serve --source live --host 0.0.0.0" in out and "daemon-reload" in out
    assert cmd.run(_args("--dry-run", "--uninstall")) == 0
    assert "systemctl disable --now seapose.service" in capsys.readouterr().out


def test_needs_root_without_dry_run(monkeypatch, capsys):
    monkeypatch.setattr("os.geteuid", lambda: 1000)
    assert cmd.run(_args()) == 2
    assert cmd.run(_args("--uninstall")) == 2


def test_invalid_user_is_refused(capsys):
    assert cmd.run(_args("--user", "Bad User", "--dry-run")) == 2
