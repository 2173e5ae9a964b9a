"""Human-readable output of ``seapose client``: aligned ``key  value`` lines and tables, readable sizes.

``--json`` (or any stdout that is not a terminal) keeps the one-JSON-object output for
scripts; a person at a terminal gets this instead.
"""

from __future__ import annotations

import logging
import math

log = logging.getLogger(__name__)

MAX_LIST = 8  # longer lists of numbers are shortened (the JSON output has them whole)


def size(n) -> str:
    """Bytes as B / KB / MB / GB (powers of 1000, as disks are sold)."""
    if not isinstance(n, int | float) or isinstance(n, bool):
        return "-"
    v, unit = float(n), "B"
    for unit in ("B", "KB", "MB", "GB", "TB"):
        if abs(v) < 1000 or unit == "TB":
            break
        v /= 1000
    return f"{int(v)} B" if unit == "B" else f"{v:.1f} {unit}"


def number(v) -> str:
    if isinstance(v, bool) or v is None:
        return "-" if v is None else ("yes" if v else "no")
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            return str(v)
        return f"{v:.4g}" if abs(v) < 1e4 else f"{v:.0f}"
    return str(v)


def _value(key: str, v) -> str:
    if key == "bytes" or key.endswith("_bytes"):
        return size(v)
    if isinstance(v, list):
        if all(isinstance(x, int | float) and not isinstance(x, bool) for x in v):
            shown = ", ".join(number(x) for x in v[:MAX_LIST])
            more = f", ... ({len(v)} values)" if len(v) > MAX_LIST else ""
            return f"[{shown}{more}]"
        if not v:
            return "[]"
    return number(v)


def flatten(doc, prefix: str = "") -> list[tuple[str, str]]:
    """``(dotted key, text)`` pairs of a JSON document (lists of objects numbered)."""
    out: list[tuple[str, str]] = []
    if isinstance(doc, dict):
        if not doc and prefix:
            out.append((prefix, "{}"))
        for k, v in doc.items():
            key = f"{prefix}.{k}" if prefix else str(k)
            if isinstance(v, dict) or (isinstance(v, list) and v and all(isinstance(x, dict) for x in v)):
                out += flatten(v, key)
            else:
                out.append((key, _value(str(k), v)))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            out += flatten(v, f"{prefix}[{i}]")
    else:
        out.append((prefix or "value", _value(prefix, doc)))
    return out


def table(rows: list[dict], columns: list[tuple[str, str]]) -> str:
    """A plain text table of ``rows`` with ``(key, heading)`` columns."""
    cells = [[h for _, h in columns]]
    for r in rows:
        cells.append([_value(k, r.get(k)) for k, _ in columns])
    widths = [max(len(c[i]) for c in cells) for i in range(len(columns))]
    return "\n".join("  ".join(c[i].ljust(widths[i]) for i in range(len(columns))).rstrip() for c in cells)


def recordings(doc: dict) -> str:
    """``GET /api/v1/recordings`` as a table, then the running recording."""
    rows = []
    for r in doc.get("recordings", []):
        state = "recording" if r.get("recording") else ("complete" if r.get("complete") else "cut short")
        if r.get("error"):
            state = "unreadable"
        rows.append({**r, "state": state, "channels_n": len(r.get("channels") or {})})
    text = table(rows, [("name", "name"), ("started_at", "start (UTC)"), ("duration_s", "duration (s)"),
                        ("bytes", "size"), ("state", "file"), ("channels_n", "channels")]) if rows \
        else "no recordings"
    cur = doc.get("current")
    if cur and cur.get("state") == "recording":
        text += (f"\nrecording now: {cur.get('name')}, {number(cur.get('duration_s'))} s, "
                 f"{size(cur.get('bytes'))}")
    return text


def human(doc, kind: str | None = None) -> str:
    """The document for a person: a table for listings, else aligned ``key  value`` lines."""
    if kind == "recordings" and isinstance(doc, dict):
        return recordings(doc)
    pairs = flatten(doc)
    if not pairs:
        return "(empty)"
    w = min(max(len(k) for k, _ in pairs), 48)
    return "\n".join(f"{k.ljust(w)}  {v}" for k, v in pairs)


def pose_line(d: dict) -> str:
    """One line of ``pose --follow``: the fused pose (else the tag pose), its state and 1-sigma."""
    fused = d.get("fused") or {}
    p = fused.get("T_world_cam") or d.get("tag") or {}
    pos = p.get("position")
    if not pos:
        return "no pose"
    sig = (fused.get("sigma") or {}).get("position_m") or (d.get("tag") or {}).get("sigma_position_m")
    s = "" if not sig else f"  1-sigma {math.sqrt(sum(x * x for x in sig)):.3f} m"
    state = fused.get("state") or ("tags" if d.get("tag") else "-")
    return f"x {pos[0]:+.3f}  y {pos[1]:+.3f}  z {pos[2]:+.3f} m  [{state}]{s}"
