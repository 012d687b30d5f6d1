"""Recording retention: the writer deletes its directory's oldest finished recordings.

Three limits (``[record]`` ``keep_mb``, ``keep_files``, ``min_free_mb``; each off when
unset): the bytes of this gateway's recordings in the directory, their number, and the
space left free on the file system. Only files named as this gateway names its recordings
(``<prefix>-YYYYMMDD-HHMMSS-NNN.mcap``, regular files, not links) are candidates, oldest
(by name: the start time, then the part) first; never the file being written, nor a file
another writer holds (every writer keeps an exclusive ``flock`` on its open file). One INFO
line per deletion names the file and the limit.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import logging
import os
import re
import stat
from dataclasses import dataclass
from pathlib import Path
from typing import Any

log = logging.getLogger("gateway.recording")


@dataclass(frozen=True)
class Retention:
    """The limits, in bytes and files; None: no limit."""

    keep_bytes: int | None = None
    keep_files: int | None = None
    min_free_bytes: int | None = None

    @property
    def active(self) -> bool:
        return any(v is not None for v in (self.keep_bytes, self.keep_files, self.min_free_bytes))

    @classmethod
    def from_header(cls, header: dict[str, Any]) -> Retention:
        return cls(header.get("keep_bytes"), header.get("keep_files"), header.get("min_free_bytes"))


def recordings(directory: Path, prefix: str) -> list[tuple[Path, int]]:
    """This gateway's recordings in ``directory`` (path, bytes), oldest first."""
    pattern = re.compile(re.escape(prefix) + r"-\d{8}-\d{6}-\d{3,}\.mcap")
    out = []
    with contextlib.suppress(OSError), os.scandir(directory) as entries:
        for entry in entries:
            if not pattern.fullmatch(entry.name):
                continue
            try:
                st = entry.stat(follow_symlinks=False)
            except OSError:
                continue
            if stat.S_ISREG(st.st_mode):
                out.append((Path(entry.path), st.st_size))
    out.sort(key=lambda e: e[0].name)
    return out


def free_bytes(directory: Path) -> int:
    """The bytes an unprivileged writer may still use on ``directory``'s file system."""
    st = os.statvfs(directory)
    return st.f_bavail * st.f_frsize


def _in_use(path: Path) -> bool:
    """True when another writer holds the file (its exclusive ``flock``)."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC | os.O_NONBLOCK)
    except OSError:
        return True
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as err:
        return err.errno in (errno.EWOULDBLOCK, errno.EAGAIN)
    finally:
        os.close(fd)
    return False


def prune(
    directory: Path,
    prefix: str,
    limits: Retention,
    *,
    current: Path | None = None,
    opening: bool = False,
    margin_bytes: int = 0,
) -> int:
    """Delete the oldest finished recordings until every limit holds; the bytes freed.

    ``current`` (the file being written) is never deleted; ``opening``: a new file is about
    to start (it counts as one file); ``margin_bytes``: room kept for what is written before
    the next check (the byte and free-space limits are held that much below)."""
    if not limits.active:
        return 0
    files = recordings(directory, prefix)
    total = sum(size for _, size in files)
    count = len(files) + opening
    free = free_bytes(directory) if limits.min_free_bytes is not None else 0
    freed = 0
    for path, size in files:
        why = _why(limits, total + margin_bytes, count, free - margin_bytes)
        if why is None:
            break
        if path == current or _in_use(path):
            continue
        try:
            path.unlink()
        except FileNotFoundError:
            pass
        except OSError as err:
            log.warning("recording retention: cannot delete %s: %s", path, err.strerror or err)
            continue
        log.info("recording retention: deleted %s (%.1f MiB): %s", path, size / 2**20, why)
        total -= size
        count -= 1
        freed += size
        if limits.min_free_bytes is not None:
            free = free_bytes(directory)
    return freed


def _why(limits: Retention, total: int, count: int, free: int) -> str | None:
    """The first limit exceeded, in words; None when all hold."""
    if limits.keep_bytes is not None and total > limits.keep_bytes:
        return (
            f"the recordings take {total / 2**20:.1f} MiB, "
            f"record.keep_mb = {_mb(limits.keep_bytes)}"
        )
    if limits.keep_files is not None and count > limits.keep_files:
        return f"{count} recordings, record.keep_files = {limits.keep_files}"
    if limits.min_free_bytes is not None and free < limits.min_free_bytes:
        return (
            f"{max(free, 0) / 2**20:.1f} MiB free, record.min_free_mb = "
            f"{_mb(limits.min_free_bytes)}"
        )
    return None


def _mb(n: int) -> str:
    return f"{n / 2**20:g}"


def low_on_space(directory: Path, limits: Retention) -> str | None:
    """Why no recording may be written now (less than ``min_free_mb`` left once every
    finished recording is gone), or None."""
    if limits.min_free_bytes is None:
        return None
    free = free_bytes(directory)
    if free >= limits.min_free_bytes:
        return None
    return f"{free / 2**20:.1f} MiB free, below record.min_free_mb = {_mb(limits.min_free_bytes)}"
