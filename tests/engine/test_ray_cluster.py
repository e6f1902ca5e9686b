"""A real two-node Ray cluster on this machine (issue 18 §5): `pifuzz fuzz --executor ray
--address HOST:PORT` gives the serial run's bugs, and still does when one node's actor
process is killed in the middle of the campaign.

The cluster is two `ray start` processes, a head and a second node with a resource of
its own (`node2`), one CPU each, so the two actors of `--workers 2` land one per node. It
is isolated from anything else Ray on the machine: its own temporary folder, a free
port, its own authentication token (Ray >= 2.5x refuses a cluster without one), and
each node started in a process group of its own, which the teardown ends by its id
(never `ray stop`, which ends every Ray process of every user on the machine). Ray
takes 10-20 s per node to start on a loaded machine; the serial reference run goes
meanwhile.
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from pifuzz_dsl.engine.store import BUGS_FILE, POOL_FILE, read_jsonl

ROOT = Path(__file__).resolve().parents[2]
SPEC = ROOT / "specs" / "highway.relax"
WEAK_DQN = ROOT / "tests" / "fixtures" / "policies" / "highway_dqn_50k.zip"
RAY_CLI = Path(sys.executable).with_name("ray")
POOL = 12
ORACLES = "failureseedbug,mmseedbugbasic,mmbug"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _processes() -> dict[int, tuple[int, int, str]]:
    """pid -> (parent pid, process group, command line) of every live process."""
    table = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()
            cmd = Path(f"/proc/{entry}/cmdline").read_bytes().replace(b"\0", b" ").decode(
                errors="replace").strip()
        except (OSError, IndexError):
            continue
        if stat[0] != "Z":
            table[int(entry)] = (int(stat[1]), int(stat[2]), cmd)
    return table


def started_by(pgid: int) -> list[tuple[int, str]]:
    """(pid, command line) of every live process of process group ``pgid`` and of their
    descendants (a raylet may start its workers in groups of their own)."""
    table = _processes()
    mine = {pid for pid, (_, group, _) in table.items() if group == pgid}
    grew = True
    while grew:
        more = {pid for pid, (parent, _, _) in table.items() if parent in mine} - mine
        mine |= more
        grew = bool(more)
    return [(pid, table[pid][2]) for pid in sorted(mine)]


@dataclass
class Cluster:
    address: str
    env: dict[str, str]
    groups: list[int]
    """Process group of each node (head first): everything its `ray start` started."""


def start_node(args: list[str], env: dict[str, str]) -> int:
    """Run `ray start ARGS` in a new session; its process group id (its daemons keep it)."""
    proc = subprocess.Popen([str(RAY_CLI), "start", *args, "--disable-usage-stats"], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    out, _ = proc.communicate(timeout=180)
    if proc.returncode != 0:
        raise RuntimeError(f"ray start {' '.join(args)} failed:\n{out[-3000:]}")
    return proc.pid


def end_groups(groups: list[int]) -> None:
    """SIGKILL every process the nodes' `ray start`s started, by pid."""
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        left = [pid for g in groups for pid, _ in started_by(g)]
        if not left:
            return
        for pid in left:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        time.sleep(0.2)


@pytest.fixture(scope="module")
def cluster() -> Iterator[Cluster]:
    pytest.importorskip("ray", reason="Ray is an optional extra (pip install 'pifuzz_dsl[ray]')")
    if not RAY_CLI.exists():
        pytest.skip(f"no ray command beside {sys.executable}")
    # a short path: Ray's socket paths live under it and a Unix socket path is <= 107 bytes
    temp = Path(tempfile.mkdtemp(prefix="pfray", dir="/tmp"))
    env = {**os.environ, "RAY_TMPDIR": str(temp), "RAY_AUTH_TOKEN": secrets.token_hex(32),
           "RAY_USAGE_STATS_ENABLED": "0"}
    port = free_port()
    groups: list[int] = []
    try:
        groups.append(start_node(["--head", "--num-cpus", "1", "--port", str(port),
                                  "--include-dashboard=false", "--temp-dir", str(temp)], env))
        groups.append(start_node(["--address", f"127.0.0.1:{port}", "--num-cpus", "1",
                                  "--resources", json.dumps({"node2": 1})], env))
        yield Cluster(f"127.0.0.1:{port}", env, groups)
    finally:
        end_groups(groups)
        shutil.rmtree(temp, ignore_errors=True)


def fuzz_args(out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "pifuzz_dsl.cli.main", "fuzz", str(SPEC), "--policy",
            str(WEAK_DQN), "--oracle", ORACLES, "--pool-size", str(POOL), "--seed", "3",
            "--quiet", "--out", str(out), *extra]


def records(out: Path) -> tuple[list[dict], list[dict]]:
    """Bugs and pool verdicts, without the timings that differ from run to run."""
    bugs = [{k: v for k, v in b.items() if k != "elapsed_s"} for b in read_jsonl(out / BUGS_FILE)]
    return bugs, [r["verdicts"] for r in read_jsonl(out / POOL_FILE)]


@pytest.fixture(scope="module")
def serial(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """The reference run, started before the cluster so the two overlap."""
    out = tmp_path_factory.mktemp("serial") / "run"
    proc = subprocess.Popen(fuzz_args(out, "--executor", "serial"), cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        yield out
    finally:
        if proc.poll() is None:
            _, err = proc.communicate(timeout=600)
        else:
            err = proc.stderr.read() if proc.stderr else ""
        assert proc.returncode == 0, err[-2000:]


def wait_serial(out: Path) -> tuple[list[dict], list[dict]]:
    deadline = time.monotonic() + 600
    while not (out / "summary.json").exists():
        assert time.monotonic() < deadline, "the serial run did not finish"
        time.sleep(0.5)
    return records(out)


@pytest.fixture(scope="module")
def reference(serial: Path, cluster: Cluster) -> tuple[list[dict], list[dict]]:
    bugs, pool = wait_serial(serial)
    assert bugs, "the campaign should find bugs, or the comparison proves little"
    assert len(pool) == POOL
    return bugs, pool


def test_a_two_node_cluster_gives_the_serial_bugs(cluster: Cluster, reference, tmp_path: Path
                                                  ) -> None:
    out = tmp_path / "ray"
    done = subprocess.run(fuzz_args(out, "--executor", "ray", "--address", cluster.address,
                                    "--workers", "2"),
                          cwd=ROOT, env=cluster.env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "Traceback" not in done.stderr
    assert records(out) == reference


def alive(pid: int) -> bool:
    """Is ``pid`` running (not gone, not a zombie its raylet has yet to reap)?"""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state != "Z"


def actors_of(pgid: int) -> list[int]:
    return [pid for pid, cmd in started_by(pgid) if cmd.startswith("ray::_RayJudge")]


def test_killing_one_nodes_actor_mid_campaign_still_gives_the_serial_bugs(
    cluster: Cluster, reference, tmp_path: Path
) -> None:
    out = tmp_path / "killed"
    proc = subprocess.Popen(fuzz_args(out, "--executor", "ray", "--address", cluster.address,
                                      "--workers", "2"),
                            cwd=ROOT, env=cluster.env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    killed = None
    try:
        deadline = time.monotonic() + 300
        while killed is None:
            assert proc.poll() is None, (
                f"the campaign ended before an actor of node 2 was found; node 2 ran "
                f"{started_by(cluster.groups[1])}")
            assert time.monotonic() < deadline, "no pool record or no actor on node 2"
            pool = out / "pool.jsonl"
            written = pool.read_text().count("\n") if pool.exists() else 0
            victims = actors_of(cluster.groups[1])
            if written >= 2 and victims:
                assert written < POOL, "the campaign ended before the kill"
                killed = victims[0]
                os.kill(killed, signal.SIGKILL)
            else:
                time.sleep(0.1)
        _, err = proc.communicate(timeout=600)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err[-3000:]
    assert "Traceback" not in err
    assert not alive(killed)
    assert records(out) == reference
    assert json.loads((out / "summary.json").read_text())["stopped_by"] == "pool-size"
