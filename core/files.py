"""Atomic file writes: readers see the old or the new file, never a torn one, even after a power cut.

The one helper every writer uses (calibration and tag-map store, the ROS yaml export, the API
token, ``seapose doctor --fix``'s edits of the boot files).
"""

from __future__ import annotations

import errno
import logging
import os
import tempfile
from pathlib import Path

log = logging.getLogger(__name__)


def fsync_dir(directory: Path) -> None:
    """``fsync`` a directory so a rename inside it survives power loss."""
    fd = os.open(directory, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    try:
        os.fsync(fd)
    except OSError as exc:  # some filesystems (e.g. certain FUSE mounts) refuse fsync on a directory
        if exc.errno not in (errno.EINVAL, errno.ENOTSUP, errno.EBADF):
            raise
    finally:
        os.close(fd)


def atomic_write_bytes(path: Path, data: bytes, mode: int = 0o644) -> Path:
    """Write ``data`` to ``path`` so that readers see the old or the new file, never a torn one.

    A temp file in the same directory is written, flushed and ``fsync``-ed,
    renamed over ``path`` (``os.replace`` is atomic on POSIX), and the
    directory is ``fsync``-ed so the rename itself is durable.

    Parameters
    ----------
    path : Path
        Destination; its directory is created if missing.
    data : bytes
        The whole new content.
    mode : int
        Permission bits of the new file (the existing file's are kept if it exists).

    Returns
    -------
    Path
        ``path``.
    """
    path = Path(path)
    directory = path.parent
    directory.mkdir(parents=True, exist_ok=True)
    try:
        mode = path.stat().st_mode & 0o7777
    except FileNotFoundError:
        pass
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=directory)
    try:
        with os.fdopen(fd, "wb") as f:
            try:
                os.fchmod(f.fileno(), mode)
            except PermissionError:
                log.debug("%s: the filesystem keeps no modes (FAT)", directory)
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp_name, path)
    except BaseException:
        try:
            os.unlink(tmp_name)
        except FileNotFoundError:
            pass
        raise
    fsync_dir(directory)
    return path
