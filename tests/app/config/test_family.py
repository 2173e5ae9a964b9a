"""`[tags] family` does what it says: the tag map in force must be of it (record refuses another),
a replay says so and uses the recording's map, and the simulator draws any family."""

from __future__ import annotations

import json

from app.cli import main


def test_family_setting_against_the_tag_map(tmp_path, capsys):
    cfg = tmp_path / "config.toml"
    cfg.write_text('[tags]\nfamily = "tag16h5"\n')
    out = tmp_path / "r.mcap"
    assert main(["record", "--source", "sim:bench", "--duration", "0.3", "--out", str(out),
                 "--config", str(cfg)]) == 2
    assert "[tags] family is tag16h5 but the tag map of the simulator is tag36h11" in capsys.readouterr().err
    assert not out.exists()
    assert main(["simulate", "--scenario", "bench", "--duration", "0.5", "--family", "tag16h5",
                 "--out", str(out)]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["family"] == "tag16h5"
    assert main(["replay", str(out), "--config", str(cfg)]) == 0  # same family: no warning
    s = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert s["frames_with_pose"] >= 0.9 * s["frames"] and not any("family" in w for w in s["warnings"])
    cfg.write_text('[tags]\nfamily = "tag25h9"\n')
    assert main(["replay", str(out), "--config", str(cfg)]) == 0
    s = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert any("replayed with that map's" in w for w in s["warnings"])
    assert s["frames_with_pose"] >= 0.9 * s["frames"]
