"""Ctrl-C on `pifuzz fuzz`: the first stops after the state being judged and keeps every
record; a second one stops at once (a Box2D state can take minutes to judge)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def start(*args: str | Path) -> subprocess.Popen[str]:
    """The CLI in its own session, so that ``ctrl_c`` can signal its whole process group
    as a terminal does (worker processes included)."""
    return subprocess.Popen(
        [sys.executable, "-m", "pifuzz_dsl.cli.main", "fuzz", *map(str, args)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )


def ctrl_c(proc: subprocess.Popen[str]) -> None:
    os.killpg(proc.pid, signal.SIGINT)


def wait_for_lines(path: Path, n: int, proc: subprocess.Popen[str], timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.communicate()[1][-2000:]
        if path.exists() and len(path.read_text().splitlines()) >= n:
            return
        time.sleep(0.2)
    raise AssertionError(f"{path} did not reach {n} lines in {timeout} s")


@pytest.mark.parametrize("workers", ["0", "2"])
def test_one_ctrl_c_stops_gracefully_and_keeps_the_records(tmp_path: Path, workers: str) -> None:
    """With worker processes too: they ignore the terminal's SIGINT and let the
    campaign's process stop them."""
    out = tmp_path / "run"
    proc = start("specs/highway.relax", "--time-limit", "300", "--quiet", "--out", out,
                 "--workers", workers)
    wait_for_lines(out / "pool.jsonl", 5, proc, timeout=120)
    ctrl_c(proc)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 0, stderr[-2000:]
    assert "Traceback" not in stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["stopped_by"] == "interrupted"
    assert summary["pool_size"] == len((out / "pool.jsonl").read_text().splitlines()) >= 5


@pytest.mark.parametrize("workers", ["0", "2"])
def test_a_second_ctrl_c_stops_at_once(tmp_path: Path, workers: str) -> None:
    """MMSeedBugExt at the spec's full budget judges one LunarLander state for minutes,
    so the second signal almost always lands while a state is being judged (by a worker,
    with 2). If the state in hand was a quick one, the campaign has stopped by then and
    the second signal changes nothing: the command ends as after one Ctrl-C."""
    out = tmp_path / "run"
    proc = start(
        "specs/lunar_lander.relax", "--oracle", "mmseedbugext", "--no-preflight",
        "--time-limit", "600", "--quiet", "--out", out, "--workers", workers,
    )
    wait_for_lines(out / "campaign.json", 1, proc, timeout=120)
    time.sleep(5)
    ctrl_c(proc)
    time.sleep(1)
    ctrl_c(proc)
    stdout, stderr = proc.communicate(timeout=60)
    assert "Traceback" not in stderr
    assert (out / "campaign.json").exists() and (out / "pool.jsonl").exists()
    if proc.returncode == 0:
        assert "stopped by interrupted" in stdout, stderr[-2000:]
    else:
        assert proc.returncode == 130, stderr[-2000:]
        assert "stopped at once" in stderr and f"--resume {out}" in stderr


def test_a_ctrl_c_while_the_process_ends_is_not_a_keyboard_interrupt(tmp_path: Path) -> None:
    """After a graceful stop the interpreter takes a moment to shut down (torch is
    loaded); a second Ctrl-C in that moment once ended the command with -2 (Python's
    uncaught KeyboardInterrupt) or with its traceback from torch's exit hooks, although
    every record was written."""
    out = tmp_path / "run"
    log = tmp_path / "stdout.txt"
    with log.open("w") as stdout_file:
        proc = subprocess.Popen(
            [sys.executable, "-m", "pifuzz_dsl.cli.main", "fuzz", "specs/highway.relax",
             "--time-limit", "300", "--quiet", "--out", str(out)],
            cwd=ROOT, stdout=stdout_file, stderr=subprocess.PIPE, text=True,
            start_new_session=True, env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        wait_for_lines(out / "pool.jsonl", 3, proc, timeout=120)
        ctrl_c(proc)
        deadline = time.monotonic() + 60
        while "records in" not in log.read_text() and time.monotonic() < deadline:
            time.sleep(0.01)
        assert "records in" in log.read_text()
        if proc.poll() is None:
            ctrl_c(proc)
        _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 0, stderr[-2000:]
    assert "KeyboardInterrupt" not in stderr and "Traceback" not in stderr, stderr[-2000:]
    assert "stopped by interrupted" in log.read_text()
