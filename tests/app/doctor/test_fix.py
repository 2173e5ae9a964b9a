"""`seapose doctor --fix` on copies of the fixture trees: backups, exact edits, and a clean re-check."""

from __future__ import annotations

import io

import pytest

from app.doctor.context import DoctorContext
from app.doctor.fixes import FixError, apply_edit, apply_edits
from app.doctor.result import FileEdit
from tests.app.doctor.trees import copy_fixture, problems, run_doctor, run_json, write_good_calibration


@pytest.fixture(autouse=True)
def calibrated(_isolated_config_dir):
    write_good_calibration(_isolated_config_dir)


@pytest.mark.parametrize("name,user", [("bookworm-fresh", "pi"), ("bookworm-broken", "pi"),
                                       ("ubuntu2204-broken", "ubuntu")])
def test_fix_then_recheck_passes(name, user, tmp_path, capsys):
    root = copy_fixture(name, tmp_path)
    _, before = run_json(root, user, capsys)
    fixable = {k for k, r in problems(before).items() if r["fix"]["edits"]}
    assert fixable
    originals = {p: p.read_bytes() for p in (root / "boot/firmware").glob("*.txt")}

    _, after = run_json(root, user, capsys, "--fix", "--yes")
    assert after["applied"], "something was edited"
    for a in after["applied"]:
        backup = root / a["backup"].lstrip("/")
        assert backup.read_bytes() == originals[root / a["path"].lstrip("/")]
    still = problems(after)
    assert not fixable & set(still), f"still failing after --fix: {fixable & set(still)}"
    assert not any(r["fix"]["edits"] for r in still.values())

    _, again = run_json(root, user, capsys)  # a plain re-check agrees
    assert set(problems(again)) == set(still)


def test_fresh_bookworm_edits_are_exactly_these(tmp_path, capsys):
    root = copy_fixture("bookworm-fresh", tmp_path)
    cfg_before = (root / "boot/firmware/config.txt").read_text()
    run_json(root, "pi", capsys, "--fix", "--yes")
    cfg = (root / "boot/firmware/config.txt").read_text()
    assert cfg.startswith(cfg_before.rstrip("\n"))
    added = cfg[len(cfg_before.rstrip("\n")):].strip().splitlines()
    assert added == ["# added by seapose doctor", "enable_uart=1", "dtoverlay=disable-bt"]
    cmdline = (root / "boot/firmware/cmdline.txt").read_text()
    assert "console=serial0" not in cmdline and cmdline.startswith("console=tty1 root=PARTUUID=")
    assert cmdline.count("\n") == 1


def test_append_under_a_model_section_opens_all(tmp_path):
    text = "arm_64bit=1\n[cm4]\notg_mode=1\n"
    out = apply_edit(text, FileEdit("/boot/firmware/config.txt", "append_line", line="enable_uart=1",
                                    section_all=True))
    assert out.endswith("[cm4]\notg_mode=1\n\n[all]\n# added by seapose doctor\nenable_uart=1\n")


def test_join_and_remove_token():
    assert apply_edit("a b\nc\n", FileEdit("/x", "join_lines")) == "a b c\n"
    assert apply_edit("console=serial0,115200 console=tty1 root=x\n",
                      FileEdit("/x", "remove_token", old="console=serial0,115200")) == "console=tty1 root=x\n"


def test_edit_that_does_not_fit_changes_nothing(tmp_path):
    (tmp_path / "boot").mkdir()
    f = tmp_path / "boot" / "config.txt"
    f.write_text("enable_uart=1\n")
    ctx = DoctorContext(root=tmp_path)
    with pytest.raises(FixError, match="not found"):
        apply_edits(ctx, [FileEdit("/boot/config.txt", "replace_line", line="x=1",
                                   old="camera_auto_detect=0")])
    assert f.read_text() == "enable_uart=1\n"
    assert list((tmp_path / "boot").iterdir()) == [f]


def test_fix_asks_and_refuses_without_a_terminal(tmp_path, capsys, monkeypatch):
    root = copy_fixture("bookworm-fresh", tmp_path)
    before = (root / "boot/firmware/config.txt").read_bytes()
    monkeypatch.setattr("sys.stdin", io.StringIO("y\n"))  # not a tty: no silent yes
    rc, _ = run_doctor(["--root", str(root), "--user", "pi", "--min-free-gb", "0", "--fix"], capsys)
    assert rc == 2
    assert (root / "boot/firmware/config.txt").read_bytes() == before
    assert not list((root / "boot/firmware").glob("*.bak"))


def test_fix_prompt_no_keeps_files(tmp_path, capsys, monkeypatch):
    root = copy_fixture("bookworm-fresh", tmp_path)
    before = (root / "boot/firmware/config.txt").read_bytes()

    class Tty(io.StringIO):
        def isatty(self):
            return True

    monkeypatch.setattr("sys.stdin", Tty("n\n"))
    rc, out = run_doctor(["--root", str(root), "--user", "pi", "--min-free-gb", "0", "--fix"], capsys)
    assert rc == 2 and "Apply these 3 edit(s)?" in out
    assert (root / "boot/firmware/config.txt").read_bytes() == before


def test_fix_prompt_yes_edits(tmp_path, capsys, monkeypatch):
    root = copy_fixture("bookworm-fresh", tmp_path)

    class Tty(io.StringIO):
        def isatty(self):
            return True

    monkeypatch.setattr("sys.stdin", Tty("y\n"))
    rc, out = run_doctor(["--root", str(root), "--user", "pi", "--min-free-gb", "0", "--fix"], capsys)
    assert "edited /boot/firmware/config.txt (backup: /boot/firmware/config.txt.seapose-" in out
    assert "sudo reboot" in out
    assert "OK    boot.enable_uart" in out.split("After the edits:")[1]
    assert rc == 0  # only the mini-UART warning is left, until the reboot


def test_json_fix_needs_yes(tmp_path, capsys):
    root = copy_fixture("bookworm-fresh", tmp_path)
    rc, _ = run_doctor(["--root", str(root), "--user", "pi", "--json", "--fix"], capsys)
    assert rc == 2
