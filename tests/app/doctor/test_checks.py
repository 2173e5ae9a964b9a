"""Doctor checks one by one: config.txt filters and includes, calibration files, clock, disk, group "
"session."""

from __future__ import annotations

import json
from datetime import UTC, datetime

from app.doctor import calibration, system
from app.doctor.bootconfig import board_from_model, read_boot_config
from app.doctor.context import DoctorContext
from app.doctor.result import Status


def _cfg(tmp_path, text: str, board: str = "pi4", **files: str):
    (tmp_path / "config.txt").write_text(text)
    for name, body in files.items():
        (tmp_path / name.replace("_", ".")).write_text(body)
    return read_boot_config(tmp_path / "config.txt", board)


def test_filters_follow_the_firmware(tmp_path):
    cfg = _cfg(tmp_path, "enable_uart=0\n[pi3]\nenable_uart=1\n[pi4]\ndtoverlay=disable-bt\n[cm4]\n"
               "camera_auto_detect=1\n[HDMI:1]\nstart_x=1\n[none]\nkernel=uboot.bin\n[all]\narm_64bit=1\n")
    assert cfg.value("enable_uart").value == "0"  # the [pi3] line does not apply to a Pi 4
    assert [n for n, _, _ in cfg.overlays()] == ["disable-bt"]
    assert cfg.value("camera_auto_detect") is None
    assert cfg.value("start_x") is None and cfg.value("kernel") is None
    assert cfg.value("arm_64bit").value == "1" and cfg.last_section_is_all
    assert read_boot_config(tmp_path / "config.txt", "cm4").value("camera_auto_detect").value == "1"


def test_includes_are_read_in_place_and_missing_ones_listed(tmp_path):
    cfg = _cfg(tmp_path, "enable_uart=0\ninclude syscfg.txt\ninclude nothere.txt\n[cm4]\n",
               syscfg_txt="enable_uart=1\ndtparam=i2s=on,spi=on\n")
    s = cfg.value("enable_uart")
    assert s.value == "1" and s.path.name == "syscfg.txt" and s.line_no == 1
    assert cfg.missing_includes == ["nothere.txt"]
    assert cfg.dtparams()["i2s"][0] == "on" and cfg.dtparams()["spi"][0] == "on"
    assert not cfg.last_section_is_all


def test_board_names():
    assert board_from_model("Raspberry Pi 4 Model B Rev 1.4") == "pi4"
    assert board_from_model("Raspberry Pi Compute Module 4 Rev 1.0") == "cm4"
    assert board_from_model("Raspberry Pi 5 Model B Rev 1.0") == "pi5"
    assert board_from_model(None) == "pi4"


def _ctx(tmp_path, **kw) -> DoctorContext:
    return DoctorContext(root=tmp_path, user="pi", config_dir=tmp_path / "cfg", **kw)


def _by_id(results):
    return {r.id: r for r in results}


def test_calibration_bad_json_and_bad_field(tmp_path):
    ctx = _ctx(tmp_path)
    ctx.config_dir.mkdir()
    (ctx.config_dir / "calibration.json").write_text("{not json")
    r = _by_id(calibration.run(ctx))
    assert r["calib.file"].status is Status.FAIL and "line 1" in r["calib.file"].message
    doc = {"schema": "seapose.calibration/1", "camera": {"K": [[-1, 0, 1], [0, 1, 1], [0, 0, 1]]}}
    (ctx.config_dir / "calibration.json").write_text(json.dumps(doc))
    r = _by_id(calibration.run(ctx))
    assert r["calib.file"].status is Status.FAIL
    assert "camera.K[0][0]" in r["calib.file"].message
    assert r["calib.file"].details["field"] == "camera.K[0][0]"
    assert "history" in r["calib.file"].fix.text


def test_calibration_parts_missing(tmp_path):
    ctx = _ctx(tmp_path)
    ctx.config_dir.mkdir()
    (ctx.config_dir / "calibration.json").write_text(json.dumps(list(range(22))))  # Adafruit's legacy file
    r = _by_id(calibration.run(ctx))
    assert r["calib.file"].status is Status.OK
    assert r["calib.imu"].status is Status.OK
    assert r["calib.camera"].status is Status.WARN and "calibrate camera" in r["calib.camera"].fix.text
    doc = {"schema": "seapose.calibration/1",
           "imu": {"bno055_offsets": None}, "camera": {"K": [[600, 0, 320], [0, 600, 240], [0, 0, 1]]}}
    (ctx.config_dir / "calibration.json").write_text(json.dumps(doc))
    r = _by_id(calibration.run(ctx))
    assert r["calib.imu"].status is Status.WARN and "IMU wizard" in r["calib.imu"].fix.text
    assert r["calib.camera"].status is Status.OK


def test_tagmap_refused_with_field(tmp_path):
    ctx = _ctx(tmp_path)
    ctx.config_dir.mkdir()
    doc = {"schema": "seapose.tagmap/1", "family": "tag36h11",
           "tags": [{"id": 0, "size": -1, "position": [0, 0, 0], "orientation_wxyz": [1, 0, 0, 0]}]}
    (ctx.config_dir / "tagmap.json").write_text(json.dumps(doc))
    r = _by_id(calibration.run(ctx))["calib.tagmap"]
    assert r.status is Status.FAIL and "tags[0].size" in r.message


def test_clock_in_the_past_fails(tmp_path):
    r = system.check_clock(_ctx(tmp_path, now=datetime(1970, 1, 1, 0, 5, tzinfo=UTC)))
    assert r.status is Status.FAIL and "timedatectl set-ntp true" in r.fix.commands[0]
    (tmp_path / "run/systemd/timesync").mkdir(parents=True)
    (tmp_path / "run/systemd/timesync/synchronized").write_text("")
    assert system.check_clock(_ctx(tmp_path)).status is Status.OK


def test_disk_thresholds(tmp_path):
    assert system.check_disk(_ctx(tmp_path, warn_free_bytes=0, fail_free_bytes=0)).status is Status.OK
    assert system.check_disk(_ctx(tmp_path, warn_free_bytes=2**62, fail_free_bytes=0)).status is Status.WARN
    r = system.check_disk(_ctx(tmp_path, warn_free_bytes=2**62, fail_free_bytes=2**61))
    assert r.status is Status.FAIL and "df -h" in r.fix.commands


def test_unknown_os_warns(tmp_path):
    (tmp_path / "etc").mkdir()
    (tmp_path / "etc/os-release").write_text('ID=arch\nPRETTY_NAME="Arch Linux"\n')
    r = system.check_os(_ctx(tmp_path))
    assert r.status is Status.WARN and "Raspberry Pi OS" in r.fix.text


def test_not_a_pi_skips_boot_checks(tmp_path):
    from app.doctor import boot

    res = boot.run(_ctx(tmp_path))
    assert [(r.id, r.status) for r in res] == [("boot.config", Status.SKIP)]
    (tmp_path / "proc/device-tree").mkdir(parents=True)
    (tmp_path / "proc/device-tree/model").write_text("Raspberry Pi 4 Model B Rev 1.4\x00")
    res = boot.run(_ctx(tmp_path))
    assert res[0].status is Status.FAIL and "mounted" in res[0].message


def test_live_clock_and_camera_read_the_system_tools():
    from pathlib import Path

    from app.doctor import devices

    answers = {
        "timedatectl": (0, "no\n"),
        "rpicam-hello": (0, "Available cameras\n-----------------\n0 : imx477 [4056x3040 12-bit RGGB] "
                            "(/base/soc/i2c0mux/i2c@1/imx477@1a)\n"),
    }
    ctx = DoctorContext(root=Path("/"), user="pi", run=lambda argv: answers.get(argv[0], (127, "")))
    assert ctx.live
    r = system.check_clock(ctx)
    assert r.status is Status.WARN and "timedatectl" in r.message
    cam = _by_id(devices.check_camera(ctx))["camera.present"]
    assert cam.status is Status.OK and "imx477" in cam.message
    answers["rpicam-hello"] = (0, "No cameras available!\n")
    cam = _by_id(devices.check_camera(ctx))["camera.present"]
    assert cam.status is Status.FAIL and "libcamera lists no camera" in cam.message


def test_root_needs_no_groups_and_a_laptop_skips_devices(tmp_path):
    from app.doctor import devices

    (tmp_path / "etc").mkdir()
    (tmp_path / "etc/group").write_text("dialout:x:20:\n")
    r = devices._group_check(DoctorContext(root=tmp_path, user="root"), "serial.access", "dialout", "x")
    assert r.status is Status.OK
    assert [(r.id, r.status) for r in devices.run(_ctx(tmp_path))] == [("devices", Status.SKIP)]


def test_under_sudo_the_checks_are_for_the_invoking_user(monkeypatch):
    from types import SimpleNamespace

    from app.commands import doctor as doctor_cmd

    monkeypatch.setattr("os.geteuid", lambda: 0)
    user, env = doctor_cmd._invoking_user({"SUDO_USER": "root", "HOME": "/elsewhere"})
    assert user is None  # sudo from root itself: nothing to change
    monkeypatch.setattr("pwd.getpwnam", lambda name: SimpleNamespace(pw_name=name, pw_dir="/home/pi"))
    user, env = doctor_cmd._invoking_user({"SUDO_USER": "pi", "HOME": "/root"})
    assert user == "pi" and env["HOME"] == "/home/pi"
    monkeypatch.setattr("os.geteuid", lambda: 1000)
    assert doctor_cmd._invoking_user({"SUDO_USER": "pi"})[0] is None


def test_unmounted_bookworm_boot_partition(tmp_path):
    from app.doctor import boot

    (tmp_path / "boot/firmware").mkdir(parents=True)
    stub = "DO NOT EDIT THIS FILE\n\nThe file you are looking for has moved to /boot/firmware/config.txt\n"
    (tmp_path / "boot/config.txt").write_text(stub)
    (r,) = boot.run(_ctx(tmp_path))
    assert r.status is Status.FAIL and "mounted" in r.message


def test_pl011_without_explicit_enable_uart_warns(tmp_path):
    from app.doctor import boot

    (tmp_path / "boot/firmware").mkdir(parents=True)
    (tmp_path / "boot/firmware/config.txt").write_text("[all]\ndtoverlay=disable-bt\ncamera_auto_detect=1\n")
    (tmp_path / "boot/firmware/cmdline.txt").write_text("console=tty1 root=/dev/mmcblk0p2\n")
    r = _by_id(boot.run(_ctx(tmp_path)))
    assert r["boot.enable_uart"].status is Status.WARN
    assert r["boot.enable_uart"].fix.edits[0].line == "enable_uart=1"
    assert r["boot.bluetooth"].status is Status.OK and r["boot.cmdline"].status is Status.OK
