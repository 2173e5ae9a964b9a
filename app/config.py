"""The seapose configuration: one ``Config`` dataclass tree read from TOML, then env, then the CLI.

Where a value comes from, lowest to highest precedence:

1. ``default``: the defaults below (each setting documents its own);
2. ``file``: ``config.toml`` (``--config FILE``, else ``$SEAPOSE_CONFIG``, else
   ``<config dir>/config.toml``; a missing default file is fine, a missing named one is not);
3. ``env``: ``SEAPOSE_<SECTION>_<KEY>``, e.g. ``SEAPOSE_SERVER_PORT=9000``
   (``SEAPOSE_CONFIG_DIR`` is ``paths.config_dir``);
4. ``cli``: the ``overrides`` mapping a command passes (``{"server.port": 9000}``).

Every value is checked when it is loaded (type, range, choices); an unknown
section or key, or a bad value, raises ``ConfigError`` naming the key and where
it came from. ``Config.describe()`` lists every setting with its value, source
and documentation (``seapose config --show``).

Example ``config.toml``::

    [source]
    kind = "live"

    [camera]
    flip = "both"      # the thesis's upside-down mount

    [server]
    port = 8080
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import logging
import math
import os
import re
import tomllib
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from calibration_store.schema import FLIPS
from calibration_store.store import CALIBRATION_FILE, TAGMAP_FILE, default_config_dir
from core.tag_families import FAMILY_NAMES

log = logging.getLogger(__name__)

CONFIG_FILE = "config.toml"
ENV_PREFIX = "SEAPOSE_"
ENV_CONFIG_FILE = "SEAPOSE_CONFIG"
ENV_CONFIG_DIR = "SEAPOSE_CONFIG_DIR"
TOKEN_FILE = "api_token"  # the name app/auth.py uses inside the config dir
SOURCES = ("default", "file", "env", "cli")
_TRUE = ("1", "true", "yes", "on")
_FALSE = ("0", "false", "no", "off")
_NAME = (r"[A-Za-z0-9_-]+", "a name (letters, digits, - and _)")
_HOST = (r"[A-Za-z0-9]([A-Za-z0-9.-]*[A-Za-z0-9])?|[0-9A-Fa-f:.]*:[0-9A-Fa-f:.]*",
         "a host name or an IPv4/IPv6 address")


class ConfigError(ValueError):
    """A configuration key or value is refused.

    Attributes
    ----------
    key : str
        The dotted key (``server.port``), or ``(file)`` for the file itself.
    problem : str
    origin : str
        Where the value came from (``/path/config.toml``, ``env SEAPOSE_SERVER_PORT``, ``cli``).
    """

    def __init__(self, key: str, problem: str, origin: str = ""):
        super().__init__(f"{key}: {problem}" + (f" (from {origin})" if origin else ""))
        self.key = key
        self.problem = problem
        self.origin = origin


def setting(default: Any, doc: str, *, lo: float | None = None, hi: float | None = None,
            choices: tuple[str, ...] | None = None, none: str | None = None,
            derived: str | None = None, pattern: tuple[str, str] | None = None) -> Any:
    """A documented config field.

    Parameters
    ----------
    default : object
        Default value (None for "not set": see ``none`` / ``derived``).
    doc : str
        One line for ``seapose config --show``, with the unit.
    lo, hi : float, optional
        Inclusive bounds of a number.
    choices : tuple of str, optional
        Allowed strings.
    none : str, optional
        The word that means None in the file / env (``"auto"``, ``"default"``, ``"none"``).
    derived : str, optional
        How a None default is filled in at load (documentation of a path default).
    pattern : (regex, description), optional
        A string value must match ``regex`` entirely.
    """
    return field(default=default, metadata={"doc": doc, "lo": lo, "hi": hi, "choices": choices,
                                            "none": none, "derived": derived, "pattern": pattern})


@dataclass(frozen=True)
class SourceConfig:
    """``[source]``: where the sensor data comes from."""

    kind: str = setting("sim", "sensor source: sim (simulated rig), sim-uart (simulated, IMU through the "
                        "BNO055 emulator), live (BNO055 + camera), replay (an MCAP recording)",
                        choices=("sim", "sim-uart", "live", "replay"))
    scenario: str = setting("tank", "simulated scenario (tank, bench, ...) for kind = sim / sim-uart",
                            pattern=_NAME)
    seed: int = setting(0, "random seed of the simulation (same seed, same run)", lo=0, hi=2**32 - 1)
    replay: Path | None = setting(None, "recording (.mcap) to play when kind = replay", none="none")


@dataclass(frozen=True)
class ImuConfig:
    """``[imu]``: the BNO055 on the Pi's UART."""

    port: str = setting("/dev/serial0", "serial device of the BNO055 (or a pyserial URL such as loop://)")
    baudrate: int = setting(115200, "UART speed in baud (the BNO055's UART mode is 115200 8N1)",
                            lo=1200, hi=4_000_000)
    reset_pin: int | None = setting(18, "BCM GPIO wired to the BNO055's nRESET; none = no reset line",
                                    lo=0, hi=27, none="none")
    rate_hz: float = setting(100.0, "IMU sample rate in Hz: the driver reads the BNO055 this often (live, "
                             "sim-uart), the simulator samples at it (sim); the chip fuses at 100 Hz",
                             lo=1.0, hi=100.0)


@dataclass(frozen=True)
class CameraConfig:
    """``[camera]``: the Pi HQ camera or a V4L2 device."""

    device: str = setting("auto", "auto (picamera2 if installed, else /dev/video0), picamera2, a V4L2 "
                          "device such as /dev/video0, or a video file")
    width: int = setting(640, "image width in pixels", lo=16, hi=4056)
    height: int = setting(480, "image height in pixels", lo=16, hi=3040)
    fps: float = setting(30.0, "frame rate in frames/s", lo=0.5, hi=120.0)
    flip: str = setting("none", "image flip of the mount (the thesis's housing is upside down: both)",
                        choices=FLIPS)
    exposure: float | None = setting(None, "fixed exposure time in seconds (e.g. 0.004), or auto "
                                     "(the camera's automatic exposure)", lo=1e-6, hi=10.0, none="auto")


@dataclass(frozen=True)
class TagsConfig:
    """``[tags]``: the AprilTag markers."""

    family: str | None = setting(None, "AprilTag family the detector looks for: map (the tag map's own) or "
                                 "one of them, and then the tag map in force must be of it",
                                 choices=FAMILY_NAMES, none="map")
    map: Path | None = setting(None, "tag map file (seapose.tagmap/1)",
                               derived=f"<paths.config_dir>/{TAGMAP_FILE}")
    tracking: bool = setting(True, "search only around the tags the filter predicts, the whole frame "
                             "now and then (off: every frame whole, so unmapped tags show in each)")
    decimate: float = setting(2.0, "quad search of whole frames on an image this much smaller "
                              "(1: full resolution; regions around predicted tags are searched at "
                              "region_decimate)", lo=1.0, hi=8.0)
    region_decimate: float = setting(1.0, "quad search of the regions around predicted tags "
                                     "(1: full resolution, for far tags)", lo=1.0, hi=8.0)
    blur: float = setting(0.8, "Gaussian blur of the segmented image, px (0.8 for noisy "
                          "underwater frames; 0: none)", lo=0.0, hi=5.0)
    refine_edges: bool = setting(True, "snap quad edges to image gradients (decimated searches)")
    max_hamming: int = setting(1, "most corrected bits of a decode", lo=0, hi=3)
    min_margin: float = setting(5.0, "drop decodes below this decision margin (it falls with "
                                "contrast: most true underwater decodes score below 20)", lo=0.0, hi=200.0)
    min_border: float = setting(4.0, "drop tags with a corner this close to the image border, px",
                                lo=0.0, hi=100.0)
    enhance: bool = setting(True, "search a predicted tag's region again, contrast-stretched, "
                            "when it is missing")


@dataclass(frozen=True)
class FilterConfig:
    """``[filter]``: EKF noise overrides; ``default`` keeps the filter's datasheet-based values."""

    accel_noise_density: float | None = setting(
        None, "accelerometer white noise in m/s^2/sqrt(Hz) (BNO055 datasheet: 150 ug/sqrt(Hz))",
        lo=1e-6, hi=1.0, none="default")
    gyro_noise_density: float | None = setting(
        None, "gyroscope white noise in rad/s/sqrt(Hz) (BNO055 datasheet: 0.014 deg/s/sqrt(Hz))",
        lo=1e-7, hi=1.0, none="default")
    accel_bias_random_walk: float | None = setting(
        None, "accelerometer bias random walk in m/s^3/sqrt(Hz)", lo=1e-9, hi=1.0, none="default")
    gyro_bias_random_walk: float | None = setting(
        None, "gyroscope bias random walk in rad/s^2/sqrt(Hz)", lo=1e-10, hi=1.0, none="default")
    pixel_sigma_px: float | None = setting(
        None, "tag corner pixel noise (1 sigma) in pixels", lo=0.01, hi=50.0, none="default")
    attitude_source: str | None = setting(
        None, "use of the BNO055's fused orientation: none (IMU rates only), roll_pitch (roll and pitch "
        "as a measurement, yaw ignored), roll_pitch_yaw (also yaw, with an estimated offset)",
        choices=("none", "roll_pitch", "roll_pitch_yaw"), none="default")


@dataclass(frozen=True)
class ServerConfig:
    """``[server]``: the dashboard and REST API."""

    host: str = setting("0.0.0.0", "address to listen on (0.0.0.0: every interface, so the LAN reaches it)",
                        pattern=_HOST)
    port: int = setting(8080, "HTTP port of the dashboard and REST API", lo=1, hi=65535)
    viser_port: int = setting(8081, "port of the viser 3D view", lo=1, hi=65535)
    auth: bool = setting(True, "state-changing API calls need the bearer token (on/off)")
    token_file: Path | None = setting(None, "file holding the API bearer token (made at first start, 0600)",
                                      derived=f"<paths.config_dir>/{TOKEN_FILE}")
    max_sse_streams: int = setting(16, "most concurrent SSE streams (each holds one server thread)",
                                   lo=1, hi=256)
    max_mjpeg_streams: int = setting(6, "most concurrent MJPEG video streams (each holds one server thread)",
                                     lo=1, hi=64)
    mjpeg_max_fps: float = setting(30.0, "frame rate cap of each MJPEG stream in frames/s", lo=0.5, hi=120.0)
    allowed_hosts: str | None = setting(
        None, "host names (comma-separated) the server answers to besides its IP addresses, localhost "
              "and its own host name (a reverse proxy's name; '*' turns the DNS-rebinding check off)",
        none="none", pattern=(r"\*|[A-Za-z0-9.\-]+(:\d+)?(\s*,\s*[A-Za-z0-9.\-]+(:\d+)?)*",
                             "'*' or comma-separated host names"))
    header_timeout_s: float = setting(5.0, "a request's header must arrive within this of its first byte, s",
                                      lo=0.5, hi=300.0)
    body_timeout_s: float = setting(15.0, "a request's body must arrive within this after its header, s",
                                    lo=0.5, hi=3600.0)
    write_timeout_s: float = setting(10.0, "a response (stream, download) whose client reads nothing "
                                           "this long is closed, s", lo=1.0, hi=3600.0)
    max_connections: int = setting(400, "open HTTP connections in all", lo=16, hi=4000)
    max_connections_per_client: int = setting(48, "open HTTP connections from one address", lo=4, hi=4000)


@dataclass(frozen=True)
class RecordingConfig:
    """``[recording]``: MCAP recordings."""

    dir: Path | None = setting(None, "folder for recordings",
                               derived="$XDG_DATA_HOME/seapose/recordings (~/.local/share/...)")
    min_free_mb: int = setting(500, "refuse to start (and stop) a recording below this free space, MB",
                               lo=0, hi=10_000_000)


@dataclass(frozen=True)
class PathsConfig:
    """``[paths]``: where seapose keeps its files."""

    config_dir: Path | None = setting(None, "configuration folder (calibration, tag map, token, history)",
                                      derived="$SEAPOSE_CONFIG_DIR, else $XDG_CONFIG_HOME/seapose, "
                                              "else ~/.config/seapose")
    calibration: Path | None = setting(None, "calibration file (seapose.calibration/1)",
                                       derived=f"<paths.config_dir>/{CALIBRATION_FILE}")


# -- outputs: one ``[outputs.NAME]`` section each (app/outputs/); a new output adds its dataclass here.


@dataclass(frozen=True)
class Viz3dOutputConfig:
    """``[outputs.viz3d]``: the viser 3D view (its port is ``server.viser_port``)."""

    rate_hz: float = setting(30.0, "pose updates of the 3D view a second", lo=1.0, hi=60.0)
    track_points: int = setting(1500, "most points kept of each drawn trajectory", lo=10, hi=100_000)


@dataclass(frozen=True)
class SseOutputConfig:
    """``[outputs.sse]``: the dashboard's server-sent events (``/api/v1/stream``)."""

    imu_hz: float = setting(20.0, "rate of the SSE \"imu\" events in Hz", lo=0.1, hi=100.0)
    pose_hz: float = setting(30.0, "rate of the SSE \"pose\" events in Hz (the fused pose is built at "
                             "this rate, not at the IMU's)", lo=0.1, hi=100.0)


_MAVLINK_URL = (r"(udpout|udpin|udp|tcp|tcpin):[A-Za-z0-9.:_-]+:[0-9]{1,5}|/dev/[A-Za-z0-9/._-]+|COM[0-9]+",
                "udpout:HOST:PORT, udpin:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT or a serial device")


@dataclass(frozen=True)
class MavlinkOutputConfig:
    """``[outputs.mavlink]``: the fused pose to an autopilot (ArduSub) over MAVLink 2."""

    url: str | None = setting(None, "where to send (udpout:HOST:14550, udpin:0.0.0.0:14550, tcp:HOST:5760, "
                              "or a serial device such as /dev/ttyUSB0); none: off", none="none",
                              pattern=_MAVLINK_URL)
    baud: int = setting(115200, "serial links only: baud rate", lo=1200, hi=4_000_000)
    message: str = setting("odometry", "odometry (ODOMETRY) or vision (VISION_POSITION_ESTIMATE + "
                           "VISION_SPEED_ESTIMATE)", choices=("odometry", "vision"))
    max_sigma_m: float = setting(0.5, "send nothing while the largest 1-sigma position is above this, m",
                                 lo=0.001, hi=100.0)
    system_id: int = setting(1, "our MAVLink system id (the vehicle's: a companion shares it)", lo=1, hi=255)
    cam_x_m: float = setting(0.0, "camera position forward of the vehicle's origin, m (like VISO_POS_X)",
                             lo=-10.0, hi=10.0)
    cam_y_m: float = setting(0.0, "camera position right of the vehicle's origin, m (like VISO_POS_Y)",
                             lo=-10.0, hi=10.0)
    cam_z_m: float = setting(0.0, "camera position below the vehicle's origin, m (like VISO_POS_Z)",
                             lo=-10.0, hi=10.0)
    cam_orientation: str = setting("forward", "camera mount: forward (looking ahead, image upright) or down "
                                   "(looking down, image top towards the bow)", choices=("forward", "down"))
    origin_lat_deg: float | None = setting(None, "SET_GPS_GLOBAL_ORIGIN latitude, degrees (none: not sent)",
                                           lo=-90.0, hi=90.0, none="none")
    origin_lon_deg: float | None = setting(None, "SET_GPS_GLOBAL_ORIGIN longitude, degrees", lo=-180.0,
                                           hi=180.0, none="none")
    origin_alt_m: float = setting(0.0, "SET_GPS_GLOBAL_ORIGIN altitude (AMSL), m", lo=-11_000.0, hi=10_000.0)


@dataclass(frozen=True)
class FoxgloveOutputConfig:
    """``[outputs.foxglove]``: a Foxglove WebSocket server, the recordings' channels (on server.host)."""

    enabled: bool = setting(False, "serve live data to the Foxglove app (ws://HOST:PORT)")
    port: int = setting(8765, "WebSocket port of the Foxglove server", lo=1, hi=65535)
    image_format: str = setting("jpeg", "how images go out when not already compressed: jpeg or png",
                                choices=("jpeg", "png"))


OUTPUT_SECTIONS: dict[str, type] = {"viz3d": Viz3dOutputConfig, "sse": SseOutputConfig,
                                    "mavlink": MavlinkOutputConfig, "foxglove": FoxgloveOutputConfig}


@dataclass(frozen=True)
class OutputsConfig:
    """``[outputs.*]``: one settings section per output (``cfg.outputs.viz3d.rate_hz``)."""

    viz3d: Viz3dOutputConfig = field(default_factory=Viz3dOutputConfig)
    sse: SseOutputConfig = field(default_factory=SseOutputConfig)
    mavlink: MavlinkOutputConfig = field(default_factory=MavlinkOutputConfig)
    foxglove: FoxgloveOutputConfig = field(default_factory=FoxgloveOutputConfig)


SECTIONS: dict[str, type] = {
    "source": SourceConfig, "imu": ImuConfig, "camera": CameraConfig, "tags": TagsConfig,
    "filter": FilterConfig, "server": ServerConfig, "recording": RecordingConfig, "paths": PathsConfig,
    **{f"outputs.{name}": cls for name, cls in OUTPUT_SECTIONS.items()},
}


@dataclass(frozen=True)
class Config:
    """The effective configuration; ``sources`` says where each dotted key's value came from.

    Attributes
    ----------
    source, imu, camera, tags, filter, server, recording, paths : section dataclasses
        All paths are absolute once loaded (``tags.map``, ``paths.calibration`` ... filled in).
    outputs : OutputsConfig
        One section per output (``outputs.viz3d``, ``outputs.sse``); keys are three deep,
        ``outputs.viz3d.rate_hz``.
    file : Path or None
        The config file that was read, if any.
    sources : dict[str, str]
        ``"server.port" -> "default" | "file" | "env" | "cli"``.
    """

    source: SourceConfig = field(default_factory=SourceConfig)
    imu: ImuConfig = field(default_factory=ImuConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    tags: TagsConfig = field(default_factory=TagsConfig)
    filter: FilterConfig = field(default_factory=FilterConfig)
    server: ServerConfig = field(default_factory=ServerConfig)
    recording: RecordingConfig = field(default_factory=RecordingConfig)
    paths: PathsConfig = field(default_factory=PathsConfig)
    outputs: OutputsConfig = field(default_factory=OutputsConfig)
    file: Path | None = None
    sources: dict[str, str] = field(default_factory=dict, compare=False, repr=False)

    def get(self, key: str) -> Any:
        """Value of a dotted key (``"server.port"``, ``"outputs.viz3d.rate_hz"``); KeyError if unknown."""
        section, _, name = key.rpartition(".")
        if section not in SECTIONS or name not in _specs()[section]:
            raise KeyError(key)
        obj: Any = self
        for part in section.split("."):
            obj = getattr(obj, part)
        return getattr(obj, name)

    def source_of(self, key: str) -> str:
        """``default``, ``file``, ``env`` or ``cli`` for a dotted key."""
        self.get(key)
        return self.sources.get(key, "default")

    def describe(self) -> list[tuple[str, Any, str, str]]:
        """Every setting as ``(key, value, source, doc)``, in section order.

        ``value`` is JSON-friendly: paths as strings, None as the setting's word
        for it (``auto``, ``default``, ``none``).
        """
        out = []
        for section, specs in _specs().items():
            for name, spec in specs.items():
                key = f"{section}.{name}"
                out.append((key, _display(self.get(key), spec), self.source_of(key), spec.describe_doc()))
        return out

    def to_dict(self) -> dict[str, dict[str, Any]]:
        """Nested plain values (``{"server": {"port": 8080, ...}}``), as TOML / JSON would hold them."""
        out: dict[str, dict[str, Any]] = {}
        for section, specs in _specs().items():
            values = {n: _display(self.get(f"{section}.{n}"), s) for n, s in specs.items()}
            head, _, sub = section.partition(".")
            if sub:  # [outputs.viz3d] -> {"outputs": {"viz3d": {...}}}
                out.setdefault(head, {})[sub] = values
            else:
                out[section] = values
        return out

    @property
    def source_spec(self) -> str:
        """The ``--source`` string of ``drivers.registry.open_rig``: ``sim:tank``, ``live``, ``replay:F``."""
        kind = self.source.kind
        if kind in ("sim", "sim-uart"):
            return f"{kind}:{self.source.scenario}"
        if kind == "replay":
            return f"replay:{self.source.replay}"
        return kind

    def rig_options(self) -> dict[str, Any]:
        """Keyword arguments of ``drivers.registry.open_rig`` that come from the configuration."""
        return {"seed": self.source.seed, "imu_port": self.imu.port, "imu_baudrate": self.imu.baudrate,
                "reset_pin": self.imu.reset_pin, "camera_device": self.camera.device,
                "width": self.camera.width, "height": self.camera.height, "fps": self.camera.fps,
                "flip": self.camera.flip, "exposure_s": self.camera.exposure, "imu_hz": self.imu.rate_hz}


# -- field specs ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Spec:
    name: str
    base: type  # int, float, str, bool or Path
    optional: bool
    default: Any
    doc: str
    lo: float | None
    hi: float | None
    choices: tuple[str, ...] | None
    none: str | None
    derived: str | None
    pattern: tuple[str, str] | None

    def describe_doc(self) -> str:
        if self.derived is not None:
            d = self.derived
        elif self.default is None and self.none == "default":
            d = "default (the filter's own value)"
        elif self.default is None:
            d = self.none or "unset"
        else:
            d = _display(self.default, self)
            d = "true" if d is True else "false" if d is False else str(d)
        parts = [self.doc]
        if self.choices:
            parts.append("one of " + ", ".join(self.choices) + (f" or {self.none}" if self.none else ""))
        if self.lo is not None or self.hi is not None:
            rng = f"{_num_text(self.lo)}..{_num_text(self.hi)}"
            parts.append(f"range {rng}" + (f" or {self.none}" if self.none else ""))
        parts.append(f"default {d}")
        return "; ".join(parts)


def _num_text(v: float | None) -> str:
    if v is None:
        return ""
    return str(int(v)) if float(v).is_integer() and abs(v) < 1e15 else f"{v:g}"


def _unwrap(tp: Any) -> tuple[type, bool]:
    args = typing.get_args(tp)
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        non_none = [a for a in args if a is not type(None)]
        if len(non_none) != 1:
            raise TypeError(f"unsupported config type {tp}")
        return non_none[0], True
    return tp, False


@functools.cache
def _specs() -> dict[str, dict[str, _Spec]]:
    """Section -> field name -> spec, read once from the dataclasses' metadata."""
    out: dict[str, dict[str, _Spec]] = {}
    for section, cls in SECTIONS.items():
        hints = typing.get_type_hints(cls)
        specs = {}
        for f in dataclasses.fields(cls):
            base, optional = _unwrap(hints[f.name])
            m = f.metadata
            specs[f.name] = _Spec(f.name, base, optional, f.default, m["doc"], m["lo"], m["hi"],
                                  m["choices"], m["none"], m["derived"], m["pattern"])
        out[section] = specs
    return out


def _display(v: Any, spec: _Spec) -> Any:
    if v is None:
        return spec.none if spec.none is not None else None
    if isinstance(v, Path):
        return str(v)
    return v


# -- value coercion ------------------------------------------------------------------------------


def _coerce(spec: _Spec, raw: Any, key: str, origin: str, *, text: bool, base_dir: Path) -> Any:
    """A raw value (TOML native, or text from env / CLI) -> the checked value, or ConfigError."""

    def bad(problem: str) -> ConfigError:
        return ConfigError(key, problem, origin)

    if isinstance(raw, str) and spec.none is not None and raw.strip().lower() == spec.none:
        return None
    if spec.base is bool:
        if isinstance(raw, bool):
            return raw
        if isinstance(raw, str) and raw.strip().lower() in _TRUE + _FALSE:
            return raw.strip().lower() in _TRUE
        raise bad(f"must be true/false (or on/off), got {raw!r}")
    if spec.base is int:
        v = raw
        if isinstance(raw, str) and text:
            try:
                v = int(raw.strip(), 0)
            except ValueError:
                raise bad(_expect_text(spec, raw, "an integer")) from None
        if isinstance(v, bool) or not isinstance(v, int):
            raise bad(_expect_text(spec, raw, "an integer"))
        return _check_range(spec, v, bad)
    if spec.base is float:
        v = raw
        if isinstance(raw, str) and text:
            try:
                v = float(raw.strip())
            except ValueError:
                raise bad(_expect_text(spec, raw, "a number")) from None
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise bad(_expect_text(spec, raw, "a number"))
        if not math.isfinite(v):
            raise bad(f"must be a finite number, got {raw!r}")
        return _check_range(spec, float(v), bad)
    if not isinstance(raw, str):
        raise bad(_expect_text(spec, raw, "a string"))
    s = raw.strip() if text else raw
    if not s:
        raise bad("must not be empty")
    if spec.choices is not None:
        if s not in spec.choices:
            extra = f" (or {spec.none})" if spec.none else ""
            raise bad(f"must be one of {', '.join(spec.choices)}{extra}, got {raw!r}")
        return s
    if spec.base is Path:
        p = Path(s).expanduser()
        return p if p.is_absolute() else (base_dir / p)
    if spec.pattern is not None and not re.fullmatch(spec.pattern[0], s):
        raise bad(f"must be {spec.pattern[1]}, got {raw!r}")
    return s


def _expect_text(spec: _Spec, raw: Any, what: str) -> str:
    alt = f" or {spec.none!r}" if spec.none else ""
    return f"must be {what}{alt}, got {raw!r}"


def _check_range(spec: _Spec, v: float, bad) -> float:
    if (spec.lo is not None and v < spec.lo) or (spec.hi is not None and v > spec.hi):
        raise bad(f"must be in {_num_text(spec.lo)}..{_num_text(spec.hi)}, got {v!r}")
    return v


def _unknown(name: str, known: list[str]) -> str:
    close = difflib.get_close_matches(name, known, n=1)
    hint = f"; did you mean {close[0]!r}?" if close else ""
    return f"unknown key{hint} (known: {', '.join(known)})"


# -- loading -------------------------------------------------------------------------------------


def default_config_file(env: Mapping[str, str] | None = None) -> Path:
    """``$SEAPOSE_CONFIG``, else ``<config dir>/config.toml``."""
    env = os.environ if env is None else env
    if env.get(ENV_CONFIG_FILE):
        return Path(env[ENV_CONFIG_FILE]).expanduser()
    return default_config_dir(env) / CONFIG_FILE


def _read_toml(path: Path) -> dict:
    origin = str(path)
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError("(file)", "not found", origin) from None
    except IsADirectoryError:
        raise ConfigError("(file)", "is a directory, not a TOML file", origin) from None
    except OSError as exc:
        raise ConfigError("(file)", f"cannot read: {exc.strerror or exc}", origin) from None
    except UnicodeDecodeError:
        raise ConfigError("(file)", "not UTF-8 text", origin) from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("(file)", f"invalid TOML: {exc}", origin) from None


def _flatten(d: Mapping, origin: str) -> dict[str, Any]:
    """``{"server": {"port": 1}}`` or ``{"server.port": 1}`` -> ``{"server.port": 1}``, keys checked."""
    out: dict[str, Any] = {}
    specs = _specs()
    for k, v in _outputs_tables(d, origin).items():
        if not isinstance(k, str):
            raise ConfigError(str(k), "keys must be strings", origin)
        if k in specs:  # a whole table, e.g. "server" or "outputs.viz3d"
            section, dot, name = k, "", ""
        elif k.startswith("outputs."):  # a dotted key three deep
            section, dot, name = k.rpartition(".")
        else:
            section, dot, name = k.partition(".")
        if section not in specs:
            close = difflib.get_close_matches(section, list(specs), n=1)
            hint = f"; did you mean [{close[0]}]?" if close else ""
            raise ConfigError(k, f"unknown section{hint} (known: {', '.join(specs)})", origin)
        if dot:
            items = [(name, v)]
        elif isinstance(v, Mapping):
            items = list(v.items())
        else:
            raise ConfigError(section, f"must be a [{section}] table of settings, got {v!r}", origin)
        for n, val in items:
            key = f"{section}.{n}"
            if n not in specs[section]:
                raise ConfigError(key, _unknown(n, list(specs[section])), origin)
            if isinstance(val, Mapping):
                raise ConfigError(key, f"must be a value, not a table {dict(val)!r}", origin)
            out[key] = val
    return out


def _outputs_tables(d: Mapping, origin: str) -> dict:
    """``{"outputs": {"viz3d": {...}}}`` (TOML's ``[outputs.viz3d]``) -> ``{"outputs.viz3d": {...}}``."""
    out = {k: v for k, v in d.items() if k != "outputs"}
    if "outputs" not in d:
        return out
    tables = d["outputs"]
    if not isinstance(tables, Mapping):
        raise ConfigError("outputs", "must hold one [outputs.NAME] table per output", origin)
    for name, v in tables.items():
        if not isinstance(v, Mapping):
            close = difflib.get_close_matches(str(name), list(OUTPUT_SECTIONS), n=1)
            hint = f"; did you mean [outputs.{close[0]}]?" if close else ""
            raise ConfigError(f"outputs.{name}", f"must be an [outputs.NAME] table{hint}", origin)
        out[f"outputs.{name}"] = v
    return out


def _env_values(env: Mapping[str, str]) -> dict[str, tuple[str, str]]:
    """``SEAPOSE_<SECTION>_<KEY>`` variables -> ``{dotted key: (text, variable name)}``."""
    out: dict[str, tuple[str, str]] = {}
    specs = _specs()
    for var in sorted(env):
        if not var.startswith(ENV_PREFIX) or var == ENV_CONFIG_FILE:
            continue
        if var == ENV_CONFIG_DIR:
            out["paths.config_dir"] = (env[var], var)
            continue
        rest = var[len(ENV_PREFIX):].lower()
        for section in sorted(specs, key=len, reverse=True):
            if rest.startswith(section.replace(".", "_") + "_"):
                name = rest[len(section) + 1:]
                key = f"{section}.{name}"
                if name not in specs[section]:
                    raise ConfigError(key, _unknown(name, list(specs[section])), f"env {var}")
                out[key] = (env[var], var)
                break
        # other SEAPOSE_* variables are not settings (e.g. a client's token): left alone
    return out


def load_config(path: str | os.PathLike | None = None, env: Mapping[str, str] | None = None,
                overrides: Mapping[str, Any] | None = None) -> Config:
    """Read the effective configuration: defaults, then the TOML file, then env, then ``overrides``.

    Parameters
    ----------
    path : path, optional
        Config file (``--config``); default ``$SEAPOSE_CONFIG``, else
        ``<config dir>/config.toml`` (which may be absent).
    env : mapping, optional
        Environment (default ``os.environ``).
    overrides : mapping, optional
        Command-line values, dotted (``{"server.port": 9000}``) or nested
        (``{"server": {"port": 9000}}``); a None value means "not given" and is skipped.
        Strings are parsed like env values (``"9000"``, ``"off"``, ``"auto"``).

    Returns
    -------
    Config

    Raises
    ------
    ConfigError
        Unknown section or key, or a bad value: ``key``, ``problem`` and ``origin`` say which.
    """
    env = os.environ if env is None else env
    specs = _specs()
    values: dict[str, Any] = {f"{s}.{n}": sp.default for s, d in specs.items() for n, sp in d.items()}
    sources: dict[str, str] = {}
    cwd = Path.cwd()

    file_path: Path | None
    if path is not None:
        file_path, must_exist = Path(path).expanduser(), True
    elif env.get(ENV_CONFIG_FILE):
        file_path, must_exist = Path(env[ENV_CONFIG_FILE]).expanduser(), True
    else:
        file_path, must_exist = default_config_dir(env) / CONFIG_FILE, False
    if not file_path.is_absolute():
        file_path = cwd / file_path
    used_file: Path | None = None
    if must_exist or file_path.exists():
        raw = _read_toml(file_path)
        used_file = file_path
        origin = str(file_path)
        for key, val in _flatten(raw, origin).items():
            section, name = key.rsplit(".", 1)
            values[key] = _coerce(specs[section][name], val, key, origin, text=False,
                                  base_dir=file_path.parent)
            sources[key] = "file"

    for key, (text, var) in _env_values(env).items():
        section, name = key.rsplit(".", 1)
        values[key] = _coerce(specs[section][name], text, key, f"env {var}", text=True, base_dir=cwd)
        sources[key] = "env"

    if overrides:
        for key, val in _flatten(overrides, "cli").items():
            if val is None:
                continue
            section, name = key.rsplit(".", 1)
            spec = specs[section][name]
            if isinstance(val, os.PathLike):
                val = os.fspath(val)
            values[key] = _coerce(spec, val, key, "cli", text=isinstance(val, str), base_dir=cwd)
            sources[key] = "cli"

    _fill_derived(values, env)
    _check_together(values, sources, used_file)
    sections: dict[str, Any] = {}
    outputs: dict[str, Any] = {}
    for section, cls in SECTIONS.items():
        made = cls(**{n: values[f"{section}.{n}"] for n in specs[section]})
        if section.startswith("outputs."):
            outputs[section.split(".", 1)[1]] = made
        else:
            sections[section] = made
    cfg = Config(**sections, outputs=OutputsConfig(**outputs), file=used_file, sources=sources)
    log.debug("configuration: file %s, %d values not default", used_file, len(sources))
    return cfg


def _fill_derived(values: dict[str, Any], env: Mapping[str, str]) -> None:
    if values["paths.config_dir"] is None:
        values["paths.config_dir"] = default_config_dir({k: v for k, v in env.items()
                                                         if k != ENV_CONFIG_DIR})
    cdir: Path = values["paths.config_dir"]
    if values["paths.calibration"] is None:
        values["paths.calibration"] = cdir / CALIBRATION_FILE
    if values["tags.map"] is None:
        values["tags.map"] = cdir / TAGMAP_FILE
    if values["server.token_file"] is None:
        values["server.token_file"] = cdir / TOKEN_FILE
    if values["recording.dir"] is None:
        xdg = env.get("XDG_DATA_HOME")
        home = Path(env["HOME"]) if env.get("HOME") else Path.home()
        base = Path(xdg) if xdg and os.path.isabs(xdg) else home / ".local" / "share"
        values["recording.dir"] = base / "seapose" / "recordings"


def _check_together(values: dict[str, Any], sources: dict[str, str], file: Path | None) -> None:
    def origin(key: str) -> str:
        s = sources.get(key, "default")
        return str(file) if s == "file" and file else s

    if values["source.kind"] == "replay" and values["source.replay"] is None:
        raise ConfigError("source.replay", "required when source.kind = 'replay'", origin("source.kind"))
    if values["server.port"] == values["server.viser_port"]:
        raise ConfigError("server.viser_port", f"must differ from server.port ({values['server.port']})",
                          origin("server.viser_port"))
    lat, lon = values["outputs.mavlink.origin_lat_deg"], values["outputs.mavlink.origin_lon_deg"]
    if (lat is None) != (lon is None):
        key = "outputs.mavlink.origin_lon_deg" if lon is None else "outputs.mavlink.origin_lat_deg"
        raise ConfigError(key, "set origin_lat_deg and origin_lon_deg together (or neither)", origin(key))
    if values["outputs.foxglove.enabled"] and values["outputs.foxglove.port"] in (values["server.port"],
                                                                                  values["server.viser_port"]):
        raise ConfigError("outputs.foxglove.port", "must differ from server.port and server.viser_port",
                          origin("outputs.foxglove.port"))


def source_overrides(spec: str) -> dict[str, Any]:
    """A ``--source`` argument (``sim[:SCENARIO]``, ``sim-uart[:SCENARIO]``, ``live``,
    ``replay:FILE.mcap``) -> overrides for ``load_config``."""
    kind, _, arg = spec.partition(":")
    out: dict[str, Any] = {"source.kind": kind}
    if kind in ("sim", "sim-uart") and arg:
        out["source.scenario"] = arg
    elif kind == "replay":
        out["source.replay"] = arg or None
    elif arg:
        raise ConfigError("source.kind", f"{kind!r} takes no argument, got {spec!r}", "cli")
    return out


def template() -> str:
    """A commented ``config.toml`` with every setting at its default (``seapose config --template``)."""
    lines = ["# seapose configuration (TOML). Every setting is shown commented out (#key = value) at its",
             "# default; uncomment and edit what you need. Env: SEAPOSE_<SECTION>_<KEY> overrides a value.",
             ""]
    for section, specs in _specs().items():
        lines.append(f"[{section}]")
        for name, spec in specs.items():
            lines.append(f"# {spec.describe_doc()}")
            if spec.derived is not None or spec.default is None:
                example = spec.none if spec.none and spec.derived is None else None
                lines.append(f'#{name} = "{example}"' if example else f'#{name} = "..."')
            else:
                lines.append(f"#{name} = {_toml_value(spec.default)}")
        lines.append("")
    return "\n".join(lines)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(v)
    return '"' + str(v).replace("\\", "\\\\").replace('"', '\\"') + '"'
