"""Apply the doctor's safe file edits: each file backed up first, written atomically, nothing else touched."""

from __future__ import annotations

import logging
import shutil
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

from app.doctor.context import DoctorContext
from app.doctor.result import CheckResult, FileEdit
from core.files import atomic_write_bytes

log = logging.getLogger(__name__)

MARK = "# added by seapose doctor"


class FixError(Exception):
    """An edit could not be applied; the file was left as it was."""


@dataclass(frozen=True)
class Applied:
    """One file changed: where, its backup, and the edits made."""

    path: Path
    backup: Path
    edits: tuple[FileEdit, ...]


def collect_edits(results: list[CheckResult]) -> list[FileEdit]:
    """The distinct edits of every problem, in check order."""
    seen, out = set(), []
    for r in results:
        if r.problem and r.fix is not None:
            for e in r.fix.edits:
                if e not in seen:
                    seen.add(e)
                    out.append(e)
    return out


def _last_section_is_all(lines: list[str]) -> bool:
    state = True
    for ln in lines:
        s = ln.strip()
        if s.startswith("[") and s.endswith("]"):
            state = s[1:-1].strip().lower() == "all"
    return state


def _lines_in_all(lines: list[str]) -> set[str]:
    """The stripped lines that sit in an ``[all]`` part of the file (the default before any section)."""
    in_all, out = True, set()
    for ln in lines:
        s = ln.strip()
        if s.startswith("[") and s.endswith("]"):
            in_all = s[1:-1].strip().lower() == "all"
        elif in_all:
            out.add(s)
    return out


def apply_edit(text: str, edit: FileEdit) -> str:
    """``text`` with ``edit`` applied (pure; raises FixError when the edit does not fit the text)."""
    newline = "\r\n" if "\r\n" in text else "\n"
    if edit.kind == "join_lines":
        return " ".join(ln.strip() for ln in text.splitlines() if ln.strip()) + newline
    if edit.kind == "remove_token":
        lines = text.splitlines()
        first = next((i for i, ln in enumerate(lines) if ln.strip()), None)
        if first is None or edit.old not in lines[first].split():
            raise FixError(f"{edit.path}: `{edit.old}` not found")
        lines[first] = " ".join(t for t in lines[first].split() if t != edit.old)
        return newline.join(lines) + newline
    lines = text.splitlines()
    if edit.kind == "append_line":
        if edit.line in _lines_in_all(lines):
            return text
        add = []
        need_section = edit.section_all and not _last_section_is_all(lines)
        if need_section or MARK not in lines[-4:]:
            if lines and lines[-1].strip():
                add.append("")
            if need_section:
                add.append("[all]")
            add.append(MARK)
        add.append(edit.line)
        return newline.join(lines + add) + newline
    idx = [i for i, ln in enumerate(lines) if ln.strip() == edit.old]
    if not idx:
        raise FixError(f"{edit.path}: line `{edit.old}` not found")
    if edit.kind == "replace_line":
        lines[idx[-1]] = edit.line
    elif edit.kind == "remove_line":
        for i in reversed(idx):
            del lines[i]
    else:
        raise FixError(f"unknown edit kind {edit.kind!r}")
    return newline.join(lines) + newline


def _write_atomic(path: Path, data: str) -> None:
    """The edited text over ``path`` through the one atomic writer (file and folder fsync-ed)."""
    atomic_write_bytes(path, data.encode("utf-8"))


def apply_edits(ctx: DoctorContext, edits: list[FileEdit], now: datetime | None = None) -> list[Applied]:
    """Apply ``edits`` file by file; each file is copied to ``FILE.seapose-YYYYmmddTHHMMSSZ.bak`` first.

    A file whose edits do not all fit is left untouched (FixError); files already
    done stay done and are listed in the error's message.

    Returns
    -------
    list of Applied
    """
    stamp = (now or datetime.now(UTC)).strftime("%Y%m%dT%H%M%SZ")
    by_file: dict[str, list[FileEdit]] = {}
    for e in edits:
        by_file.setdefault(e.path, []).append(e)
    done: list[Applied] = []
    for sys_path, file_edits in by_file.items():
        path = ctx.path(sys_path)
        try:
            old = path.read_text(encoding="utf-8")
        except OSError as exc:
            raise FixError(f"cannot read {sys_path}: {exc}" + _done_note(done)) from exc
        new = old
        for e in file_edits:
            new = apply_edit(new, e)
        if new == old:
            continue
        backup = path.with_name(f"{path.name}.seapose-{stamp}.bak")
        try:
            shutil.copyfile(path, backup)
            try:
                shutil.copystat(path, backup)
            except OSError:
                pass  # FAT (the boot partition) keeps no modes; the content is what matters
            _write_atomic(path, new)
        except OSError as exc:
            raise FixError(f"cannot write {sys_path}: {exc} (try with sudo)" + _done_note(done)) from exc
        log.info("edited %s (backup %s)", sys_path, backup.name)
        done.append(Applied(path, backup, tuple(file_edits)))
    return done


def _done_note(done: list[Applied]) -> str:
    if not done:
        return "; nothing was changed"
    return "; already changed: " + ", ".join(f"{a.path} (backup {a.backup.name})" for a in done)
