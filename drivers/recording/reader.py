"""Reads a seapose MCAP recording (``Recording``: index, messages, ground truth) for the replay
rig (``drivers.recording.replay``), the exporters and the recordings API.

The reader walks the file's records itself (framing only; the records are parsed
by the ``mcap`` package), so it needs no summary: a file cut short by a power
loss is read through its last complete chunk, with a warning. It depends only on
DESIGN.md's channel table: no metadata, channel ids, message order or chunking of
our own writer. Messages are delivered in ``publish_time`` order (their arrival
at the pipeline; ``log_time`` where publish time is 0), ties in file order, so a
replay reproduces the live arrival order. Unknown channels are ignored.
"""

from __future__ import annotations

import bisect
import io
import logging
import os
import struct
from collections import OrderedDict
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Header, Message, Schema
from mcap.stream_reader import CRCValidationError, breakup_chunk

from calibration_store.schema import Calibration, TagMap
from core.geometry import Pose, quat_from_rotvec, quat_mul, quat_normalize, quat_to_rotvec
from drivers.recording import format as rf

log = logging.getLogger(__name__)

MCAP_MAGIC = b"\x89MCAP0\r\n"
_HEADER = struct.Struct("<BQ")
TOPIC_CODES = {topic: i for i, topic in enumerate(rf.CHANNELS)}
_CODE_TOPICS = list(rf.CHANNELS)
EVENT_CODES = (TOPIC_CODES[rf.TOPIC_IMU], TOPIC_CODES[rf.TOPIC_IMAGE])
_GT_MAX_GAP_NS = 500_000_000  # ground truth is not interpolated across longer gaps


@dataclass(frozen=True)
class RawMessage:
    """One message of a known channel, undecoded.

    Attributes
    ----------
    topic : str
    log_time : int
        Sensor time, ns.
    publish_time : int
        Arrival time, ns (``log_time`` when the file has none).
    sequence : int
    data : bytes
    """

    topic: str
    log_time: int
    publish_time: int
    sequence: int
    data: bytes


class Recording:
    """The index of one recording: what it holds and where, in arrival order.

    Parameters
    ----------
    path : str or Path

    Raises
    ------
    RecordingError
        Not an MCAP file, or not a seapose recording (the message lists what is missing).
    OSError
        The file cannot be read.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.warnings: list[str] = []
        self.truncated = False
        self.file_bytes = os.path.getsize(self.path)
        self.read_bytes = 0
        self.library = ""
        self.channels_found: dict[str, dict] = {}  # every topic seen, known or not
        self._schemas: dict[int, Schema] = {}
        self._channel_code: dict[int, int | None] = {}
        self._blocks: list[tuple[int, int, bool]] = []  # (body offset, body length, is_chunk)
        self._cache: OrderedDict[int, list[Message]] = OrderedDict()
        self._fh = open(self.path, "rb")  # noqa: SIM115 - closed in close()
        try:
            self._scan()
            self._build()
        except BaseException:
            self._fh.close()
            raise

    # -- scanning --------------------------------------------------------------------------
    def _scan(self) -> None:
        fh = self._fh
        if fh.read(8) != MCAP_MAGIC:
            raise rf.RecordingError(f"{self.path.name} is not an MCAP file (no MCAP magic at the start)")
        keys, logs, codes, blocks, idxs, seqs = [], [], [], [], [], []
        self._docs: dict[int, list[tuple[int, int, int, bytes]]] = {}  # (key, file idx, log_time, data)
        complete = False
        pos = 8
        while True:
            head = fh.read(9)
            if len(head) < 9:
                break
            opcode, length = _HEADER.unpack(head)
            if pos + 9 + length > self.file_bytes:
                break
            body = fh.read(length)
            if len(body) < length:
                break
            stream = ReadDataStream(io.BytesIO(body))
            try:
                if opcode == Opcode.CHUNK:
                    records = breakup_chunk(Chunk.read(stream), validate_crc=True)
                    block = len(self._blocks)
                    self._blocks.append((pos + 9, length, True))
                    n = 0
                    for rec in records:
                        if isinstance(rec, Message):
                            self._index(rec, block, n, keys, logs, codes, blocks, idxs, seqs)
                            n += 1
                        else:
                            self._define(rec)
                elif opcode == Opcode.MESSAGE:
                    block = len(self._blocks)
                    self._blocks.append((pos + 9, length, False))
                    self._index(Message.read(stream, length), block, 0, keys, logs, codes, blocks, idxs, seqs)
                elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
                    self._define(Schema.read(stream) if opcode == Opcode.SCHEMA else Channel.read(stream))
                elif opcode == Opcode.HEADER:
                    self.library = Header.read(stream).library
                elif opcode in (Opcode.DATA_END, Opcode.FOOTER):
                    complete = True
            except (CRCValidationError, zstandard.ZstdError) as exc:
                self._warn(f"chunk at byte {pos} is corrupt ({exc}); skipped")
            except (McapError, struct.error, UnicodeDecodeError, ValueError) as exc:
                self._warn(f"record at byte {pos} is damaged ({type(exc).__name__}: {exc}); "
                           f"reading stops there")
                self.truncated = True
                break
            pos += 9 + length
            if complete:
                break
        self.read_bytes = pos
        if not complete and not self.truncated:
            self.truncated = True
            self._warn(f"{self.path.name} is cut short (no end-of-data record): read through its last "
                       f"complete chunk, {pos} of {self.file_bytes} bytes")
        self._raw = (keys, logs, codes, blocks, idxs, seqs)

    def _warn(self, msg: str) -> None:
        log.warning("%s", msg)
        self.warnings.append(msg)

    def _define(self, rec) -> None:
        if isinstance(rec, Schema):
            self._schemas[rec.id] = rec
        elif isinstance(rec, Channel) and rec.id not in self._channel_code:
            schema = self._schemas.get(rec.schema_id)
            schema_name = schema.name if schema is not None else None
            info = {"message_encoding": rec.message_encoding, "schema": schema_name, "messages": 0}
            self.channels_found.setdefault(rec.topic, info)
            code = None
            if rec.topic in rf.CHANNELS:
                problem = rf.check_channel(rec.topic, rec.message_encoding, schema_name)
                if problem is None:
                    code = TOPIC_CODES[rec.topic]
                else:
                    self._warn(f"ignoring channel {problem}")
            self._channel_code[rec.id] = code

    def _index(self, msg: Message, block: int, n: int, keys, logs, codes, blocks, idxs, seqs) -> None:
        code = self._channel_code.get(msg.channel_id)
        if code is None:
            return
        topic = _CODE_TOPICS[code]
        self.channels_found[topic]["messages"] += 1
        key = msg.publish_time if msg.publish_time else msg.log_time
        if topic in (rf.TOPIC_CALIBRATION, rf.TOPIC_TAGMAP, rf.TOPIC_CAMERA_CALIBRATION,
                     rf.TOPIC_GROUND_TRUTH):
            self._docs.setdefault(code, []).append((key, len(keys), msg.log_time, msg.data))
        keys.append(key)
        logs.append(msg.log_time)
        codes.append(code)
        blocks.append(block)
        idxs.append(n)
        seqs.append(msg.sequence)

    # -- the index ----------------------------------------------------------------------------
    def _build(self) -> None:
        keys, logs, codes, blocks, idxs, seqs = self._raw
        del self._raw
        n = len(keys)
        file_order = np.arange(n, dtype=np.int64)
        key = np.asarray(keys, dtype=np.int64).reshape(n)
        order = np.lexsort((file_order, key))  # arrival order, ties in file order
        self.key = key[order]
        self.log_time = np.asarray(logs, dtype=np.int64).reshape(n)[order]
        self.code = np.asarray(codes, dtype=np.int8).reshape(n)[order]
        self.block = np.asarray(blocks, dtype=np.int32).reshape(n)[order]
        self.idx = np.asarray(idxs, dtype=np.int32).reshape(n)[order]
        self.sequence = np.asarray(seqs, dtype=np.int64).reshape(n)[order]
        self._check_contents()
        self.calibration, self.tagmap = self._load_docs()
        self._load_ground_truth()
        img = self.code == TOPIC_CODES[rf.TOPIC_IMAGE]
        self.frame_ordinal = np.cumsum(img) - 1
        self.use_sequence = bool(np.any(self.sequence[img] != 0))
        ev = np.isin(self.code, EVENT_CODES)
        self.t_first = int(self.log_time[ev].min())
        self.t_last = int(self.log_time[ev].max())

    def count(self, topic: str) -> int:
        return int(np.count_nonzero(self.code == TOPIC_CODES[topic]))

    def _check_contents(self) -> None:
        missing = []
        for topic in (rf.TOPIC_CALIBRATION, rf.TOPIC_TAGMAP):
            if self.count(topic) == 0:
                missing.append(f"no {topic} message")
        if self.count(rf.TOPIC_IMU) == 0 and self.count(rf.TOPIC_IMAGE) == 0:
            missing.append(f"no {rf.TOPIC_IMU} or {rf.TOPIC_IMAGE} message")
        if missing:
            found = ", ".join(sorted(self.channels_found)) or "none"
            cut = " (the file is cut short before them)" if self.truncated else ""
            raise rf.RecordingError(f"{self.path.name} is not a seapose recording: {'; '.join(missing)}"
                                    f"{cut}; channels found: {found}")

    def _first_doc(self, topic: str) -> bytes | None:
        docs = self._docs.get(TOPIC_CODES[topic])
        if not docs:
            return None
        docs = sorted(docs, key=lambda d: (d[0], d[1]))
        if len({d[3] for d in docs}) > 1:
            self._warn(f"{topic} changes during the recording: the first one is used")
        return docs[0][3]

    def _load_docs(self) -> tuple[Calibration, TagMap]:
        cal_doc = rf.decode_json(self._first_doc(rf.TOPIC_CALIBRATION), rf.TOPIC_CALIBRATION)
        cam_bytes = self._first_doc(rf.TOPIC_CAMERA_CALIBRATION)
        cam_doc = None if cam_bytes is None else rf.decode_camera_calibration(cam_bytes)
        calibration = rf.calibration_from_recording(cal_doc, cam_doc)
        tagmap = rf.tagmap_from_recording(rf.decode_json(self._first_doc(rf.TOPIC_TAGMAP), rf.TOPIC_TAGMAP))
        return calibration, tagmap

    def _load_ground_truth(self) -> None:
        docs = self._docs.pop(TOPIC_CODES[rf.TOPIC_GROUND_TRUTH], [])
        self._docs.clear()
        self.has_ground_truth = bool(docs)
        if not docs:
            return
        times = np.array([d[2] for d in docs], dtype=np.int64)
        poses = [rf.decode_pose(d[3], rf.TOPIC_GROUND_TRUTH)[1] for d in docs]
        o = np.argsort(times, kind="stable")
        self.gt_t = times[o]
        # the same times as Python ints: a frame's look-up bisects them without numpy (its
        # searchsorted cost 0.04-0.8 ms a call inside a replay, against 2 us here)
        self._gt_t_list = self.gt_t.tolist()
        self.gt_p = np.array([poses[i].t for i in o])
        self.gt_q = np.array([poses[i].q_wxyz for i in o])
        self.gt_poses = [poses[i] for i in o]

    def ground_truth(self, t_ns: int) -> Pose | None:
        """``T_world_cam`` of ``/ground_truth/pose`` at ``t_ns`` (interpolated), or None outside it."""
        if not self.has_ground_truth:
            return None
        t = self._gt_t_list
        i = bisect.bisect_left(t, int(t_ns))
        if i < len(t) and t[i] == t_ns:
            return self.gt_poses[i]
        if i == 0 or i == len(t) or t[i] - t[i - 1] > _GT_MAX_GAP_NS:
            return None
        s = (t_ns - t[i - 1]) / (t[i] - t[i - 1])
        p = (1.0 - s) * self.gt_p[i - 1] + s * self.gt_p[i]
        q0, q1 = self.gt_q[i - 1], self.gt_q[i]
        if float(np.dot(q0, q1)) < 0:
            q1 = -q1
        dq = quat_mul(np.array([q0[0], -q0[1], -q0[2], -q0[3]]), q1)
        q = quat_normalize(quat_mul(q0, quat_from_rotvec(s * quat_to_rotvec(dq))))
        return Pose.from_quat(q, p)

    # -- messages ----------------------------------------------------------------------------
    def _block_messages(self, block: int) -> list[Message]:
        msgs = self._cache.get(block)
        if msgs is not None:
            self._cache.move_to_end(block)
            return msgs
        offset, length, is_chunk = self._blocks[block]
        self._fh.seek(offset)
        stream = ReadDataStream(io.BytesIO(self._fh.read(length)))
        if is_chunk:
            msgs = [r for r in breakup_chunk(Chunk.read(stream)) if isinstance(r, Message)]
        else:
            msgs = [Message.read(stream, length)]
        self._cache[block] = msgs
        if len(self._cache) > 8:
            self._cache.popitem(last=False)
        return msgs

    def message(self, i: int) -> RawMessage:
        """The ``i``-th message in arrival order."""
        m = self._block_messages(int(self.block[i]))[int(self.idx[i])]
        return RawMessage(_CODE_TOPICS[int(self.code[i])], int(m.log_time), int(self.key[i]),
                          int(m.sequence), m.data)

    def messages(self, topics: Iterable[str] | None = None, start: int = 0) -> Iterator[RawMessage]:
        """Messages of ``topics`` (all known ones when None) in arrival order, from position ``start``."""
        wanted = None if topics is None else np.array([TOPIC_CODES[t] for t in topics], dtype=np.int8)
        sel = np.arange(start, len(self.key))
        if wanted is not None:
            sel = sel[np.isin(self.code[start:], wanted)]
        for i in sel:
            yield self.message(int(i))

    def __len__(self) -> int:
        return len(self.key)

    def summary(self) -> dict:
        """Channels (with counts), duration and the truncation flag, JSON-ready."""
        return {
            "path": str(self.path),
            "bytes": self.file_bytes,
            "duration_s": round((self.t_last - self.t_first) / 1e9, 3),
            "start_ns": self.t_first,
            "end_ns": self.t_last,
            "channels": {t: dict(v) for t, v in sorted(self.channels_found.items())},
            "truncated": self.truncated,
            "warnings": list(self.warnings),
        }

    def close(self) -> None:
        self._cache.clear()
        self._fh.close()


def describe_recording(path: str | Path) -> dict:
    """Name, size, duration and channels (with message counts) of a recording, for listings.

    A complete file is described from its MCAP summary (cheap); a file without one
    (cut short, or still being written) is indexed with ``Recording``.

    Returns
    -------
    dict
        ``{"name", "bytes", "duration_s", "channels": {topic: count}, "complete", "error"}``;
        ``error`` is set (and the rest partly None) when the file is not a readable recording.
    """
    from mcap.reader import make_reader

    path = Path(path)
    out: dict = {"name": path.name, "bytes": path.stat().st_size, "duration_s": None, "channels": {},
                 "complete": False, "error": None}
    try:
        with open(path, "rb") as fh:
            summary = make_reader(fh).get_summary()
    except Exception:  # noqa: BLE001 - no usable summary: index the file instead
        summary = None
    if summary is not None and summary.statistics is not None:
        st = summary.statistics
        out["channels"] = {ch.topic: int(st.channel_message_counts.get(cid, 0))
                           for cid, ch in sorted(summary.channels.items())}
        if st.message_count:
            out["duration_s"] = round((st.message_end_time - st.message_start_time) / 1e9, 3)
        out["complete"] = True
        return out
    try:
        rec = Recording(path)
    except (rf.RecordingError, OSError) as exc:
        out["error"] = str(exc)
        return out
    try:
        s = rec.summary()
        out["duration_s"] = s["duration_s"]
        out["channels"] = {t: v["messages"] for t, v in s["channels"].items()}
    finally:
        rec.close()
    return out
