"""The seapose recording format (DESIGN.md "Recordings"): channel names, schemas and codecs.

Shared by the writer (``drivers.recording.writer``), the reader (``drivers.recording.reader``)
and the exporters, so that both sides agree byte for byte. Nothing here touches files or threads.



Channels (MCAP, zstd chunks; ``log_time`` = sensor time ``t_ns``; ``publish_time`` =
when the message arrived at the pipeline):

========================  ==========  ==================================
topic                     encoding    content
========================  ==========  ==================================
``/imu``                  json        ``ImuSample.to_record()``
``/camera/image``         protobuf    ``foxglove.CompressedImage`` (png/jpeg)
``/camera/calibration``   protobuf    ``foxglove.CameraCalibration``
``/calibration``          json        calibration.json in force
``/tagmap``               json        tagmap.json in force
``/ground_truth/pose``    protobuf    ``foxglove.PoseInFrame`` (simulation)
``/estimate/pose``        protobuf    ``foxglove.PoseInFrame`` (live fused)
========================  ==========  ==================================
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, replace

import numpy as np
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration as PbCameraCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage as PbCompressedImage
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame as PbPoseInFrame
from mcap_protobuf.schema import build_file_descriptor_set

from calibration_store.schema import Calibration, CameraCalibration, SchemaError, TagMap
from core.errors import SourceError
from core.geometry import Pose
from core.samples import ImuSample

log = logging.getLogger(__name__)

TOPIC_IMU = "/imu"
TOPIC_IMAGE = "/camera/image"
TOPIC_CAMERA_CALIBRATION = "/camera/calibration"
TOPIC_CALIBRATION = "/calibration"
TOPIC_TAGMAP = "/tagmap"
TOPIC_GROUND_TRUTH = "/ground_truth/pose"
TOPIC_ESTIMATE = "/estimate/pose"

PROFILE = ""  # no ROS profile: plain MCAP
LIBRARY = "seapose"
CAM_FRAME_ID = "cam"
WORLD_FRAME_ID = "world"


class RecordingError(SourceError):
    """A file is not a readable seapose recording; the message says what is missing or wrong.

    A ``core.errors.SourceError`` (so ``--source replay:FILE`` refusals are reported
    like any unusable source), hence also a ``ValueError``.
    """


@dataclass(frozen=True)
class ChannelSpec:
    """What DESIGN.md's table fixes for one topic.

    Attributes
    ----------
    topic : str
    message_encoding : str
        MCAP message encoding, ``"json"`` or ``"protobuf"``.
    schema_name : str
        Protobuf full name for protobuf channels; a descriptive name for json channels.
    schema_encoding : str
        ``"protobuf"`` (a FileDescriptorSet) or ``"jsonschema"``.
    """

    topic: str
    message_encoding: str
    schema_name: str
    schema_encoding: str

    def schema_data(self) -> bytes:
        """The schema record's payload for this channel."""
        if self.schema_encoding == "protobuf":
            return build_file_descriptor_set(_PB_CLASSES[self.schema_name]).SerializeToString()
        return json.dumps(_JSON_SCHEMAS[self.schema_name], sort_keys=True).encode()


_PB_CLASSES = {
    "foxglove.CompressedImage": PbCompressedImage,
    "foxglove.CameraCalibration": PbCameraCalibration,
    "foxglove.PoseInFrame": PbPoseInFrame,
}

_VEC3 = {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3}
_JSON_SCHEMAS: dict[str, dict] = {
    "seapose.Imu": {
        "title": "seapose.Imu",
        "description": "One BNO055 sample (SI units, imu frame); see DESIGN.md",
        "type": "object",
        "properties": {
            "t_ns": {"type": "integer"},
            "accel": _VEC3, "gyro": _VEC3, "mag": _VEC3, "gravity": _VEC3, "lin_accel": _VEC3,
            "quat_wxyz": {"type": "array", "items": {"type": "number"}, "minItems": 4, "maxItems": 4},
            "temp_c": {"type": "number"},
            "calib": {"type": "object", "properties": {k: {"type": "integer"}
                                                        for k in ("sys", "gyro", "accel", "mag")}},
        },
        "required": ["t_ns", "accel", "gyro"],
    },
    "seapose.Calibration": {"title": "seapose.Calibration", "type": "object",
                            "description": "calibration.json (schema seapose.calibration/1)"},
    "seapose.TagMap": {"title": "seapose.TagMap", "type": "object",
                       "description": "tagmap.json (schema seapose.tagmap/1)"},
}

CHANNELS: dict[str, ChannelSpec] = {
    TOPIC_IMU: ChannelSpec(TOPIC_IMU, "json", "seapose.Imu", "jsonschema"),
    TOPIC_IMAGE: ChannelSpec(TOPIC_IMAGE, "protobuf", "foxglove.CompressedImage", "protobuf"),
    TOPIC_CAMERA_CALIBRATION: ChannelSpec(TOPIC_CAMERA_CALIBRATION, "protobuf",
                                          "foxglove.CameraCalibration", "protobuf"),
    TOPIC_CALIBRATION: ChannelSpec(TOPIC_CALIBRATION, "json", "seapose.Calibration", "jsonschema"),
    TOPIC_TAGMAP: ChannelSpec(TOPIC_TAGMAP, "json", "seapose.TagMap", "jsonschema"),
    TOPIC_GROUND_TRUTH: ChannelSpec(TOPIC_GROUND_TRUTH, "protobuf", "foxglove.PoseInFrame", "protobuf"),
    TOPIC_ESTIMATE: ChannelSpec(TOPIC_ESTIMATE, "protobuf", "foxglove.PoseInFrame", "protobuf"),
}


def check_channel(topic: str, message_encoding: str, schema_name: str | None) -> str | None:
    """Why a channel on a known topic cannot be read, or None if it can.

    Only the message encoding and, for protobuf, the message type matter: a json
    channel may carry any schema (or none), as another tool may have written it.
    """
    spec = CHANNELS[topic]
    if message_encoding != spec.message_encoding:
        return f"{topic}: message encoding is {message_encoding!r}, expected {spec.message_encoding!r}"
    if spec.message_encoding == "protobuf" and schema_name != spec.schema_name:
        return f"{topic}: schema is {schema_name!r}, expected {spec.schema_name!r}"
    return None


# -- time -----------------------------------------------------------------------------------
def _set_stamp(stamp, t_ns: int) -> None:
    stamp.seconds, stamp.nanos = divmod(int(t_ns), 1_000_000_000)


def _stamp_ns(stamp) -> int:
    return int(stamp.seconds) * 1_000_000_000 + int(stamp.nanos)


# -- json channels ---------------------------------------------------------------------------
def encode_json(doc: dict) -> bytes:
    """A json channel's payload (compact, UTF-8; floats round-trip exactly)."""
    return json.dumps(doc, separators=(",", ":"), allow_nan=False).encode()


def decode_json(data: bytes, topic: str) -> dict:
    try:
        doc = json.loads(data)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise RecordingError(f"{topic}: message is not valid JSON ({exc})") from exc
    if not isinstance(doc, dict | list):
        raise RecordingError(f"{topic}: message must be a JSON object")
    return doc


def encode_imu(sample: ImuSample) -> bytes:
    return encode_json(sample.to_record())


def decode_imu(data: bytes) -> ImuSample:
    doc = decode_json(data, TOPIC_IMU)
    try:
        return ImuSample.from_record(doc)
    except (KeyError, TypeError, ValueError) as exc:
        raise RecordingError(f"{TOPIC_IMU}: bad sample ({type(exc).__name__}: {exc})") from exc


# -- images ---------------------------------------------------------------------------------
def image_format(data: bytes) -> str:
    """``"png"`` or ``"jpeg"`` from the encoded bytes' signature; RecordingError otherwise."""
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        return "png"
    if data[:3] == b"\xff\xd8\xff":
        return "jpeg"
    raise RecordingError("image is neither PNG nor JPEG")


def encode_pixels(image: np.ndarray, fmt: str = "png", *, jpeg_quality: int = 90) -> bytes:
    """Compress a (H, W) grey or (H, W, 3) BGR uint8 image; PNG is lossless."""
    import cv2

    if fmt == "png":
        ok, buf = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    elif fmt == "jpeg":
        ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
    else:
        raise ValueError(f"image format must be 'png' or 'jpeg', got {fmt!r}")
    if not ok:
        raise ValueError(f"could not encode a {image.shape} {image.dtype} image as {fmt}")
    return buf.tobytes()


def decode_pixels(data: bytes) -> np.ndarray:
    """PNG/JPEG bytes -> (H, W) grey or (H, W, 3) BGR uint8 (colour and grey both accepted)."""
    import cv2

    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise RecordingError(f"{TOPIC_IMAGE}: image data could not be decoded")
    if image.dtype != np.uint8:
        image = cv2.convertScaleAbs(image, alpha=255.0 / max(1.0, float(np.iinfo(image.dtype).max)))
    if image.ndim == 3 and image.shape[2] == 4:
        image = cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
    elif image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    return image


def encode_image(t_ns: int, data: bytes) -> bytes:
    """``foxglove.CompressedImage`` around already-compressed PNG/JPEG ``data``."""
    msg = PbCompressedImage(frame_id=CAM_FRAME_ID, data=data, format=image_format(data))
    _set_stamp(msg.timestamp, t_ns)
    return msg.SerializeToString()


def decode_image(data: bytes) -> tuple[int, bytes]:
    """``foxglove.CompressedImage`` -> (timestamp ns, compressed bytes)."""
    msg = PbCompressedImage()
    try:
        msg.ParseFromString(data)
    except Exception as exc:  # noqa: BLE001 - protobuf raises its own DecodeError
        raise RecordingError(f"{TOPIC_IMAGE}: not a foxglove.CompressedImage ({exc})") from exc
    return _stamp_ns(msg.timestamp), msg.data


# -- camera intrinsics -------------------------------------------------------------------------
def encode_camera_calibration(t_ns: int, camera: CameraCalibration) -> bytes:
    """``foxglove.CameraCalibration`` (plumb_bob, R = I, P = [K | 0]) of the recorded frames."""
    K = np.asarray(camera.K, float)
    P = np.zeros((3, 4))
    P[:, :3] = K
    msg = PbCameraCalibration(
        frame_id=CAM_FRAME_ID,
        width=int(camera.image_size[0]),
        height=int(camera.image_size[1]),
        distortion_model=camera.model,
        D=[float(v) for v in camera.dist],
        K=[float(v) for v in K.reshape(9)],
        R=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        P=[float(v) for v in P.reshape(12)],
    )
    _set_stamp(msg.timestamp, t_ns)
    return msg.SerializeToString()


def decode_camera_calibration(data: bytes) -> dict:
    """``foxglove.CameraCalibration`` -> calibration.json's ``camera`` part (image_size, K, dist, model)."""
    msg = PbCameraCalibration()
    try:
        msg.ParseFromString(data)
    except Exception as exc:  # noqa: BLE001
        raise RecordingError(f"{TOPIC_CAMERA_CALIBRATION}: not a foxglove.CameraCalibration ({exc})") from exc
    if len(msg.K) != 9:
        raise RecordingError(f"{TOPIC_CAMERA_CALIBRATION}: K must have 9 values, has {len(msg.K)}")
    model = msg.distortion_model or "plumb_bob"
    return {"image_size": [int(msg.width), int(msg.height)],
            "K": [list(msg.K[0:3]), list(msg.K[3:6]), list(msg.K[6:9])],
            "dist": list(msg.D) if len(msg.D) else [0.0] * 5,
            "model": model}


def calibration_from_recording(calibration_doc, camera_doc: dict | None) -> Calibration:
    """The calibration a replay must use: ``/calibration``, with ``/camera/calibration``'s intrinsics.

    Parameters
    ----------
    calibration_doc : dict or list
        The decoded ``/calibration`` message (calibration.json).
    camera_doc : dict or None
        ``decode_camera_calibration`` of the first ``/camera/calibration`` message.

    Raises
    ------
    RecordingError
        Either document is refused by ``calibration_store.schema``; the message names the field.
    """
    try:
        cal = Calibration.from_dict(calibration_doc)
    except (SchemaError, KeyError, TypeError) as exc:
        raise RecordingError(f"{TOPIC_CALIBRATION}: {exc}") from exc
    if camera_doc is None:
        return cal
    merged = cal.camera.to_dict()
    merged.update(camera_doc)
    try:
        camera = CameraCalibration.from_dict(merged, where=TOPIC_CAMERA_CALIBRATION)
    except SchemaError as exc:
        raise RecordingError(str(exc)) from exc
    return replace(cal, camera=camera)


def tagmap_from_recording(doc) -> TagMap:
    try:
        return TagMap.from_dict(doc)
    except (SchemaError, KeyError, TypeError) as exc:
        raise RecordingError(f"{TOPIC_TAGMAP}: {exc}") from exc


# -- poses ----------------------------------------------------------------------------------
def encode_pose(t_ns: int, T_world_cam: Pose, frame_id: str = WORLD_FRAME_ID) -> bytes:
    """``foxglove.PoseInFrame`` of ``T_world_cam`` (the camera's pose in ``frame_id``)."""
    msg = PbPoseInFrame(frame_id=frame_id)
    _set_stamp(msg.timestamp, t_ns)
    p, q = T_world_cam.t, T_world_cam.q_wxyz
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(v) for v in p)
    o = msg.pose.orientation
    o.w, o.x, o.y, o.z = (float(v) for v in q)
    return msg.SerializeToString()


def decode_pose(data: bytes, topic: str = TOPIC_GROUND_TRUTH) -> tuple[int, Pose, str]:
    """``foxglove.PoseInFrame`` -> (timestamp ns, pose, frame_id)."""
    msg = PbPoseInFrame()
    try:
        msg.ParseFromString(data)
    except Exception as exc:  # noqa: BLE001
        raise RecordingError(f"{topic}: not a foxglove.PoseInFrame ({exc})") from exc
    o, p = msg.pose.orientation, msg.pose.position
    q = np.array([o.w, o.x, o.y, o.z])
    if not np.isfinite(q).all() or np.linalg.norm(q) < 1e-9:
        raise RecordingError(f"{topic}: orientation is not a quaternion")
    return _stamp_ns(msg.timestamp), Pose.from_quat(q, [p.x, p.y, p.z]), msg.frame_id
