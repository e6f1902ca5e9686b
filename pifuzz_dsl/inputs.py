"""Reading a file the user named, safely: the one place every command reads its inputs.

A path on the command line may name anything: a directory, a FIFO (which blocks ``open``
until a writer appears, and ``read`` forever after), ``/dev/zero`` (which never ends), a
socket, or a regular file far larger than any sane input. ``Path.read_bytes`` hangs or
exhausts memory on the second and third, and raises a bare ``OSError`` on the first, which
turns into a traceback unless every caller remembers to catch it.

``read_input_file`` refuses all of these with an ``InputFileError`` whose message is one
line, names the file and says what is wrong, so a command can print it and exit 2:

    try:
        data = read_input_file(path, what="IR file", max_bytes=64 * 2**20)
    except InputFileError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None

How it stays safe: ``os.stat`` must report a regular file *before* the file is opened
(so a FIFO's ``open`` never blocks); the file is then opened with ``O_NONBLOCK`` and
checked again with ``fstat`` on the open descriptor (so a FIFO swapped in between the two
calls is caught without blocking), and at most ``max_bytes + 1`` bytes are read (so a
file that grows, or lies about its size, cannot make the read unbounded).
"""

from __future__ import annotations

import os
import stat

__all__ = ["InputFileError", "describe_size", "open_input_file", "read_input_file"]

_CHUNK = 1 << 20


class InputFileError(OSError):
    """A named input cannot be read as a file. ``str(exc)`` is the whole one-line message,
    starting with the path (``specs/x.relax: is a directory, not a regular file``).

    A subclass of ``OSError`` so that callers which already turn an ``OSError`` into a
    message keep working when they switch to ``read_input_file``."""

    def __init__(self, message: str, path: str | os.PathLike[str] | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.path = None if path is None else os.fspath(path)


def describe_size(n: int) -> str:
    """``n`` bytes for a message: ``512 bytes``, ``4 MiB``, ``5.3 MiB``."""
    for unit, size in (("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if n >= size:
            text = f"{n / size:.1f}".removesuffix(".0")
            return f"{text} {unit}"
    return f"{n} byte{'' if n == 1 else 's'}"


def _kind(mode: int) -> str:
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISCHR(mode):
        return "a character device"
    if stat.S_ISBLK(mode):
        return "a block device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


def _not_regular(name: str, mode: int, what: str) -> InputFileError:
    kind = _kind(mode)
    if kind == "not a regular file":
        return InputFileError(f"{name}: not a regular file; a {what} must be one", name)
    return InputFileError(f"{name}: is {kind}, not a regular file", name)


def _too_large(name: str, what: str, max_bytes: int, size: int | None) -> InputFileError:
    limit = describe_size(max_bytes)
    if size is None:  # it grew while being read
        return InputFileError(f"{name}: holds more than the {limit} a {what} may have", name)
    return InputFileError(f"{name}: is {describe_size(size)}, larger than the {limit} a "
                          f"{what} may have", name)


def _os_error(name: str, exc: OSError, what: str) -> InputFileError:
    if isinstance(exc, FileNotFoundError):
        return InputFileError(f"{name}: no such file", name)
    reason = exc.strerror or exc.__class__.__name__
    return InputFileError(f"{name}: cannot read the {what}: {reason}", name)


def read_input_file(path: str | os.PathLike[str], *, what: str, max_bytes: int) -> bytes:
    """The bytes of the regular file ``path``, at most ``max_bytes`` of them.

    ``what`` names the input in messages (``"spec"``, ``"IR file"``, ``"campaign file"``).
    Raises ``InputFileError`` (never a bare ``OSError``) when ``path`` is missing,
    unreadable, not a regular file (directory, FIFO, device, socket) or larger than
    ``max_bytes``. Never blocks on a FIFO and never reads more than ``max_bytes + 1``
    bytes, whatever the file is.
    """
    if max_bytes < 0:
        raise ValueError("max_bytes must be non-negative")
    name = _name(path)
    fd = open_input_file(name, what=what, max_bytes=max_bytes)
    try:
        chunks: list[bytes] = []
        total = 0
        while total <= max_bytes:
            try:
                chunk = os.read(fd, min(_CHUNK, max_bytes + 1 - total))
            except BlockingIOError:  # pragma: no cover - regular files do not block
                raise InputFileError(f"{name}: cannot read the {what}: it would block",
                                     name) from None
            if not chunk:
                break
            chunks.append(chunk)
            total += len(chunk)
        if total > max_bytes:
            raise _too_large(name, what, max_bytes, None)
        return b"".join(chunks)
    except InputFileError:
        raise
    except OSError as exc:
        raise _os_error(name, exc, what) from None
    finally:
        os.close(fd)


def _name(path: str | os.PathLike[str]) -> str:
    name = os.fspath(path)
    if isinstance(name, bytes):  # pragma: no cover - callers pass str paths
        name = name.decode("utf-8", "backslashreplace")
    return name


def open_input_file(path: str | os.PathLike[str], *, what: str,
                    max_bytes: int | None = None) -> int:
    """A read-only descriptor of the regular file ``path`` (the caller closes it).

    ``os.stat`` must report a regular file before the file is opened (a FIFO's ``open``
    would block), it is opened with ``O_NONBLOCK`` and checked again with ``fstat``; with
    ``max_bytes`` a larger file is refused. Raises ``InputFileError`` like
    ``read_input_file``. For files read piece by piece (JSONL records, line by line)."""
    name = _name(path)
    try:
        st = os.stat(name)
    except OSError as exc:
        raise _os_error(name, exc, what) from None
    except ValueError:  # e.g. an embedded NUL in the path
        raise InputFileError(f"{name!r}: not a valid path", name) from None
    if not stat.S_ISREG(st.st_mode):
        raise _not_regular(name, st.st_mode, what)
    if max_bytes is not None and st.st_size > max_bytes:
        raise _too_large(name, what, max_bytes, st.st_size)
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0)
    flags |= getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_BINARY", 0)
    try:
        fd = os.open(name, flags)
    except OSError as exc:
        raise _os_error(name, exc, what) from None
    try:
        st = os.fstat(fd)  # the file actually opened, not the one stat saw
    except OSError as exc:
        os.close(fd)
        raise _os_error(name, exc, what) from None
    if not stat.S_ISREG(st.st_mode):
        os.close(fd)
        raise _not_regular(name, st.st_mode, what)
    return fd

