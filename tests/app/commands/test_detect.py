"""`seapose detect` runs the pipeline's detector: the tag map's family and [tags] settings by default,
printed, and overridable."""

from __future__ import annotations

import json
import os
from pathlib import Path

import cv2

from app.cli import main
from app.compose import detector_options
from app.config import load_config
from drivers.sim.rig import SimRig


def _frame_and_map(tmp_path: Path, family: str) -> Path:
    rig = SimRig("extrinsics", duration_s=0.05, family=family, imu=False)
    frame = next(iter(rig.events()))
    img = tmp_path / f"{family}.png"
    cv2.imwrite(str(img), frame.image)
    cfg_dir = Path(os.environ["SEAPOSE_CONFIG_DIR"])  # the test's own (conftest)
    cfg_dir.mkdir(parents=True, exist_ok=True)
    (cfg_dir / "tagmap.json").write_text(json.dumps(rig.tagmap.to_dict()))
    return img


def _json(capsys) -> dict:
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_defaults_are_the_pipelines_with_the_tag_maps_family(tmp_path, capsys):
    img = _frame_and_map(tmp_path, "tag16h5")
    assert main(["detect", str(img), "--json"]) == 0
    out = _json(capsys)
    pipe = detector_options(load_config(None))
    assert out["settings"]["family"] == "tag16h5" and out["settings_from"]["family"].startswith("tag map")
    assert out["settings"]["decimate"] == pipe.quad_decimate and out["settings"]["min_margin"] == \
        pipe.min_decision_margin and out["settings"]["min_border_px"] == pipe.min_border_px
    assert len(out["images"][0]["detections"]) >= 8
    # another family finds nothing of these tags; an override is said to be one
    assert main(["detect", str(img), "--json", "--family", "tag36h11", "--decimate", "1"]) == 0
    out = _json(capsys)
    assert out["images"][0]["detections"] == [] and out["settings_from"]["decimate"] == "command line"
    assert main(["detect", str(img)]) == 0
    text = capsys.readouterr().out
    pipe = detector_options(load_config(None))
    assert text.startswith("detector: family tag16h5 (tag map")
    assert f"decimate {pipe.quad_decimate} ([tags])" in text


def test_a_configured_family_is_used_without_a_tag_map(tmp_path, capsys):
    rig = SimRig("extrinsics", duration_s=0.05, family="tag25h9", imu=False)
    img = tmp_path / "f.png"
    cv2.imwrite(str(img), next(iter(rig.events())).image)
    cfg = tmp_path / "config.toml"
    missing = (tmp_path / "none.json").as_posix()
    cfg.write_text(f'[tags]\nfamily = "tag25h9"\nmap = "{missing}"\n')
    assert main(["detect", str(img), "--json", "--config", str(cfg)]) == 0
    out = _json(capsys)
    assert out["settings"]["family"] == "tag25h9" and out["settings_from"]["family"] == "[tags] family"
    assert len(out["images"][0]["detections"]) >= 8
