"""`seapose doctor --root` on Pi OS Bookworm and Ubuntu 22.04 fixture trees: each broken item with its fix."""

from __future__ import annotations

import pytest

from tests.app.doctor.trees import (
    BOOT_FIXTURES,
    USERS,
    problems,
    run_doctor,
    run_json,
    write_good_calibration,
)

# fixture -> {check id: status} of every problem it must report (and nothing else, calibration aside)
EXPECTED = {
    "bookworm-good": {},
    "ubuntu2204-good": {},
    "bookworm-fresh": {
        "boot.enable_uart": "fail", "boot.bluetooth": "fail", "boot.cmdline": "fail", "serial.device": "warn",
    },
    "bookworm-broken": {
        "system.clock": "warn", "boot.stale_config": "warn", "boot.enable_uart": "fail",
        "boot.bluetooth": "warn", "boot.camera": "fail", "boot.cmdline_oneline": "fail",
        "boot.cmdline": "fail", "boot.serial_getty": "fail",
        "serial.device": "fail", "serial.access": "fail", "gpio.chip": "fail", "gpio.conflict": "fail",
        "camera.present": "fail", "camera.access": "fail",
    },
    "ubuntu2204-broken": {
        "system.clock": "warn", "boot.includes": "warn", "boot.kernel": "fail", "boot.bluetooth": "fail",
        "boot.camera": "fail", "boot.cmdline": "fail", "serial.device": "warn", "camera.access": "fail",
    },
}


@pytest.fixture
def calibrated(_isolated_config_dir):
    write_good_calibration(_isolated_config_dir)
    return _isolated_config_dir


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_reports_exactly_the_broken_items(name, calibrated, capsys):
    rc, doc = run_json(BOOT_FIXTURES / name, USERS[name], capsys)
    got = {k: v["status"] for k, v in problems(doc).items()}
    assert got == EXPECTED[name]
    assert rc == (1 if "fail" in EXPECTED[name].values() else 0)
    for r in problems(doc).values():
        assert r["fix"]["text"], r["id"]
        assert r["fix"]["edits"] or r["fix"]["commands"] or len(r["fix"]["text"]) > 20, r["id"]
    ids = [r["id"] for r in doc["results"]]
    assert len(ids) == len(set(ids)), "each check reports once"


@pytest.mark.parametrize("name", ["bookworm-good", "ubuntu2204-good"])
def test_good_trees_are_all_ok(name, calibrated, capsys):
    rc, doc = run_json(BOOT_FIXTURES / name, USERS[name], capsys)
    assert rc == 0
    assert doc["summary"]["warn"] == doc["summary"]["fail"] == 0
    by_id = {r["id"]: r for r in doc["results"]}
    for must in ("boot.enable_uart", "boot.bluetooth", "boot.camera", "boot.cmdline", "serial.device",
                 "serial.access", "gpio.access", "camera.present", "camera.access", "calib.file",
                 "calib.tagmap"):
        assert by_id[must]["status"] == "ok", must
    assert by_id["imu.bno055"]["status"] == "skip"  # no sensor is talked to under --root without a port


def _fix(doc: dict, check_id: str) -> dict:
    return problems(doc)[check_id]["fix"]


def test_fresh_bookworm_fixes_are_the_exact_lines(calibrated, capsys):
    _, doc = run_json(BOOT_FIXTURES / "bookworm-fresh", "pi", capsys)
    e = _fix(doc, "boot.enable_uart")["edits"][0]
    assert (e["path"], e["kind"], e["line"]) == ("/boot/firmware/config.txt", "append_line", "enable_uart=1")
    assert "raspi-config nonint do_serial_hw 0" in " ".join(_fix(doc, "boot.enable_uart")["commands"])
    e = _fix(doc, "boot.bluetooth")["edits"][0]
    assert (e["path"], e["line"]) == ("/boot/firmware/config.txt", "dtoverlay=disable-bt")
    assert "sudo systemctl disable hciuart" in _fix(doc, "boot.bluetooth")["commands"]
    e = _fix(doc, "boot.cmdline")["edits"][0]
    assert (e["path"], e["kind"]) == ("/boot/firmware/cmdline.txt", "remove_token")
    assert e["old"] == "console=serial0,115200"
    assert "do_serial_cons 1" in " ".join(_fix(doc, "boot.cmdline")["commands"])


def test_broken_bookworm_fixes_name_file_line_and_command(calibrated, capsys):
    _, doc = run_json(BOOT_FIXTURES / "bookworm-broken", "pi", capsys)
    e = _fix(doc, "boot.enable_uart")["edits"][0]
    assert (e["kind"], e["old"], e["line"]) == ("replace_line", "enable_uart=0", "enable_uart=1")
    e = _fix(doc, "boot.bluetooth")["edits"][0]
    assert (e["kind"], e["old"]) == ("remove_line", "dtoverlay=miniuart-bt")
    e = _fix(doc, "boot.camera")["edits"][0]
    assert (e["old"], e["line"]) == ("camera_auto_detect=0", "camera_auto_detect=1")
    assert _fix(doc, "boot.cmdline")["edits"][0]["old"] == "console=ttyAMA0,115200"
    assert _fix(doc, "boot.serial_getty")["commands"] == ["sudo systemctl disable --now "
                                                          "serial-getty@ttyAMA0.service"]
    assert _fix(doc, "serial.access")["commands"] == ["sudo usermod -aG dialout pi"]
    assert _fix(doc, "camera.access")["commands"] == ["sudo usermod -aG video pi"]
    assert "dtparam=i2s=on" in problems(doc)["gpio.conflict"]["message"]
    assert "force_turbo=1" in problems(doc)["boot.stale_config"]["message"]


def test_broken_ubuntu_explains_sections_includes_and_uboot(calibrated, capsys):
    _, doc = run_json(BOOT_FIXTURES / "ubuntu2204-broken", "ubuntu", capsys)
    p = problems(doc)
    assert "[pi3+ cm4]" in p["boot.bluetooth"]["message"] or "cm4" in p["boot.bluetooth"]["message"]
    assert "usercfg.txt" in p["boot.includes"]["message"]
    assert "kernel=uboot_rpi_4.bin" in p["boot.kernel"]["message"]
    assert not p["boot.kernel"]["fix"]["edits"], "replacing the kernel is not an automatic edit"
    by_id = {r["id"]: r for r in doc["results"]}
    assert "syscfg.txt" in by_id["boot.enable_uart"]["message"]  # found through the include


def test_text_report_shows_each_fix(calibrated, capsys):
    argv = ["--root", str(BOOT_FIXTURES / "bookworm-fresh"), "--user", "pi", "--min-free-gb", "0"]
    rc, out = run_doctor(argv, capsys)
    assert rc == 1
    assert "FAIL  boot.enable_uart" in out
    assert "add the line `enable_uart=1` at the end of /boot/firmware/config.txt" in out
    assert "delete `console=serial0,115200`" in out
    assert "$ sudo systemctl disable hciuart" in out
    assert "--fix` can make 3 of the file edits" in out


def test_missing_calibration_and_tagmap_are_reported(capsys):
    _, doc = run_json(BOOT_FIXTURES / "bookworm-good", "pi", capsys)
    p = problems(doc)
    assert p["calib.file"]["status"] == "warn"
    assert "seapose calibrate camera" in p["calib.file"]["fix"]["text"]
    assert p["calib.tagmap"]["status"] == "fail"
    assert "seapose tags" in p["calib.tagmap"]["fix"]["text"]


def test_root_must_exist(tmp_path, capsys):
    rc, _ = run_doctor(["--root", str(tmp_path / "nope")], capsys)
    assert rc == 2


def test_only_one_group(calibrated, capsys):
    _, doc = run_json(BOOT_FIXTURES / "bookworm-fresh", "pi", capsys, "--only", "boot")
    assert {r["id"].split(".")[0] for r in doc["results"]} == {"boot"}
