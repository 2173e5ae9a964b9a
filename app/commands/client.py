"""`seapose client --url URL COMMAND...`: a headless client of the REST API and its SSE stream.

Exit codes: 0 done; 1 the server refused or failed (its JSON error is printed on
stderr); 2 bad usage or a local file problem; 3 the server cannot be reached;
4 the token is missing or wrong (401/403). Results go to stdout as JSON (one
object, or one line an event with ``pose --follow``) with ``--json`` or when stdout is
not a terminal; a person at a terminal gets tables and ``key  value`` lines instead
(``app.commands.client_format``).
"""

from __future__ import annotations

import json
import logging
import os
import sys
import urllib.error
import urllib.parse
import urllib.request
from pathlib import Path

log = logging.getLogger(__name__)

HELP = ("headless REST/SSE client: status, pose, record, calibration, tagmap (token: --token or "
        "$SEAPOSE_TOKEN); exit 0 ok, 1 refused, 2 usage, 3 unreachable, 4 bad token")

EXIT_OK, EXIT_REFUSED, EXIT_USAGE, EXIT_UNREACHABLE, EXIT_AUTH = 0, 1, 2, 3, 4
TOKEN_ENV = "SEAPOSE_TOKEN"


class ClientError(Exception):
    """A request that did not succeed; ``code`` is the exit code it maps to."""

    def __init__(self, message: str, code: int):
        super().__init__(message)
        self.code = code


def add_arguments(p) -> None:
    p.add_argument("--url", required=True, help="the server, e.g. http://raspberrypi.local:8080")
    p.add_argument("--token", default=None, help=f"API token (default: ${TOKEN_ENV})")
    p.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for an answer")
    p.add_argument("--json", action="store_true",
                   help="JSON for scripts (the default when stdout is not a terminal); else tables")
    sub = p.add_subparsers(dest="client_command", required=True, metavar="COMMAND")
    sub.add_parser("status", help="the server's status")
    pose = sub.add_parser("pose", help="the latest pose; --follow prints one JSON line an update")
    pose.add_argument("--follow", action="store_true")
    pose.add_argument("--count", type=int, default=None, help="with --follow: stop after N poses")
    rec = sub.add_parser("record", help="start | stop | status | list | download NAME [--out FILE]")
    rsub = rec.add_subparsers(dest="record_command", required=True, metavar="ACTION")
    start = rsub.add_parser("start")
    start.add_argument("--name", default=None, help="file name (default: a UTC time stamp)")
    rsub.add_parser("stop")
    rsub.add_parser("status")
    rsub.add_parser("list")
    dl = rsub.add_parser("download")
    dl.add_argument("name")
    dl.add_argument("--out", default=None, help="where to save (default: NAME in the current folder)")
    cal = sub.add_parser("calibration", help="get | save FILE (download) | load FILE (upload)")
    csub = cal.add_subparsers(dest="calibration_command", required=True, metavar="ACTION")
    csub.add_parser("get")
    csub.add_parser("save").add_argument("file")
    csub.add_parser("load").add_argument("file")
    tm = sub.add_parser("tagmap", help="get | put FILE")
    tsub = tm.add_subparsers(dest="tagmap_command", required=True, metavar="ACTION")
    tsub.add_parser("get")
    tsub.add_parser("put").add_argument("file")


class Api:
    """Minimal JSON-over-HTTP calls to ``/api/v1`` (stdlib only, so it runs anywhere)."""

    def __init__(self, url: str, token: str | None, timeout: float):
        parsed = urllib.parse.urlparse(url)
        if parsed.scheme not in ("http", "https") or not parsed.netloc:
            raise ClientError(f"--url must look like http://HOST:PORT, got {url!r}", EXIT_USAGE)
        self.base = url.rstrip("/")
        self.token = token
        self.timeout = timeout

    def _request(self, method: str, path: str, body: bytes | None = None, *, auth: bool = False,
                 content_type: str = "application/json", timeout: float | None = None):
        req = urllib.request.Request(self.base + path, data=body, method=method)
        if body is not None:
            req.add_header("Content-Type", content_type)
        if auth:
            if not self.token:
                raise ClientError(f"this needs the API token: pass --token or set ${TOKEN_ENV}", EXIT_AUTH)
            req.add_header("Authorization", f"Bearer {self.token}")
        try:
            return urllib.request.urlopen(req, timeout=timeout or self.timeout)  # noqa: S310 - user's URL
        except urllib.error.HTTPError as exc:
            raise _http_error(exc) from None
        except (urllib.error.URLError, OSError) as exc:
            reason = getattr(exc, "reason", exc)
            raise ClientError(f"cannot reach {self.base}: {reason}", EXIT_UNREACHABLE) from None

    def json(self, method: str, path: str, doc=None, *, auth: bool = False):
        body = None if doc is None else json.dumps(doc).encode()
        with self._request(method, path, body, auth=auth) as resp:
            raw = resp.read()
        try:
            return json.loads(raw) if raw else None
        except ValueError:
            raise ClientError(f"{method} {path}: the server's answer is not JSON", EXIT_REFUSED) from None

    def download(self, path: str, out: Path) -> int:
        """Stream ``path`` into ``out`` (via a ``.part`` file, renamed when complete); returns bytes."""
        part = out.with_name(out.name + ".part")
        n = 0
        with self._request("GET", path, timeout=max(self.timeout, 60.0)) as resp:
            try:
                with open(part, "wb") as fh:
                    while chunk := resp.read(1 << 20):
                        fh.write(chunk)
                        n += len(chunk)
            except OSError as exc:
                part.unlink(missing_ok=True)
                raise ClientError(f"cannot write {out}: {exc.strerror or exc}", EXIT_USAGE) from None
        os.replace(part, out)
        return n

    def events(self, path: str):
        """Yield ``(event, data dict)`` from a server-sent-events stream."""
        resp = self._request("GET", path, timeout=max(self.timeout, 30.0))
        with resp:
            name, data = "message", []
            for raw in resp:
                line = raw.decode("utf-8", "replace").rstrip("\r\n")
                if not line:
                    if data:
                        try:
                            yield name, json.loads("\n".join(data))
                        except ValueError:
                            log.warning("skipping an event that is not JSON")
                    name, data = "message", []
                elif line.startswith(":"):
                    continue
                elif line.startswith("event:"):
                    name = line[6:].strip()
                elif line.startswith("data:"):
                    data.append(line[5:].lstrip())


def _http_error(exc: urllib.error.HTTPError) -> ClientError:
    try:
        detail = json.loads(exc.read() or b"{}").get("error")
    except (ValueError, AttributeError):
        detail = None
    msg = f"HTTP {exc.code}: {detail or exc.reason}"
    return ClientError(msg, EXIT_AUTH if exc.code in (401, 403) else EXIT_REFUSED)


def _read_json_file(path: str):
    try:
        with open(path, encoding="utf-8") as fh:
            return json.load(fh)
    except OSError as exc:
        raise ClientError(f"cannot read {path}: {exc.strerror or exc}", EXIT_USAGE) from None
    except ValueError as exc:
        raise ClientError(f"{path} is not valid JSON: {exc}", EXIT_USAGE) from None


_OUTPUT = {"json": True}


def _emit(doc, kind: str | None = None) -> None:
    if _OUTPUT["json"]:
        sys.stdout.write(json.dumps(doc) + "\n")
    else:
        from app.commands.client_format import human, pose_line

        sys.stdout.write((pose_line(doc) if kind == "pose_event" else human(doc, kind)) + "\n")
    sys.stdout.flush()


def _follow_pose(api: Api, count: int | None) -> None:
    n = 0
    try:
        for name, data in api.events("/api/v1/stream?events=pose"):
            if name != "pose":
                continue
            _emit(data, "pose_event")
            n += 1
            if count is not None and n >= count:
                return
    except OSError as exc:  # a timeout or a reset while streaming
        raise ClientError(f"the stream from {api.base} broke: {exc}", EXIT_UNREACHABLE) from None
    raise ClientError("the server closed the stream", EXIT_REFUSED)


def _record(api: Api, args) -> None:
    cmd = args.record_command
    if cmd == "start":
        _emit(api.json("POST", "/api/v1/recordings", {} if args.name is None else {"name": args.name},
                       auth=True))
    elif cmd == "stop":
        _emit(api.json("DELETE", "/api/v1/recordings/current", auth=True))
    elif cmd == "status":
        _emit(api.json("GET", "/api/v1/recordings/current"))
    elif cmd == "list":
        _emit(api.json("GET", "/api/v1/recordings"), "recordings")
    else:
        name = args.name
        out = Path(args.out or name)
        n = api.download("/api/v1/recordings/" + urllib.parse.quote(name, safe=""), out)
        _emit({"name": name, "path": str(out), "bytes": n})


def _calibration(api: Api, args) -> None:
    cmd = args.calibration_command
    if cmd == "get":
        _emit(api.json("GET", "/api/v1/calibration"))
    elif cmd == "save":
        out = Path(args.file)
        n = api.download("/api/v1/calibration/download", out)
        _emit({"path": str(out), "bytes": n})
    else:
        _emit(api.json("PUT", "/api/v1/calibration", _read_json_file(args.file), auth=True))


def _tagmap(api: Api, args) -> None:
    if args.tagmap_command == "get":
        _emit(api.json("GET", "/api/v1/tagmap"))
    else:
        _emit(api.json("PUT", "/api/v1/tagmap", _read_json_file(args.file), auth=True))


def run(args) -> int:
    token = args.token if args.token is not None else os.environ.get(TOKEN_ENV)
    _OUTPUT["json"] = bool(getattr(args, "json", False)) or not sys.stdout.isatty()
    try:
        if not args.timeout > 0:
            raise ClientError("--timeout must be > 0", EXIT_USAGE)
        api = Api(args.url, token or None, args.timeout)
        cmd = args.client_command
        if cmd == "status":
            _emit(api.json("GET", "/api/v1/status"))
        elif cmd == "pose":
            if args.follow:
                _follow_pose(api, args.count)
            else:
                _emit(api.json("GET", "/api/v1/pose"))
        elif cmd == "record":
            _record(api, args)
        elif cmd == "calibration":
            _calibration(api, args)
        else:
            _tagmap(api, args)
    except ClientError as exc:
        print(f"seapose client: {exc}", file=sys.stderr)
        return exc.code
    except KeyboardInterrupt:
        return EXIT_OK
    return EXIT_OK
