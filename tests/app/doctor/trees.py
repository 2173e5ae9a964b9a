"""Helpers for the doctor tests: run the command on a fixture tree, write a valid calibration."""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

import numpy as np

from app.commands import doctor as doctor_cmd
from calibration_store.schema import Calibration, CameraCalibration, ImuCalibration, Tag, TagMap
from core.geometry import Pose

BOOT_FIXTURES = Path(__file__).resolve().parents[2] / "fixtures" / "boot"
USERS = {"bookworm-good": "pi", "bookworm-fresh": "pi", "bookworm-broken": "pi",
         "ubuntu2204-good": "ubuntu", "ubuntu2204-broken": "ubuntu"}


def parse(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    doctor_cmd.add_arguments(p)
    return p.parse_args(argv)


def run_doctor(argv: list[str], capsys) -> tuple[int, str]:
    rc = doctor_cmd.run(parse(argv))
    return rc, capsys.readouterr().out


def run_json(root: Path, user: str, capsys, *extra: str) -> tuple[int, dict]:
    argv = ["--root", str(root), "--user", user, "--min-free-gb", "0", "--json", *extra]
    rc, out = run_doctor(argv, capsys)
    return rc, json.loads(out)


def problems(doc: dict) -> dict[str, dict]:
    return {r["id"]: r for r in doc["results"] if r["status"] in ("warn", "fail")}


def copy_fixture(name: str, dest: Path) -> Path:
    out = dest / name
    shutil.copytree(BOOT_FIXTURES / name, out, symlinks=True)
    return out


def write_good_calibration(config_dir: Path) -> None:
    """A complete calibration.json and a two-tag tagmap.json in ``config_dir``."""
    config_dir.mkdir(parents=True, exist_ok=True)
    cal = Calibration(
        camera=CameraCalibration(rms_px=0.21),
        imu=ImuCalibration(bno055_offsets=bytes(range(22)),
                           levels={"sys": 3, "gyro": 3, "accel": 3, "mag": 3}),
    ).stamped()
    (config_dir / "calibration.json").write_text(json.dumps(cal.to_dict()))
    tags = tuple(Tag(i, 0.124, Pose(np.eye(3), np.array([0.5 * i, 0.0, 0.0]))) for i in range(2))
    (config_dir / "tagmap.json").write_text(json.dumps(TagMap(tags=tags).to_dict()))
