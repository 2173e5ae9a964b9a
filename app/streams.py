"""Server-sent events: one bounded, oldest-dropping queue per client, coalesced to 10-30 messages/s."""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

log = logging.getLogger(__name__)

# Per event name: the longest gap between two messages of that name on one stream is
# not bounded, the shortest is (1 - DUE_EARLY)/rate. 10 + 10 + 5 + 1 = 26 messages/s at most.
DEFAULT_RATES_HZ: dict[str, float] = {"pose": 10.0, "imu": 10.0, "detections": 5.0, "status": 1.0}
# A message may go out this fraction of its period early: messages published together at the
# stream's rates (``app.outputs.sse``) then go out together despite the threads' wake-up jitter,
# instead of the stream waking again a millisecond later for the one not quite due.
DUE_EARLY = 0.1
KEEPALIVE_S = 5.0  # a comment line this often finds clients that left while nothing happens
IDLE_WAIT_S = 0.25  # a stream with nothing to send looks at its end time and ``stop`` this often


class StreamLimitReached(Exception):
    """Raised by ``StreamHub.acquire`` when every stream slot of a kind is taken (or this client's share)."""

    def __init__(self, kind: str, limit: int, *, per_client: bool = False):
        who = " from this address" if per_client else ""
        super().__init__(f"too many concurrent {kind} streams{who} (limit {limit}); close one and retry")
        self.kind = kind
        self.limit = limit
        self.per_client = per_client


@dataclass
class _Slot:
    kind: str
    client: str | None = None
    opened_at: float = field(default_factory=time.monotonic)
    released: bool = False


class StreamHub:
    """Counts open long-lived streams per kind and refuses past a cap.

    Parameters
    ----------
    limits : dict[str, int]
        Most concurrent streams per kind, e.g. ``{"sse": 16, "mjpeg": 6}``.
    per_client : dict[str, int], optional
        Most concurrent streams per kind from one client address (default: half of
        ``limits``, at least 1), so that one machine, e.g. with sockets it never reads,
        cannot take every slot while the server waits for its buffers to fill.
    """

    def __init__(self, limits: dict[str, int], per_client: dict[str, int] | None = None):
        self.limits = dict(limits)
        self.per_client = {k: max(1, v // 2) for k, v in limits.items()}
        self.per_client.update(per_client or {})
        self._lock = threading.Lock()
        self._open: dict[str, int] = {k: 0 for k in limits}
        self._by_client: dict[tuple[str, str], int] = {}
        self.refused: dict[str, int] = {k: 0 for k in limits}
        self.dropped_messages = 0

    def acquire(self, kind: str, client: str | None = None) -> _Slot:
        """Take a slot of ``kind`` for ``client`` (its address) or raise ``StreamLimitReached``."""
        with self._lock:
            if self._open[kind] >= self.limits[kind]:
                self.refused[kind] += 1
                raise StreamLimitReached(kind, self.limits[kind])
            if client is not None:
                n = self._by_client.get((kind, client), 0)
                if n >= self.per_client[kind]:
                    self.refused[kind] += 1
                    raise StreamLimitReached(kind, self.per_client[kind], per_client=True)
                self._by_client[(kind, client)] = n + 1
            self._open[kind] += 1
        return _Slot(kind, client)

    def release(self, slot: _Slot | None) -> None:
        """Give a slot back; a second release of the same slot (or of None) does nothing."""
        if slot is None:
            return
        with self._lock:
            if slot.released:
                return
            slot.released = True
            self._open[slot.kind] = max(0, self._open[slot.kind] - 1)
            if slot.client is not None:
                key = (slot.kind, slot.client)
                n = self._by_client.get(key, 0) - 1
                if n > 0:
                    self._by_client[key] = n
                else:
                    self._by_client.pop(key, None)

    def add_dropped(self, n: int) -> None:
        if n:
            with self._lock:
                self.dropped_messages += n

    def stats(self) -> dict:
        with self._lock:
            return {"open": dict(self._open), "limits": dict(self.limits),
                    "per_client": dict(self.per_client), "refused": dict(self.refused),
                    "dropped_messages": self.dropped_messages}


def refused_response(exc: StreamLimitReached):
    """The JSON 503 a stream gets when every slot of its kind is taken (inside a request)."""
    from flask import jsonify

    resp = jsonify(error=str(exc))
    resp.status_code = 503
    resp.headers["Retry-After"] = "5"
    return resp


MJPEG_BOUNDARY = "seaposeframe"
MJPEG_RESEND_S = 1.0  # with no new frame, send one again this often (finds clients that left)


def jpeg_response(jpg: bytes):
    """One JPEG, never cached by the browser (inside a request)."""
    from flask import Response

    resp = Response(jpg, mimetype="image/jpeg")
    resp.headers["Cache-Control"] = "no-store"
    return resp


def mjpeg_response(render: Callable[[], bytes | None], wait_frame: Callable, *, fps: float, max_s: float):
    """A multipart MJPEG response (inside a request): ``render()`` at each new frame of
    ``wait_frame(after_seq, timeout) -> (seq, ...) | None``, at most ``fps`` a second, again every
    ``MJPEG_RESEND_S`` with no new frame, for ``max_s`` s (0: until the client leaves). It takes
    an ``mjpeg`` slot of the app's ``StreamHub`` (a 503 when none is free) and gives it back when
    the response closes, or at once if the response cannot be built.
    """
    from flask import Response, current_app, request, stream_with_context

    hub: StreamHub = current_app.extensions["seapose.hub"]
    try:
        slot = hub.acquire("mjpeg", request.remote_addr)
    except StreamLimitReached as exc:
        return refused_response(exc)

    def parts():
        last_seq, t_sent, t0 = 0, 0.0, time.monotonic()
        while not (max_s and time.monotonic() - t0 > max_s):
            # Sleep out the rate first, then take the newest frame: one wake-up a sent frame, not
            # one at every camera frame of a stream slower than the camera.
            wait = 1.0 / fps - (time.monotonic() - t_sent)
            if wait > 0:
                time.sleep(wait)
            got = wait_frame(last_seq, timeout=0.5)
            if got is not None:
                last_seq = got[0]
            elif time.monotonic() - t_sent < MJPEG_RESEND_S:
                continue
            try:
                jpg = render()
            except Exception:  # noqa: BLE001 - a stream must never take the server down
                log.exception("MJPEG stream")
                return
            if jpg is None:
                continue
            t_sent = time.monotonic()
            yield (f"--{MJPEG_BOUNDARY}\r\nContent-Type: image/jpeg\r\nContent-Length: {len(jpg)}\r\n\r\n"
                   ).encode() + jpg + b"\r\n"

    try:
        resp = Response(stream_with_context(parts()),
                        mimetype=f"multipart/x-mixed-replace; boundary={MJPEG_BOUNDARY}")
    except BaseException:
        hub.release(slot)
        raise
    resp.call_on_close(lambda: hub.release(slot))
    resp.headers["Cache-Control"] = "no-cache, no-store"
    resp.headers["X-Accel-Buffering"] = "no"
    return resp


def json_safe(obj):
    """JSON-safe copy: NaN/inf become null (browsers' JSON.parse refuses NaN). Every JSON answer
    goes through it (``app.server.SeaposeJSONProvider``), and every SSE message."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_safe(v) for v in obj]
    return obj


def sse_message(event: str, data: dict, event_id: int | None = None) -> bytes:
    """One SSE message: ``event:``, optional ``id:``, one ``data:`` line of JSON, blank line."""
    head = f"event: {event}\n"
    if event_id is not None:
        head += f"id: {event_id}\n"
    # A payload published to many subscribers (``app.runtime.Message``) is encoded once for all.
    body = getattr(data, "sse_body", None)
    if body is None:
        body = json.dumps(json_safe(data), separators=(",", ":"), allow_nan=False)
        if hasattr(data, "sse_body"):
            data.sse_body = body
    return (head + f"data: {body}\n\n").encode()


def sse_events(
    subscribe: Callable[[], object],
    unsubscribe: Callable[[object], None],
    *,
    names: set[str] | None = None,
    rates_hz: dict[str, float] | None = None,
    initial: list[tuple[str, dict]] | None = None,
    max_duration_s: float | None = None,
    stop: threading.Event | None = None,
) -> Iterator[bytes]:
    """Yield SSE messages from a bus subscription, coalesced per event name.

    The subscription (``.get_all(timeout) -> [(name, payload), ...]`` or ``.get(timeout) ->
    (name, payload) | None``, bounded, dropping the oldest) is drained continuously; for each
    name only the newest payload is kept and sent at most ``rates_hz[name]`` times a second (a
    message may go out ``DUE_EARLY`` of a period early, to join others due), so
    a fast source (IMU at 100 Hz) never floods a browser and a slow client only loses stale
    values, never slows the pipeline. The stream tells the subscription when each name may go
    out next (``hold_until``), so a message that would only wait does not wake it (it goes out
    with the next one that does, or within ``IDLE_WAIT_S``), and the messages due together go
    out in one chunk.

    Parameters
    ----------
    subscribe, unsubscribe : callables
        Make and drop the bus subscription (done lazily, inside the generator).
    names : set of str, optional
        Event names to forward (default: every name in ``rates_hz``).
    initial : list of (name, payload), optional
        Sent first, so a new client shows something at once.
    max_duration_s : float, optional
        End the stream after this long (clients reconnect by themselves).
    """
    rates = dict(DEFAULT_RATES_HZ if rates_hz is None else rates_hz)
    wanted = set(rates) if names is None else set(names) & set(rates)
    min_gap = {n: (1.0 - DUE_EARLY) / rates[n] for n in wanted}
    sub = subscribe()
    t_start = time.monotonic()
    last_sent: dict[str, float] = {n: -math.inf for n in wanted}
    # when each name may go out next: the subscription wakes this stream only for a message it
    # can send before it wakes by itself (``app.runtime.Subscription.hold_until``)
    hold = {n: -math.inf for n in wanted}
    if hasattr(sub, "hold_until"):
        sub.hold_until = hold
    pending: dict[str, dict] = {}
    seq = 0
    last_any = time.monotonic()
    try:
        yield b"retry: 2000\n\n"
        for name, payload in initial or []:
            if name in wanted:
                seq += 1
                last_sent[name] = time.monotonic()
                hold[name] = last_sent[name] + min_gap[name]
                yield sse_message(name, payload, seq)
        while stop is None or not stop.is_set():
            now = time.monotonic()
            if max_duration_s is not None and now - t_start > max_duration_s:
                return
            # Woken by a message that may go out now: one held back then goes out with it (the
            # publisher sends what is due together, at the rates), else at the end of the wait.
            for name, payload in _drain(sub, IDLE_WAIT_S):
                if name in wanted:
                    pending[name] = payload  # the newest of each name
            now = time.monotonic()
            # what is due goes out in one chunk: one write to the socket, not one a message
            out = []
            for name in list(pending):
                if now - last_sent[name] >= min_gap[name]:
                    seq += 1
                    last_sent[name] = now
                    hold[name] = now + min_gap[name]
                    out.append(sse_message(name, pending.pop(name), seq))
            if out:
                last_any = now
                yield b"".join(out)
            if now - last_any > KEEPALIVE_S:
                last_any = now
                yield b": keepalive\n\n"
    finally:
        unsubscribe(sub)


def _drain(sub, timeout: float) -> list[tuple[str, dict]]:
    """Every message queued on ``sub`` (waiting up to ``timeout`` s for one); a subscription with
    only ``get`` gives one at a time."""
    get_all = getattr(sub, "get_all", None)
    if get_all is not None:
        return get_all(timeout)
    item = sub.get(timeout)
    return [] if item is None else [item]
