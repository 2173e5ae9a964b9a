"""Footage of one's own as sensor events: a video file, a folder of stills, a BNO055 CSV log.

Every reader puts its samples on one *footage clock*, in seconds: a video's container time
(or ``i / fps``), the time stamps in the stills' file names or EXIF (or ``i / fps``), and a CSV
log's own time column plus an offset the user gives (``t_footage = t_csv + offset``). Stills
named with epoch times and a logger on the same clock then line up with offset 0.

- ``read_video``: mp4, avi, mkv... through OpenCV (FFmpeg); time stamps from the container
  (``CAP_PROP_POS_MSEC``), or ``fps`` when given (or when the container has none).
- ``read_images``: a folder of JPEG/PNG/... stills, sorted by name; time stamps from the names
  (the last number of the stem: with a decimal point it is seconds, an integer of 10, 13, 16 or 19
  digits is epoch s, ms, us or ns), else EXIF ``DateTimeOriginal`` (+ ``SubSecTimeOriginal``),
  else ``fps``. JPEG and PNG bytes go into the recording unchanged.
- ``read_bno055_csv``: a BNO055 log with named columns and units, raw register counts
  (datasheet 3.6.4/3.6.5 LSB scales, the chip's default unit selection) or SI.

Bad input raises ``FootageError`` naming the file, the row or the column.
"""

from __future__ import annotations

import csv
import logging
import math
import re
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

import cv2
import numpy as np

from core.geometry import quat_normalize, quat_to_rotmat
from core.samples import CalibLevels, ImuSample
from drivers.bno055 import registers as reg

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp", ".pgm", ".ppm")
PASS_THROUGH = (".jpg", ".jpeg", ".png")  # stored as they are: the recording format's two codecs
GRAVITY = 9.80665


class FootageError(ValueError):
    """Footage, a log or its options cannot be read as asked; the message says where."""


@dataclass(frozen=True)
class FootageFrame:
    """One frame of footage.

    Attributes
    ----------
    t_s : float              footage clock, s
    image : numpy.ndarray    (H, W) grey or (H, W, 3) BGR, uint8
    encoded : bytes or None  the file's own JPEG/PNG bytes, when they can be stored as they are
    source : str             file name and frame index, for messages
    """

    t_s: float
    image: np.ndarray
    encoded: bytes | None
    source: str


def _check_fps(fps: float | None) -> None:
    if fps is not None and not (math.isfinite(fps) and 0 < fps <= 10_000):
        raise FootageError(f"--fps must be a frame rate > 0, got {fps!r}")


# ---------------------------------------------------------------------- video
def read_video(path: str | Path, *, fps: float | None = None) -> Iterator[FootageFrame]:
    """Frames of a video file with their footage times (see the module docstring)."""
    _check_fps(fps)
    path = Path(path)
    if not path.is_file():
        raise FootageError(f"{path}: no such video file")
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise FootageError(f"{path}: OpenCV cannot open it as a video (mp4, avi, mkv ...)")
    try:
        container_fps = cap.get(cv2.CAP_PROP_FPS)
        use_fps = fps
        last = -math.inf
        i = 0
        while True:
            ok, image = cap.read()
            if not ok:
                break
            if use_fps is None:
                t = cap.get(cv2.CAP_PROP_POS_MSEC) / 1e3
                if not math.isfinite(t) or t <= last or (i > 0 and t == 0.0):
                    # no usable container stamps: the nominal rate, said once
                    if not (math.isfinite(container_fps) and container_fps > 0):
                        raise FootageError(f"{path}: the container has no usable time stamps or frame "
                                           "rate: give --fps")
                    log.warning("%s: container time stamps unusable at frame %d; using its %.3f fps",
                                path.name, i, container_fps)
                    use_fps = container_fps
                    t = i / use_fps
            else:
                t = i / use_fps
            last = t
            yield FootageFrame(t, image, None, f"{path.name} frame {i}")
            i += 1
        if i == 0:
            raise FootageError(f"{path}: no frame could be decoded")
    finally:
        cap.release()


# ---------------------------------------------------------------------- stills
_NUMBER = re.compile(r"\d+(?:\.\d+)?")
_EPOCH_DIGITS = {10: 1.0, 13: 1e-3, 16: 1e-6, 19: 1e-9}


def name_time(stem: str) -> float | None:
    """Seconds from the last number of a file stem, or None when it does not look like a time."""
    found = _NUMBER.findall(stem)
    if not found:
        return None
    num = found[-1]
    if "." in num:
        return float(num)
    scale = _EPOCH_DIGITS.get(len(num))
    return None if scale is None else int(num) * scale


def exif_time(path: Path) -> float | None:
    """POSIX seconds of EXIF DateTimeOriginal (+ SubSecTimeOriginal), local time as UTC; None if absent."""
    from PIL import Image

    try:
        with Image.open(path) as im:
            exif = im.getexif()
            sub = exif.get_ifd(0x8769)  # the Exif IFD holds DateTimeOriginal and its sub-seconds
    except (OSError, ValueError):
        return None
    stamp = sub.get(0x9003) or exif.get(0x0132)  # DateTimeOriginal, else DateTime
    if not stamp:
        return None
    try:
        t = datetime.strptime(str(stamp).strip(), "%Y:%m:%d %H:%M:%S").timestamp()
    except ValueError:
        return None
    frac = str(sub.get(0x9291, "") or "").strip()  # SubSecTimeOriginal
    if frac.isdigit():
        t += int(frac) / 10 ** len(frac)
    return t


def _natural_key(p: Path) -> list:
    return [int(s) if s.isdigit() else s for s in re.split(r"(\d+)", p.name)]


def image_files(folder: str | Path) -> list[Path]:
    """The stills of ``folder`` (by suffix), in natural name order."""
    folder = Path(folder)
    if not folder.is_dir():
        raise FootageError(f"{folder}: no such folder")
    files = sorted((p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES),
                   key=_natural_key)
    if not files:
        raise FootageError(f"{folder}: no images ({', '.join(IMAGE_SUFFIXES)})")
    return files


def image_times(files: list[Path], *, fps: float | None = None) -> tuple[list[float], str]:
    """(footage times, where they came from: "fps", "names" or "exif")."""
    _check_fps(fps)
    if fps is not None:
        return [i / fps for i in range(len(files))], "fps"
    for how, get in (("names", lambda p: name_time(p.stem)), ("exif", exif_time)):
        ts = [get(p) for p in files]
        if all(t is not None for t in ts):
            bad = next((i for i in range(1, len(ts)) if ts[i] <= ts[i - 1]), None)
            if bad is None:
                return ts, how
            log.warning("time stamps from the %s do not increase at %s; not used", how, files[bad].name)
    raise FootageError(f"{files[0].parent}: no increasing time stamps in the file names (e.g. "
                       "1712345678.123.png, or epoch ms/us/ns) or EXIF: give --fps")


def read_images(folder: str | Path, *, fps: float | None = None,
                skipped: list[str] | None = None) -> Iterator[FootageFrame]:
    """Frames of a folder of stills with their footage times (see the module docstring).

    A file that does not decode is left out and named in ``skipped`` (and the log).
    """
    files = image_files(folder)
    times, how = image_times(files, fps=fps)
    log.info("%d images in %s, time stamps from %s", len(files), Path(folder), how)
    for p, t in zip(files, times, strict=True):
        data = p.read_bytes()
        image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
        if image is None:
            msg = f"{p.name}: not a readable image, left out"
            log.warning("%s", msg)
            if skipped is not None:
                skipped.append(msg)
            continue
        if image.dtype != np.uint8:  # 16-bit stills: scale to 8 bits
            image = cv2.convertScaleAbs(image, alpha=255.0 / max(float(image.max()), 1.0))
        if image.ndim == 3 and image.shape[2] == 4:
            image = cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
        keep = data if p.suffix.lower() in PASS_THROUGH and image.dtype == np.uint8 else None
        yield FootageFrame(float(t), image, keep, p.name)


# ---------------------------------------------------------------------- BNO055 CSV
IMU_KEYS = ("t", "ax", "ay", "az", "gx", "gy", "gz", "mx", "my", "mz", "qw", "qx", "qy", "qz", "temp",
            "cal_sys", "cal_gyro", "cal_accel", "cal_mag")
REQUIRED_KEYS = ("t", "ax", "ay", "az", "gx", "gy", "gz")
# value in the log -> SI factor (counts: BNO055 datasheet 3.6.4 / 3.6.5, default UNIT_SEL)
ACCEL_UNITS = {"mps2": 1.0, "g": GRAVITY, "mg": GRAVITY / 1000.0, "counts": 1.0 / reg.ACC_LSB_PER_MS2}
GYRO_UNITS = {"radps": 1.0, "dps": reg.DEG, "counts": reg.DEG / reg.GYR_LSB_PER_DPS,
              "counts_rps": 1.0 / reg.GYR_LSB_PER_RPS}
MAG_UNITS = {"ut": 1.0, "counts": 1.0 / reg.MAG_LSB_PER_UT}
QUAT_UNITS = {"unit": 1.0, "counts": 1.0 / reg.QUA_LSB}
TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}


@dataclass(frozen=True)
class ImuCsvFormat:
    """How to read a BNO055 CSV log.

    Attributes
    ----------
    columns : dict[str, str]
        ``IMU_KEYS`` -> the column's header name, or its 0-based index as digits (headerless
        files). Keys left out default to their own name when the header has it.
    units : "si" or "counts"
        The default for every vector: SI (m/s^2, rad/s, uT, unit quaternion) or the chip's raw
        register counts (100 LSB per m/s^2, 16 LSB per deg/s, 16 LSB per uT, 2^14 per unit).
    accel_unit, gyro_unit, mag_unit, quat_unit : str or None
        Per-vector overrides (``ACCEL_UNITS``, ``GYRO_UNITS`` ...).
    time_unit : str
        Of the time column (``TIME_UNITS``).
    offset_s : float
        ``t_footage = t_csv + offset_s``.
    """

    columns: dict
    units: str = "si"
    accel_unit: str | None = None
    gyro_unit: str | None = None
    mag_unit: str | None = None
    quat_unit: str | None = None
    time_unit: str = "s"
    offset_s: float = 0.0

    def factors(self) -> dict[str, float]:
        counts = self.units == "counts"
        picks = (("accel", self.accel_unit, ACCEL_UNITS, "counts" if counts else "mps2"),
                 ("gyro", self.gyro_unit, GYRO_UNITS, "counts" if counts else "radps"),
                 ("mag", self.mag_unit, MAG_UNITS, "counts" if counts else "ut"),
                 ("quat", self.quat_unit, QUAT_UNITS, "counts" if counts else "unit"),
                 ("time", self.time_unit, TIME_UNITS, "s"))
        if self.units not in ("si", "counts"):
            raise FootageError(f"--imu-units must be si or counts, got {self.units!r}")
        out = {}
        for name, given, table, default in picks:
            unit = default if given is None else given
            if unit not in table:
                raise FootageError(f"--imu-{name}-unit must be one of {', '.join(table)}, got {unit!r}")
            out[name] = table[unit]
        return out


def parse_columns(text: str | None) -> dict[str, str]:
    """``"t=time,ax=acc_x,..."`` -> {"t": "time", "ax": "acc_x", ...}."""
    out: dict[str, str] = {}
    for part in (text or "").split(","):
        part = part.strip()
        if not part:
            continue
        key, sep, col = part.partition("=")
        key, col = key.strip(), col.strip()
        if not sep or not col:
            raise FootageError(f"--imu-columns: {part!r} is not KEY=COLUMN")
        if key not in IMU_KEYS:
            raise FootageError(f"--imu-columns: unknown key {key!r} (keys: {', '.join(IMU_KEYS)})")
        out[key] = col
    return out


def _is_number(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def read_bno055_csv(path: str | Path, fmt: ImuCsvFormat) -> list[ImuSample]:
    """The samples of a BNO055 CSV log, in SI and on the footage clock (``t_ns`` = its seconds x 1e9).

    Raises
    ------
    FootageError
        A missing column, a non-number (row and column named), a time that goes backwards.
    """
    path = Path(path)
    f = fmt.factors()
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise FootageError(f"{path}: cannot read the IMU log ({exc})") from exc
    rows = [r for r in csv.reader(text.splitlines(), skipinitialspace=True)
            if r and any(c.strip() for c in r)]
    if not rows:
        raise FootageError(f"{path}: empty IMU log")
    header = None if all(_is_number(c) for c in rows[0]) else [c.strip() for c in rows[0]]
    body = rows if header is None else rows[1:]
    index: dict[str, int] = {}
    for key in IMU_KEYS:
        col = fmt.columns.get(key)
        if col is None and header is not None and key in header:
            col = key
        if col is None:
            continue
        if col.isdigit():
            index[key] = int(col)
        elif header is not None and col in header:
            index[key] = header.index(col)
        else:
            have = ", ".join(header) if header else "(no header row)"
            raise FootageError(f"{path}: no column {col!r} for {key} (columns: {have})")
    missing = [k for k in REQUIRED_KEYS if k not in index]
    if missing:
        raise FootageError(f"{path}: no column for {', '.join(missing)}: name them with --imu-columns "
                           f"(e.g. t=time,ax=acc_x,...; columns: {', '.join(header or [])})")
    groups = [k for k in (("mx", "my", "mz"), ("qw", "qx", "qy", "qz")) if any(c in index for c in k)]
    for g in groups:
        if not all(c in index for c in g):
            raise FootageError(f"{path}: give all of {', '.join(g)} or none")
    line0 = 1 if header is None else 2
    samples: list[ImuSample] = []
    last_t = -math.inf
    for n, row in enumerate(body, start=line0):
        def num(key: str, row=row, n=n) -> float:
            i = index[key]
            try:
                v = float(row[i])
            except (IndexError, ValueError):
                cell = row[i] if i < len(row) else "(missing)"
                raise FootageError(f"{path} line {n}: {key} (column {i}) is not a number: {cell!r}") from None
            if not math.isfinite(v):
                raise FootageError(f"{path} line {n}: {key} is not finite: {v}")
            return v

        t = num("t") * f["time"] + fmt.offset_s
        if t <= last_t:
            raise FootageError(f"{path} line {n}: time {t:.6f} s does not increase (previous {last_t:.6f} s)")
        last_t = t
        accel = np.array([num(k) for k in ("ax", "ay", "az")]) * f["accel"]
        gyro = np.array([num(k) for k in ("gx", "gy", "gz")]) * f["gyro"]
        mag = np.array([num(k) for k in ("mx", "my", "mz")]) * f["mag"] if "mx" in index else np.zeros(3)
        if "qw" in index:
            q = quat_normalize(np.array([num(k) for k in ("qw", "qx", "qy", "qz")]) * f["quat"])
            gravity = quat_to_rotmat(q).T @ np.array([0.0, 0.0, GRAVITY])
        else:
            q, gravity = np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3)
        levels = {k: int(num(f"cal_{k}")) for k in ("sys", "gyro", "accel", "mag") if f"cal_{k}" in index}
        samples.append(ImuSample(
            t_ns=int(round(t * 1e9)), accel=accel, gyro=gyro, mag=mag, quat_wxyz=q, gravity=gravity,
            lin_accel=accel - gravity if "qw" in index else np.zeros(3),
            temp_c=num("temp") if "temp" in index else 25.0,
            calib=CalibLevels(**{k: min(max(v, 0), 3) for k, v in levels.items()})))
    if not samples:
        raise FootageError(f"{path}: no samples")
    return samples
