"""`inputs.read_input_file`: every kind of path a user can name, refused or read safely.

The point of the function is what it never does: block on a FIFO, read ``/dev/zero``
forever, or read more than ``max_bytes + 1`` bytes. Each test that could hang runs under
an alarm, so a regression fails instead of stalling the suite.
"""

from __future__ import annotations

import os
import signal
import socket
import stat
from collections.abc import Iterator
from pathlib import Path

import pytest

from pifuzz_dsl.inputs import InputFileError, describe_size, read_input_file


@pytest.fixture
def alarm() -> Iterator[None]:
    def expired(signum: int, frame: object) -> None:
        raise AssertionError("read_input_file blocked")

    old = signal.signal(signal.SIGALRM, expired)
    signal.alarm(10)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def read(path: Path | str, max_bytes: int = 1000) -> bytes:
    return read_input_file(path, what="spec", max_bytes=max_bytes)


def refused(path: Path | str, max_bytes: int = 1000) -> str:
    with pytest.raises(InputFileError) as info:
        read(path, max_bytes)
    message = str(info.value)
    assert message.startswith(str(path)), message
    assert "\n" not in message
    return message


def test_reads_a_regular_file(tmp_path: Path) -> None:
    f = tmp_path / "a.relax"
    f.write_bytes(b"domain x\n")
    assert read(f) == b"domain x\n"
    assert read(str(f)) == b"domain x\n"


def test_a_file_of_exactly_max_bytes_is_read_and_one_more_is_refused(tmp_path: Path) -> None:
    f = tmp_path / "a.relax"
    f.write_bytes(b"x" * 100)
    assert read(f, max_bytes=100) == b"x" * 100
    assert "larger than the 99 bytes a spec may have" in refused(f, max_bytes=99)
    f.write_bytes(b"")
    assert read(f, max_bytes=0) == b""


def test_missing_file(tmp_path: Path) -> None:
    assert refused(tmp_path / "nope.relax").endswith(": no such file")


def test_directory(tmp_path: Path) -> None:
    assert "is a directory, not a regular file" in refused(tmp_path)


def test_fifo_is_refused_without_blocking(tmp_path: Path, alarm: None) -> None:
    fifo = tmp_path / "pipe.relax"
    os.mkfifo(fifo)
    assert "is a FIFO (named pipe), not a regular file" in refused(fifo)


def test_symlink_to_a_fifo_is_refused(tmp_path: Path, alarm: None) -> None:
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    link = tmp_path / "link.relax"
    link.symlink_to(fifo)
    assert "FIFO" in refused(link)


def test_symlink_to_a_file_is_read(tmp_path: Path) -> None:
    f = tmp_path / "a.relax"
    f.write_bytes(b"ok")
    link = tmp_path / "link.relax"
    link.symlink_to(f)
    assert read(link) == b"ok"


@pytest.mark.skipif(not Path("/dev/zero").exists(), reason="no /dev/zero")
def test_dev_zero_is_refused_without_reading(alarm: None) -> None:
    assert "is a character device, not a regular file" in refused("/dev/zero")


def test_socket_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "s.sock"
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        try:
            s.bind(str(path))
        except OSError:  # pragma: no cover - e.g. a path too long for a socket
            pytest.skip("cannot bind a unix socket here")
        assert "is a socket" in refused(path)


def test_a_fifo_swapped_in_after_stat_is_caught(tmp_path: Path, alarm: None,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    """The race: `stat` saw a regular file, the path is a FIFO by the time it is opened.
    O_NONBLOCK makes the open return at once, and fstat on the descriptor refuses it."""
    f = tmp_path / "a.relax"
    f.write_bytes(b"domain x\n")
    real_stat = os.stat

    def stat_then_swap(path: object, *args: object, **kwargs: object) -> os.stat_result:
        result = real_stat(path, *args, **kwargs)  # type: ignore[arg-type]
        if Path(str(path)) == f and stat.S_ISREG(result.st_mode):
            f.unlink()
            os.mkfifo(f)
        return result

    monkeypatch.setattr(os, "stat", stat_then_swap)
    assert "FIFO" in refused(f)


def test_a_file_that_grows_past_the_limit_is_refused(tmp_path: Path,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    """`stat` may be stale: the read itself stops after max_bytes + 1 bytes."""
    f = tmp_path / "a.relax"
    f.write_bytes(b"x" * 10)
    real_stat = os.stat

    def small(path: object, *args: object, **kwargs: object) -> os.stat_result:
        result = real_stat(path, *args, **kwargs)  # type: ignore[arg-type]
        if Path(str(path)) == f:
            f.write_bytes(b"x" * 5000)  # grows after the size was checked
        return result

    monkeypatch.setattr(os, "stat", small)
    reads: list[int] = []
    real_read = os.read

    def counting(fd: int, n: int) -> bytes:
        chunk = real_read(fd, n)
        reads.append(len(chunk))
        return chunk

    monkeypatch.setattr(os, "read", counting)
    assert "holds more than the 100 bytes a spec may have" in refused(f, max_bytes=100)
    assert sum(reads) == 101


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads every file")
def test_unreadable_file(tmp_path: Path) -> None:  # pragma: no cover - not as root
    f = tmp_path / "secret.relax"
    f.write_bytes(b"x")
    f.chmod(0)
    assert "cannot read the spec: Permission denied" in refused(f)


def test_path_with_a_nul_byte() -> None:
    with pytest.raises(InputFileError, match="not a valid path"):
        read("a\x00b")


def test_the_error_is_an_oserror() -> None:
    """Callers that already catch OSError keep catching it."""
    assert issubclass(InputFileError, OSError)


def test_describe_size() -> None:
    assert describe_size(1) == "1 byte"
    assert describe_size(512) == "512 bytes"
    assert describe_size(4 * 2**20) == "4 MiB"
    assert describe_size(int(5.25 * 2**20)) == "5.2 MiB"
    assert describe_size(2**30) == "1 GiB"
