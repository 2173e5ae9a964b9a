"""`seapose config --show/--check/--template`: the command module, and once through `python -m app`."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tomllib

from app.commands import config as config_cmd


def main(argv: list[str]) -> int:
    """Run the command module alone (the full CLI imports every other command too)."""
    assert argv[0] == "config"
    parser = argparse.ArgumentParser(prog="seapose config")
    config_cmd.add_arguments(parser)
    return config_cmd.run(parser.parse_args(argv[1:]))


def test_show_prints_every_setting_with_its_source(tmp_path, monkeypatch, capsys):
    cfg = tmp_path / "config.toml"
    cfg.write_text('[camera]\nflip = "both"\n')
    monkeypatch.setenv("SEAPOSE_CONFIG", str(cfg))
    monkeypatch.setenv("SEAPOSE_SERVER_PORT", "9001")
    assert main(["config", "--show"]) == 0
    out = capsys.readouterr().out
    assert f"# config file: {cfg}" in out
    assert 'flip = "both"    # from file' in out
    assert "port = 9001    # from env" in out
    assert 'kind = "sim"    # from default' in out
    assert "[filter]" in out and "default 8080" in out


def test_show_json_and_cli_config_flag(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[server]\nport = 8181\n")
    assert main(["config", "--show", "--json", "--config", str(cfg)]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["ok"] is True and doc["file"] == str(cfg)
    rows = {r["key"]: r for r in doc["settings"]}
    assert rows["server.port"]["value"] == 8181 and rows["server.port"]["source"] == "file"
    assert rows["imu.reset_pin"]["value"] == 18 and rows["imu.reset_pin"]["source"] == "default"
    assert all(r["doc"] for r in doc["settings"])


def test_show_refuses_a_bad_value_naming_the_key(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text('[camera]\nflip = "upside"\n')
    assert main(["config", "--show", "--config", str(cfg)]) == 2
    err = capsys.readouterr().err
    assert "camera.flip" in err and "upside" in err
    assert main(["config", "--show", "--json", "--config", str(cfg)]) == 2
    doc = json.loads(capsys.readouterr().out)
    assert doc["ok"] is False and doc["key"] == "camera.flip"


def test_check(tmp_path, monkeypatch, capsys):
    good = tmp_path / "good.toml"
    good.write_text("[imu]\nreset_pin = 17\nport = \"/dev/ttyAMA0\"\n")
    bad = tmp_path / "bad.toml"
    bad.write_text("[imu]\nreset_pn = 17\n")
    monkeypatch.setenv("SEAPOSE_SERVER_PORT", "not-a-port")  # env is ignored by --check
    assert main(["config", "--check", str(good)]) == 0
    assert "OK (2 settings set" in capsys.readouterr().out
    assert main(["config", "--check", str(bad)]) == 1
    out = capsys.readouterr().out
    assert "imu.reset_pn" in out and "reset_pin" in out
    assert main(["config", "--check", str(tmp_path / "missing.toml"), "--json"]) == 1
    assert json.loads(capsys.readouterr().out)["key"] == "(file)"


def test_template_is_toml(capsys):
    assert main(["config", "--template"]) == 0
    text = capsys.readouterr().out
    assert "[server]" in text and "#port = 8080" in text
    tomllib.loads(text)


def test_console_entry_point_runs():
    out = subprocess.run([sys.executable, "-m", "app", "config", "--show", "--json"], capture_output=True,
                         text=True, timeout=60, check=True).stdout
    assert json.loads(out)["ok"] is True
