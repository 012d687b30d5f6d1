"""File-system helpers: outputs that appear whole or not at all, inputs read defensively.

Every output goes through :func:`atomic_output`: a temporary file created exclusively
(``O_CREAT | O_EXCL | O_NOFOLLOW``) in the target's directory, so a link planted at its
name is never followed, with the mode the umask gives (``0o666 & ~umask``, as ``open``
would), renamed over the target once complete. An error, a signal or Ctrl-C leaves the
target untouched and no temporary file behind.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import secrets
import stat
import tomllib
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

#: Configuration, scenario and observer files larger than this are refused unread.
MAX_TEXT_FILE_BYTES = 16 << 20
#: how long a small text input that is a pipe (``--config <(…)``, a named FIFO) may take to
#: start sending before it is refused as a FIFO that nothing writes to
PIPE_WAIT_S = 5.0
#: ``-`` names standard input or output where a format allows it.
STDIO = "-"


def is_stdio(path: str | Path | None) -> bool:
    return path is not None and str(path) == STDIO


def check_output_path(
    path: str | Path,
    error: type[Exception],
    what: str = "output",
    *,
    inputs: tuple[str | Path | None, ...] = (),
) -> Path:
    """Check, before any work, that ``path`` can be written and is none of ``inputs``.

    Refuses a missing or non-directory parent, an existing directory, and an output that is
    an input by inode (whatever the spelling: ``x/../IN.csv``, a hard link, a symlink).
    """
    text = os.fspath(path)
    if not text:
        raise error(f"cannot write {what}: the name is empty")
    if text.endswith(("/", os.sep)):  # Path() would drop the slash and write a file
        raise error(f"{text}: cannot write {what}: a name ending in '/' is a directory")
    path = Path(path)
    parent = path.parent
    try:
        st = os.stat(parent)
    except FileNotFoundError:
        raise error(
            f"{path}: cannot write {what}: directory {str(parent)!r} does not exist"
        ) from None
    except OSError as err:
        raise error(f"{path}: cannot write {what}: {err.strerror}") from None
    if not stat.S_ISDIR(st.st_mode):
        raise error(f"{path}: cannot write {what}: {str(parent)!r} is not a directory")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise error(f"{path}: cannot write {what}: directory {str(parent)!r} is not writable")
    try:
        out = os.stat(path)
    except FileNotFoundError:
        return path
    except OSError as err:
        raise error(f"{path}: cannot write {what}: {err.strerror}") from None
    if stat.S_ISDIR(out.st_mode):
        raise error(f"{path}: cannot write {what}: it is a directory")
    for inp in inputs:
        if inp is None or is_stdio(inp):
            continue
        try:
            st_in = os.stat(inp)
        except OSError:
            continue
        if (st_in.st_dev, st_in.st_ino) == (out.st_dev, out.st_ino):
            raise error(
                f"{path}: the {what} is the input {str(inp)!r} (same file); "
                "choose another output name"
            )
    return path


def _create_exclusive(directory: Path, name: str) -> tuple[int, Path]:
    flags = (
        os.O_WRONLY
        | os.O_CREAT
        | os.O_EXCL
        | getattr(os, "O_NOFOLLOW", 0)
        | getattr(os, "O_CLOEXEC", 0)
    )
    try:  # the temporary name is longer than the target's: keep it within NAME_MAX
        name_max = os.pathconf(directory, "PC_NAME_MAX")
    except (OSError, ValueError):
        name_max = 255
    stem = os.fsencode(name)[: max(1, name_max - 18)].decode(errors="ignore")
    for _ in range(100):
        tmp = directory / f".{stem}.{secrets.token_hex(6)}.tmp"
        try:
            return os.open(tmp, flags, 0o666), tmp  # the umask applies, as for open()
        except FileExistsError:
            continue
    raise FileExistsError(f"{directory}: no free temporary name")


def written_in_place(path: str | Path) -> bool:
    """True for an output that must be written into, never replaced by a new file.

    Devices, FIFOs and sockets (``/dev/null``, a pipe), and anything in or linked into
    ``/dev`` or ``/proc`` (``/dev/stdout`` → ``/proc/self/fd/1``): replacing those by a
    regular file would break the system or lose the output.
    """
    p = os.path.abspath(path)
    for _ in range(40):
        if p.startswith(("/dev/", "/proc/")):
            return True
        if not os.path.islink(p):
            break
        p = os.path.abspath(os.path.join(os.path.dirname(p), os.readlink(p)))
    try:
        st = os.stat(path)
    except OSError:
        return False
    return not stat.S_ISREG(st.st_mode)


@contextlib.contextmanager
def atomic_output(
    path: str | Path, mode: str = "wb", *, fsync: bool = True, encoding: str = "utf-8"
) -> Iterator[IO[Any]]:
    """Open a temporary file next to ``path`` for writing; rename it to ``path`` on success.

    An existing ``path`` that is not a regular file (``/dev/null``, a FIFO) is written in
    place instead: a device node is never replaced.

    ``mode`` is ``"wb"`` or ``"w"`` (text, ``encoding``, no newline translation). On any
    exception (``KeyboardInterrupt`` included) the temporary file is removed and the
    exception propagates; ``path`` is then untouched. Raises ``OSError``.
    """
    if mode not in ("wb", "w"):
        raise ValueError(f"mode {mode!r}: expected 'wb' or 'w'")
    path = Path(path)
    if os.path.isdir(path):
        raise IsADirectoryError(errno.EISDIR, os.strerror(errno.EISDIR), str(path))
    if written_in_place(path):
        if mode == "w":
            with open(path, "w", encoding=encoding, newline="") as text:
                yield text
        else:
            with open(path, "wb") as binary:
                yield binary
        return
    directory = path.parent if str(path.parent) else Path(".")
    fd, tmp = _create_exclusive(directory, path.name)
    try:
        if mode == "w":
            fh: IO[Any] = os.fdopen(fd, "w", encoding=encoding, newline="")
        else:
            fh = os.fdopen(fd, "wb")
        with fh:
            yield fh
            fh.flush()
            if fsync:
                os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` through :func:`atomic_output`. Raises ``OSError``."""
    with atomic_output(path, "w") as fh:
        fh.write(text)
    return Path(path)


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` through :func:`atomic_output`. Raises ``OSError``."""
    with atomic_output(path, "wb") as fh:
        fh.write(data)
    return Path(path)


def ensure_directory(path: str | Path, error: type[Exception], what: str) -> Path:
    """Create directory ``path`` (and parents) if needed; ``error`` if it cannot be one.

    For outputs such as a recording directory: checked before any work starts.
    """
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise error(f"{path}: cannot use as {what}: it exists and is not a directory") from None
    except NotADirectoryError:
        raise error(f"{path}: cannot create {what}: a parent is not a directory") from None
    except OSError as err:
        raise error(f"{path}: cannot create {what}: {err.strerror}") from None
    if not path.is_dir():
        raise error(f"{path}: cannot use as {what}: not a directory")
    if not os.access(path, os.W_OK | os.X_OK):
        raise error(f"{path}: cannot use as {what}: not writable")
    return path


def read_text(
    path: str | Path, error: type[Exception], what: str, *, limit: int = MAX_TEXT_FILE_BYTES
) -> str:
    """The UTF-8 text of a small file; ``error`` names the file on every failure.

    Unreadable, larger than ``limit`` (``/dev/zero`` included), or not UTF-8: each is a
    one-line ``error``.
    """
    try:
        if stat.S_ISFIFO(os.stat(path).st_mode):
            data = _read_pipe(path, error, what, limit)
        else:
            with open(path, "rb") as fh:
                data = fh.read(limit + 1)
    except OSError as err:
        raise error(f"{path}: cannot read {what}: {err.strerror}") from None
    if len(data) > limit:
        raise error(f"{path}: cannot read {what}: larger than {limit >> 20} MiB")
    if b"\0" in data:
        raise error(
            f"{path}: cannot read {what}: not UTF-8 text (NUL byte at offset "
            f"{data.index(0)}: a binary file?)"
        )
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as err:
        raise error(
            f"{path}: cannot read {what}: not UTF-8 text "
            f"(byte {data[err.start]:#04x} at offset {err.start})"
        ) from None


def _read_pipe(path: str | Path, error: type[Exception], what: str, limit: int) -> bytes:
    """A pipe's contents, up to ``limit`` + 1 bytes: opened without waiting for a writer,
    then refused unless one sends (or closes) within ``PIPE_WAIT_S``."""
    import select

    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    try:
        poll = select.poll()
        poll.register(fd, select.POLLIN | select.POLLHUP)
        if not poll.poll(PIPE_WAIT_S * 1000):
            raise error(
                f"{path}: cannot read {what}: a FIFO that nothing writes to "
                f"(waited {PIPE_WAIT_S:g} s)"
            )
        os.set_blocking(fd, True)
        chunks, size = [], 0
        while size <= limit:
            chunk = os.read(fd, min(1 << 16, limit + 1 - size))
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
        return b"".join(chunks)
    finally:
        os.close(fd)


def read_toml(path: str | Path, error: type[Exception], what: str) -> dict[str, Any]:
    """Parse a TOML file; a missing, binary, deeply nested or bad file raises ``error``."""
    text = read_text(path, error, what)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise error(f"{path}: not valid TOML: {err}") from None
    except RecursionError:
        raise error(f"{path}: not valid TOML: nested too deeply") from None


def read_json(path: str | Path, error: type[Exception], what: str) -> Any:
    """Parse a JSON file; a missing, binary, deeply nested or bad file raises ``error``.

    ``NaN`` and ``Infinity`` (which Python's ``json`` accepts) are refused.
    """
    text = read_text(path, error, what)

    def _constant(name: str) -> Any:
        raise error(f"{path}: not valid JSON: {name} is not a JSON number")

    try:
        return json.loads(text, parse_constant=_constant)
    except json.JSONDecodeError as err:
        raise error(
            f"{path}: not valid JSON: {err.msg} at line {err.lineno}, column {err.colno}"
        ) from None
    except RecursionError:
        raise error(f"{path}: not valid JSON: nested too deeply") from None


def check_input_file(
    path: str | Path,
    error: type[Exception],
    what: str,
    *,
    limit: int = MAX_TEXT_FILE_BYTES,
    pipe: bool = False,
) -> Path:
    """Check, before a library reads it whole, that ``path`` is a regular file of sane size.

    ``/dev/zero``, a FIFO or a directory would otherwise be read until memory runs out.
    ``pipe``: a pipe is fine too (read once, by :func:`read_text`, which refuses one that
    nothing writes to).
    """
    path = Path(path)
    try:
        st = os.stat(path)
    except OSError as err:
        raise error(f"{path}: cannot read {what}: {err.strerror}") from None
    if stat.S_ISDIR(st.st_mode):
        raise error(f"{path}: cannot read {what}: it is a directory")
    if pipe and stat.S_ISFIFO(st.st_mode):
        return path
    if not stat.S_ISREG(st.st_mode):
        raise error(f"{path}: cannot read {what}: not a regular file")
    if st.st_size > limit:
        raise error(f"{path}: cannot read {what}: larger than {limit >> 20} MiB")
    return path
