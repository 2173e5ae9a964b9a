"""app.config: defaults < file < env < cli, each value's source kept, bad keys and values named."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import pytest

from app.config import (
    SECTIONS,
    Config,
    ConfigError,
    load_config,
    source_overrides,
    template,
)

BASE_ENV = {"HOME": "/home/diver"}


def write(tmp_path: Path, text: str, name: str = "config.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_defaults_without_a_file(tmp_path):
    cfg = load_config(env={"HOME": str(tmp_path)})
    assert cfg.file is None and cfg.sources == {}
    assert cfg.source.kind == "sim" and cfg.source.scenario == "tank"
    assert cfg.imu.port == "/dev/serial0" and cfg.imu.reset_pin == 18 and cfg.imu.baudrate == 115200
    assert (cfg.camera.width, cfg.camera.height, cfg.camera.flip, cfg.camera.exposure) == (640, 480, "none",
                                                                                          None)
    assert cfg.server.port == 8080 and cfg.server.auth is True
    assert cfg.filter.accel_noise_density is None  # the filter's own default
    cdir = tmp_path / ".config" / "seapose"
    assert cfg.paths.config_dir == cdir
    assert cfg.paths.calibration == cdir / "calibration.json"
    assert cfg.tags.map == cdir / "tagmap.json"
    assert cfg.server.token_file == cdir / "api_token"
    assert cfg.recording.dir == tmp_path / ".local" / "share" / "seapose" / "recordings"
    assert all(cfg.source_of(k) == "default" for k, *_ in cfg.describe())


def test_file_env_cli_precedence_and_sources(tmp_path):
    f = write(tmp_path, '[server]\nport = 9000\nhost = "127.0.0.1"\n[camera]\nflip = "both"\n')
    env = dict(BASE_ENV, SEAPOSE_SERVER_PORT="9100", SEAPOSE_IMU_PORT="/dev/ttyAMA0")
    cfg = load_config(f, env=env, overrides={"imu.port": "loop://", "camera.fps": None})
    assert cfg.file == f
    assert (cfg.server.host, cfg.source_of("server.host")) == ("127.0.0.1", "file")
    assert (cfg.server.port, cfg.source_of("server.port")) == (9100, "env")
    assert (cfg.imu.port, cfg.source_of("imu.port")) == ("loop://", "cli")
    assert (cfg.camera.flip, cfg.source_of("camera.flip")) == ("both", "file")
    assert (cfg.camera.fps, cfg.source_of("camera.fps")) == (30.0, "default")  # None = not given
    rows = {k: (v, s, d) for k, v, s, d in cfg.describe()}
    assert rows["server.port"][:2] == (9100, "env") and "default 8080" in rows["server.port"][2]


def test_config_file_from_env_and_default_location(tmp_path):
    f = write(tmp_path, "[source]\nseed = 7\n", "elsewhere.toml")
    assert load_config(env=dict(BASE_ENV, SEAPOSE_CONFIG=str(f))).source.seed == 7
    cdir = tmp_path / "cfgdir"
    cdir.mkdir()
    write(cdir, "[source]\nseed = 8\n")
    cfg = load_config(env=dict(BASE_ENV, SEAPOSE_CONFIG_DIR=str(cdir)))
    assert cfg.source.seed == 8 and cfg.file == cdir / "config.toml"
    assert cfg.paths.config_dir == cdir and cfg.source_of("paths.config_dir") == "env"
    assert cfg.paths.calibration == cdir / "calibration.json"
    xdg = tmp_path / "xdg"
    (xdg / "seapose").mkdir(parents=True)
    write(xdg / "seapose", "[source]\nseed = 9\n")
    assert load_config(env=dict(BASE_ENV, XDG_CONFIG_HOME=str(xdg))).source.seed == 9


def test_named_file_must_exist(tmp_path):
    with pytest.raises(ConfigError) as exc:
        load_config(tmp_path / "missing.toml", env=BASE_ENV)
    assert exc.value.key == "(file)" and "not found" in str(exc.value)
    with pytest.raises(ConfigError, match="not found"):
        load_config(env=dict(BASE_ENV, SEAPOSE_CONFIG=str(tmp_path / "missing.toml")))


def test_relative_paths_resolve_against_the_file(tmp_path):
    f = write(tmp_path, '[tags]\nmap = "maps/pool.json"\n[paths]\nconfig_dir = "~/sp"\n')
    cfg = load_config(f, env=BASE_ENV)
    assert cfg.tags.map == tmp_path / "maps" / "pool.json"
    assert cfg.paths.config_dir == Path("~/sp").expanduser()
    assert cfg.paths.calibration == cfg.paths.config_dir / "calibration.json"  # derived from the new dir


@pytest.mark.parametrize(
    "text, key, words",
    [
        ("[server]\nprot = 8080\n", "server.prot", "did you mean 'port'"),
        ("[sever]\nport = 8080\n", "sever", "did you mean [server]"),
        ("port = 8080\n", "port", "unknown section"),
        ("[server]\nport = 0\n", "server.port", "1..65535"),
        ("[server]\nport = 70000\n", "server.port", "1..65535"),
        ('[server]\nport = "8080"\n', "server.port", "integer"),
        ("[server]\nport = 8080.0\n", "server.port", "integer"),
        ("[server]\nauth = 1\n", "server.auth", "true/false"),
        ('[server]\nauth = "maybe"\n', "server.auth", "true/false"),
        ('[camera]\nflip = "upside_down"\n', "camera.flip", "none, vertical, horizontal, both"),
        ("[camera]\nwidth = 10\n", "camera.width", "16..4056"),
        ('[camera]\nexposure = "fast"\n', "camera.exposure", "'auto'"),
        ("[imu]\nreset_pin = 40\n", "imu.reset_pin", "0..27"),
        ("[imu]\nrate_hz = 0\n", "imu.rate_hz", "1..100"),
        ('[source]\nkind = "camera"\n', "source.kind", "sim, sim-uart, live, replay"),
        ('[source]\nkind = "replay"\n', "source.replay", "required"),
        ('[source]\nscenario = "../tank"\n', "source.scenario", "a name"),
        ('[server]\nhost = "my host"\n', "server.host", "host name"),
        ("[source]\nseed = -1\n", "source.seed", "0.."),
        ('[tags]\nfamily = "tag36h10"\n', "tags.family", "tag16h5"),
        ("[filter]\ngyro_noise_density = -1e-4\n", "filter.gyro_noise_density", "1e-07..1"),
        ("[filter]\npixel_sigma_px = nan\n", "filter.pixel_sigma_px", "finite"),
        ('[filter]\nattitude_source = "magnetometer"\n', "filter.attitude_source", "roll_pitch"),
        ("[server]\nviser_port = 8080\n", "server.viser_port", "differ"),
        ("[recording]\nmin_free_mb = -5\n", "recording.min_free_mb", "0.."),
        ('[paths]\ncalibration = ""\n', "paths.calibration", "empty"),
        ("[server]\nport = [1]\n", "server.port", "integer"),
        ("[server.port]\nx = 1\n", "server.port", "not a table"),
        ("[server\nport = 1\n", "(file)", "invalid TOML"),
    ],
)
def test_bad_file_values_name_the_key(tmp_path, text, key, words):
    f = write(tmp_path, text)
    with pytest.raises(ConfigError) as exc:
        load_config(f, env=BASE_ENV)
    assert exc.value.key == key, str(exc.value)
    assert words in str(exc.value)
    assert str(f) in str(exc.value)  # and where it came from


@pytest.mark.parametrize(
    "var, value, key, words",
    [
        ("SEAPOSE_SERVER_PORT", "eighty", "server.port", "integer"),
        ("SEAPOSE_SERVER_PORT", "99999", "server.port", "1..65535"),
        ("SEAPOSE_SERVER_PROT", "8080", "server.prot", "did you mean 'port'"),
        ("SEAPOSE_CAMERA_FLIP", "sideways", "camera.flip", "one of"),
        ("SEAPOSE_SERVER_AUTH", "perhaps", "server.auth", "true/false"),
    ],
)
def test_bad_env_values_name_the_key_and_variable(var, value, key, words):
    with pytest.raises(ConfigError) as exc:
        load_config(env=dict(BASE_ENV, **{var: value}))
    assert exc.value.key == key and words in str(exc.value)
    assert exc.value.origin == f"env {var}"


def test_env_text_values_are_parsed():
    env = dict(BASE_ENV, SEAPOSE_SERVER_AUTH="off", SEAPOSE_CAMERA_EXPOSURE="auto",
               SEAPOSE_IMU_RESET_PIN="none", SEAPOSE_FILTER_PIXEL_SIGMA_PX="0.7",
               SEAPOSE_CAMERA_FPS=" 15 ", SEAPOSE_SOURCE_SEED="0x10", SEAPOSE_TOKEN="not-a-setting")
    cfg = load_config(env=env)
    assert cfg.server.auth is False and cfg.camera.exposure is None and cfg.imu.reset_pin is None
    assert cfg.filter.pixel_sigma_px == 0.7 and cfg.camera.fps == 15.0 and cfg.source.seed == 16
    rows = {k: v for k, v, _, _ in cfg.describe()}
    assert rows["camera.exposure"] == "auto" and rows["imu.reset_pin"] == "none"
    assert rows["filter.accel_noise_density"] == "default"


def test_cli_overrides_nested_or_dotted_and_checked(tmp_path):
    cfg = load_config(env=BASE_ENV, overrides={"camera": {"width": 1280, "height": 720},
                                               "server.port": "8090", "server.host": "::1"})
    assert cfg.server.host == "::1"
    named = load_config(env=BASE_ENV, overrides={"server.host": "seapose.local"})
    assert named.server.host == "seapose.local"
    assert (cfg.camera.width, cfg.camera.height, cfg.server.port) == (1280, 720, 8090)
    assert cfg.source_of("camera.width") == "cli"
    with pytest.raises(ConfigError) as exc:
        load_config(env=BASE_ENV, overrides={"camera.widht": 1})
    assert exc.value.key == "camera.widht" and exc.value.origin == "cli"
    with pytest.raises(ConfigError, match="camera.width"):
        load_config(env=BASE_ENV, overrides={"camera.width": 99999})


def test_source_overrides_and_spec(tmp_path):
    cfg = load_config(env=BASE_ENV, overrides=source_overrides("replay:dive.mcap"))
    assert cfg.source.kind == "replay" and cfg.source.replay == Path.cwd() / "dive.mcap"
    assert cfg.source_spec == f"replay:{Path.cwd() / 'dive.mcap'}"
    assert load_config(env=BASE_ENV, overrides=source_overrides("sim:bench")).source_spec == "sim:bench"
    assert load_config(env=BASE_ENV, overrides=source_overrides("live")).source_spec == "live"
    with pytest.raises(ConfigError, match="source.replay"):
        load_config(env=BASE_ENV, overrides=source_overrides("replay"))
    with pytest.raises(ConfigError, match="source.kind"):
        load_config(env=BASE_ENV, overrides=source_overrides("bogus"))
    opts = load_config(env=BASE_ENV).rig_options()
    assert opts["imu_port"] == "/dev/serial0" and opts["reset_pin"] == 18 and opts["flip"] == "none"


def test_exposure_is_seconds_and_reaches_the_rig_with_the_imu_rate(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text("[camera]\nexposure = 0.004\n[imu]\nrate_hz = 50\n")
    opts = load_config(f, env=BASE_ENV).rig_options()
    assert opts["exposure_s"] == 0.004 and opts["imu_hz"] == 50.0
    f.write_text("[camera]\nexposure = 4000\n")  # the old microseconds: out of range, said so
    with pytest.raises(ConfigError) as exc:
        load_config(f, env=BASE_ENV)
    assert exc.value.key == "camera.exposure"


def test_every_setting_is_documented_with_its_default():
    cfg = load_config(env=BASE_ENV)
    rows = cfg.describe()
    n_fields = sum(len(cls.__dataclass_fields__) for cls in SECTIONS.values())
    assert len(rows) == n_fields and n_fields >= 30
    for key, _value, source, doc in rows:
        assert source == "default"
        assert "default " in doc and len(doc) > 25, key
    assert isinstance(cfg.get("server.port"), int)
    with pytest.raises(KeyError):
        cfg.get("server.nope")
    assert set(cfg.to_dict()) == {s.split(".")[0] for s in SECTIONS}
    assert set(cfg.to_dict()["outputs"]) == {s.split(".")[1] for s in SECTIONS if s.startswith("outputs.")}


def test_outputs_sections_from_file_env_and_cli(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text("[outputs.viz3d]\nrate_hz = 10\n[outputs.sse]\npose_hz = 5\n")
    cfg = load_config(f, env={**BASE_ENV, "SEAPOSE_OUTPUTS_SSE_IMU_HZ": "7"},
                      overrides={"outputs.viz3d.track_points": "20"})
    assert cfg.outputs.viz3d.rate_hz == 10.0 and cfg.outputs.sse.pose_hz == 5.0
    assert cfg.outputs.sse.imu_hz == 7.0 and cfg.source_of("outputs.sse.imu_hz") == "env"
    assert cfg.get("outputs.viz3d.track_points") == 20
    assert cfg.source_of("outputs.viz3d.track_points") == "cli"
    for bad, key in (("[outputs.vizz]\nrate_hz = 1\n", "outputs.vizz"),
                     ("[outputs.viz3d]\nrate = 1\n", "outputs.viz3d.rate"),
                     ("[outputs.sse]\npose_hz = 500\n", "outputs.sse.pose_hz"),
                     ("outputs = 3\n", "outputs")):
        f.write_text(bad)
        with pytest.raises(ConfigError) as exc:
            load_config(f, env=BASE_ENV)
        assert exc.value.key == key


def test_template_is_valid_toml_and_uncommented_equals_defaults(tmp_path):
    text = template()
    expected: dict = {}
    for s in SECTIONS:
        head, _, sub = s.partition(".")
        expected.setdefault(head, {}) if not sub else expected.setdefault(head, {}).setdefault(sub, {})
    assert tomllib.loads(text) == expected  # everything commented out
    lines = []
    for line in text.splitlines():
        if re.match(r"^#[a-z_]+ = ", line) and not line.endswith('"..."'):
            line = line[1:]
        lines.append(line)
    f = write(tmp_path, "\n".join(lines))
    cfg = load_config(f, env=BASE_ENV)
    assert sum(1 for s in cfg.sources.values() if s == "file") >= 20
    default = load_config(env=BASE_ENV)
    assert cfg.to_dict() == default.to_dict()


def test_config_is_frozen_and_comparable():
    a, b = load_config(env=BASE_ENV), load_config(env=BASE_ENV)
    assert a == b and isinstance(a, Config)
    with pytest.raises(AttributeError):
        a.server.port = 1  # type: ignore[misc]


def test_tags_tracking_reaches_the_pipeline(tmp_path):
    from app.compose import pipeline_options

    assert pipeline_options(load_config(env={"HOME": str(tmp_path)})).tracking.enabled is True
    cfg = load_config(env={"HOME": str(tmp_path), "SEAPOSE_TAGS_TRACKING": "off"})
    assert cfg.sources["tags.tracking"].startswith("env")
    assert pipeline_options(cfg).tracking.enabled is False
