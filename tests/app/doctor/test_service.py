"""The doctor's check of an installed seapose.service, on a copy of a fixture tree."""

from __future__ import annotations

from app.doctor import service as service_check
from app.doctor.context import DoctorContext
from app.doctor.result import Status
from app.service import ServiceSpec, render_unit
from tests.app.doctor.trees import copy_fixture

PROG = "/opt/seapose/.venv/bin/seapose"


def _install(root, *, groups=("dialout", "video", "gpio"), prog=PROG, user_line=True):
    unit = root / "etc/systemd/system/seapose.service"
    unit.parent.mkdir(parents=True, exist_ok=True)
    unit.write_text(render_unit(ServiceSpec(exec_start=(prog, "serve", "--source", "live"), groups=groups)))
    exe = root / prog.lstrip("/")
    exe.parent.mkdir(parents=True, exist_ok=True)
    exe.write_text("#!/bin/sh\n")
    if user_line:
        with open(root / "etc/passwd", "a") as f:
            f.write("seapose:x:998:998::/var/lib/seapose:/usr/sbin/nologin\n")


def _check(root):
    (r,) = service_check.run(DoctorContext(root=root, user="pi"))
    return r


def test_not_installed_is_skipped(tmp_path):
    assert _check(copy_fixture("bookworm-good", tmp_path)).status is Status.SKIP


def test_installed_unit_is_ok(tmp_path):
    root = copy_fixture("bookworm-good", tmp_path)
    _install(root)
    r = _check(root)
    assert r.status is Status.OK and PROG in r.message


def test_missing_user_program_or_group_fail_with_reinstall(tmp_path):
    root = copy_fixture("bookworm-good", tmp_path)
    _install(root, user_line=False)
    r = _check(root)
    assert r.status is Status.FAIL and "does not exist" in r.message
    assert "sudo seapose install-service" in r.fix.commands

    root = copy_fixture("ubuntu2204-good", tmp_path / "u")
    _install(root)  # a unit made on Pi OS asks for the gpio group, which Ubuntu does not have
    r = _check(root)
    assert r.status is Status.FAIL and "gpio" in r.message

    root = copy_fixture("bookworm-good", tmp_path / "p")
    _install(root)
    (root / PROG.lstrip("/")).unlink()
    assert _check(root).status is Status.FAIL


def test_program_in_a_private_home(tmp_path):
    root = copy_fixture("bookworm-good", tmp_path)
    _install(root, prog="/home/pi/seapose/.venv/bin/seapose")
    (root / "home/pi").chmod(0o700)
    r = _check(root)
    assert r.status is Status.FAIL and "sudo chmod o+x /home/pi" in r.fix.commands
