"""waitress with the limits a shared network needs: read deadlines, connection caps, stalled writes.

waitress already refuses a body whose ``Content-Length`` is over ``max_request_body_size``
as soon as the header is parsed (nothing is spooled), and cuts chunked bodies at the same
size. What it lacks, and this module adds by subclassing its server and channel:

- a deadline on reading one request: the header must arrive within ``header_timeout_s`` of
  its first byte and the body within ``body_timeout_s`` after the header (waitress's own
  ``channel_timeout`` only counts silence, so one byte every few seconds held a connection
  for ever: slowloris);
- a per-client connection cap, and at the global cap the oldest connection that is not
  being served (idle or still sending its request) is closed for the new one, so clients
  that trickle cannot lock the port;
- a write timeout: a response whose client acknowledged no byte for ``write_timeout_s``
  while output waits (a client that stopped reading an SSE or MJPEG stream) is closed, which
  ends the application's iterator and frees its stream slot. Progress is what the client
  acknowledged (bytes handed to the kernel minus its unsent queue, ``SIOCOUTQ``), so a
  client that stops reading shows as soon as its receive window is full, not after the
  megabytes the kernel's send buffer can hold.

Everything here runs in waitress's main (select/poll) thread except the timed wait in
``_flush_outbufs_below_high_watermark``, which runs in a task thread under ``outbuf_lock``
exactly like the method it replaces.
"""

from __future__ import annotations

import logging
import struct
import time
from dataclasses import dataclass

from waitress.adjustments import Adjustments
from waitress.channel import ClientDisconnected, HTTPChannel
from waitress.server import MultiSocketServer, TcpWSGIServer
from waitress.task import ThreadedTaskDispatcher

try:  # Linux: SIOCOUTQ == TIOCOUTQ on a TCP socket
    import fcntl
    import termios

    _TIOCOUTQ: int | None = termios.TIOCOUTQ
except (ImportError, AttributeError):
    fcntl = None  # type: ignore[assignment]
    _TIOCOUTQ = None

log = logging.getLogger(__name__)

_REFUSED_BODY = b'{"error": "too many open connections (from this address, or in all); retry later"}'
_REFUSED = (b"HTTP/1.1 503 Service Unavailable\r\nContent-Type: application/json\r\nConnection: close\r\n"
            b"Retry-After: 5\r\nContent-Length: %d\r\n\r\n" % len(_REFUSED_BODY)) + _REFUSED_BODY


@dataclass(frozen=True)
class ServerLimits:
    """What the HTTP server lets one client do.

    Attributes
    ----------
    max_body_bytes : int
        Largest request body, B (equal to the app's ``MAX_CONTENT_LENGTH``); over it: 413
        before the body is read.
    max_header_bytes : int
        Largest request line + headers, B; over it: 431.
    header_timeout_s : float
        From the first byte of a request to the end of its header, s.
    body_timeout_s : float
        From the end of the header to the end of the body, s.
    idle_timeout_s : float
        A keep-alive connection with no request is closed after this, s.
    write_timeout_s : float
        A response whose output made no progress this long is closed, s.
    max_connections : int
        Open connections in all.
    max_connections_per_client : int
        Open connections from one address.
    """

    max_body_bytes: int = 2 * 1024 * 1024
    max_header_bytes: int = 32 * 1024
    header_timeout_s: float = 5.0
    body_timeout_s: float = 15.0
    idle_timeout_s: float = 30.0
    write_timeout_s: float = 10.0
    max_connections: int = 400
    max_connections_per_client: int = 48

    def __post_init__(self):
        for name in ("max_body_bytes", "max_header_bytes", "max_connections", "max_connections_per_client"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        for name in ("header_timeout_s", "body_timeout_s", "idle_timeout_s", "write_timeout_s"):
            if not float(getattr(self, name)) > 0:
                raise ValueError(f"{name} must be > 0 s, got {getattr(self, name)}")

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


class GuardedChannel(HTTPChannel):
    """An ``HTTPChannel`` that times the request it is reading and notices output that stalls."""

    limits: ServerLimits  # set on the subclass made by the server

    def __init__(self, server, sock, addr, adj, map=None):
        super().__init__(server, sock, addr, adj, map=map)
        self.request_started: float | None = None  # first byte of the request being read
        self.bytes_sent = 0
        self._stall_mark: tuple[float, int] | None = None  # (since, bytes_sent then)

    # -- reading (main thread) ---------------------------------------------------------------
    def received(self, data) -> bool:
        had_partial = self.request is not None
        ok = super().received(data)
        if self.request is None:
            self.request_started = None
        elif not had_partial or self.request_started is None:
            self.request_started = time.monotonic()
        return ok

    def read_overdue(self, now: float) -> str | None:
        """Why the request being read is past its deadline (None: it is not)."""
        req, t0 = self.request, self.request_started
        if req is None or t0 is None or self.requests:
            return None
        if not req.headers_finished:
            if now - t0 > self.limits.header_timeout_s:
                return f"header not complete after {self.limits.header_timeout_s:g} s"
        elif now - t0 > self.limits.header_timeout_s + self.limits.body_timeout_s:
            return f"body not complete after {self.limits.body_timeout_s:g} s"
        return None

    # -- writing -------------------------------------------------------------------------------
    def send(self, data, do_close=True):
        n = super().send(data, do_close=do_close)
        if n:
            self.bytes_sent += n
        return n

    def write_stalled(self, now: float) -> bool:
        """True once output has waited ``write_timeout_s`` with no byte acknowledged by the client."""
        unsent = _kernel_unsent(self.socket)
        if not self.total_outbufs_len and not unsent:
            self._stall_mark = None
            return False
        acked = self.bytes_sent - unsent
        mark = self._stall_mark
        if mark is None or mark[1] != acked:
            self._stall_mark = (now, acked)
            return False
        return now - mark[0] > self.limits.write_timeout_s

    def _flush_outbufs_below_high_watermark(self):
        # waitress waits here without a bound for a client to read; a client that never reads
        # would keep this task thread (and the stream slot of its response) for ever.
        if self.total_outbufs_len <= self.adj.outbuf_high_watermark:
            return
        with self.outbuf_lock:
            _, exception = self._flush_exception(self._flush_some, do_close=False)
            if exception:
                self.server.pull_trigger()
                self.outbuf_lock.wait()
                return
            deadline = time.monotonic() + self.limits.write_timeout_s
            sent = self.bytes_sent
            while self.connected and self.total_outbufs_len > self.adj.outbuf_high_watermark:
                if self.bytes_sent != sent:
                    sent, deadline = self.bytes_sent, time.monotonic() + self.limits.write_timeout_s
                left = deadline - time.monotonic()
                if left <= 0:
                    log.info("closing %s: the client read nothing for %.0f s", self.addr[0],
                             self.limits.write_timeout_s)
                    self.will_close = True
                    self.server.pull_trigger()
                    raise ClientDisconnected
                self.server.pull_trigger()
                self.outbuf_lock.wait(min(left, 1.0))


class GuardedServer(TcpWSGIServer):
    """``TcpWSGIServer`` that enforces ``ServerLimits`` at accept and in its maintenance pass."""

    limits: ServerLimits

    def __init__(self, application, map=None, _start=True, _sock=None, dispatcher=None, adj=None,
                 sockinfo=None, bind_socket=True, *, limits: ServerLimits, **kw):
        self.limits = limits
        self.channel_class = type("SeaposeChannel", (GuardedChannel,), {"limits": limits})
        self.refused_connections = 0
        self.evicted_connections = 0
        self.timed_out_reads = 0
        self.stalled_writes = 0
        super().__init__(application, map, _start, _sock, dispatcher, adj, sockinfo, bind_socket, **kw)

    def handle_accept(self) -> None:
        try:
            v = self.accept()
            if v is None:
                return
            conn, addr = v
            self.set_socket_options(conn)
        except OSError:
            log.debug("accept() failed", exc_info=True)
            return
        addr = self.fix_addr(addr)
        host = addr[0] if isinstance(addr, tuple) else addr
        if not self._make_room(host):
            self.refused_connections += 1
            try:
                conn.setblocking(False)
                conn.send(_REFUSED)
            except OSError:
                pass
            conn.close()
            return
        self.channel_class(self, conn, addr, self.adj, map=self._map)

    def _make_room(self, host: str) -> bool:
        """Room for one more connection from ``host``: close the oldest one that is not being
        served (idle, or still sending its request) when a cap is reached; False if none can go."""
        channels = list(self.active_channels.values())
        mine = [c for c in channels if _host(c) == host]
        if len(mine) >= self.limits.max_connections_per_client:
            return self._evict(mine)
        if len(channels) >= self.limits.max_connections:
            return self._evict(channels)
        return True

    def _evict(self, candidates: list) -> bool:
        idle = [c for c in candidates if not c.requests and not c.will_close and not c.total_outbufs_len]
        if not idle:
            return False
        # a connection still sending its request is the likelier attacker; then the longest idle
        victim = min(idle, key=lambda c: (c.request is None, c.request_started or c.last_activity))
        self.evicted_connections += 1
        log.info("connection cap reached: closing an idle connection from %s", _host(victim))
        victim.handle_close()
        return True

    def maintenance(self, now: float) -> None:
        super().maintenance(now)  # idle keep-alive connections (channel_timeout)
        mono = time.monotonic()
        for channel in list(self.active_channels.values()):
            why = channel.read_overdue(mono)
            if why is not None:
                self.timed_out_reads += 1
                log.info("closing a connection from %s: %s", _host(channel), why)
                channel.handle_close()
            elif channel.write_stalled(mono):
                self.stalled_writes += 1
                log.info("closing a connection from %s: its output made no progress for %.0f s",
                         _host(channel), self.limits.write_timeout_s)
                channel.will_close = True
                self.pull_trigger()

    def guard_stats(self) -> dict:
        """Counters for ``/api/v1/status``: connections now, refused, evicted, timed out, stalled."""
        return {"connections": len(self.active_channels), "refused": self.refused_connections,
                "evicted": self.evicted_connections, "read_timeouts": self.timed_out_reads,
                "stalled_writes": self.stalled_writes, "limits": self.limits.to_dict()}


def _kernel_unsent(sock) -> int:
    """Bytes in the socket's send queue the peer has not acknowledged (0 where unsupported)."""
    if _TIOCOUTQ is None or sock is None:
        return 0
    try:
        return struct.unpack("i", fcntl.ioctl(sock.fileno(), _TIOCOUTQ, b"\0\0\0\0"))[0]
    except (OSError, ValueError):
        return 0


def _host(channel) -> str:
    addr = channel.addr
    return addr[0] if isinstance(addr, tuple) else str(addr)


def create_guarded_server(application, *, host: str, port: int, threads: int, limits: ServerLimits,
                          **adjustments):
    """A waitress server for ``application`` on ``host:port`` with ``limits`` enforced.

    Returns a ``GuardedServer`` (one listening address) or waitress's ``MultiSocketServer``
    over several (a host name that resolves to IPv4 and IPv6); both have ``run()`` and
    ``close()``.
    """
    adj = Adjustments(
        host=host, port=port, threads=threads,
        max_request_body_size=limits.max_body_bytes,
        max_request_header_size=limits.max_header_bytes,
        channel_timeout=max(1, int(round(limits.idle_timeout_s))),
        cleanup_interval=1,  # the maintenance pass enforces the deadlines: run it every second
        # our own caps close connections; waitress's global one would stop accepting instead
        connection_limit=limits.max_connections + 64,
        asyncore_use_poll=True,  # select() stops at 1024 descriptors
        **adjustments,
    )
    dispatcher = ThreadedTaskDispatcher()
    dispatcher.set_thread_count(adj.threads)
    socket_map: dict = {}
    servers = [GuardedServer(application, socket_map, True, None, dispatcher=dispatcher, adj=adj,
                             sockinfo=info, limits=limits) for info in adj.listen]
    if len(servers) == 1:
        return servers[0]
    return MultiSocketServer(socket_map, adj, [(s.effective_host, s.effective_port) for s in servers],
                             dispatcher)
