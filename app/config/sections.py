"""The ``Config`` sections: one frozen dataclass a TOML table, each field a documented ``setting``
with its bounds (``app.config`` gathers them; ``app.config.model`` reads their metadata)."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from calibration_store.schema import FLIPS
from calibration_store.store import CALIBRATION_FILE, TAGMAP_FILE
from core.tag_families import FAMILY_NAMES

log = logging.getLogger(__name__)

TOKEN_FILE = "api_token"  # the name app/auth.py uses inside the config dir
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
    max_regions: int = setting(0, "search at most this many predicted tags a frame, those searched "
                               "longest ago first (0: all; each region costs what a tag does: 4 "
                               "cuts a many-tag frame's detection by a quarter or more on a Pi)",
                               lo=0, hi=64)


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

    rate_hz: float = setting(10.0, "pose updates of the 3D view a second (each is one message set per "
                             "viewer; as often as the dashboard's plot)", lo=1.0, hi=60.0)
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
