"""The campaign folder: append-only JSONL files that lose nothing already found.

Every record is written as one line and flushed to the operating system as soon as it
exists, so a killed campaign (Ctrl-C, SIGKILL, a crash of pifuzz) keeps every pool state
and bug it reported: the kernel holds the bytes whatever happens to the process. Only
``fsync``, which makes them survive a crash of the operating system or a power cut, is
grouped (``GroupCommit``): pool and error records are fsynced at most every
``commit_window_s`` (50 ms by default), while a bug is fsynced, with every record before
it, before the campaign reports it: at the pool record that ends its state's judgement
(bug records come first), and in ``commit``, ``write_summary`` and ``close``, which every
stop path (the end, a signal, an error) goes through. What an OS crash can lose is thus
the pool and error records of one window and no reported bug, and ``--resume`` re-finds
and re-judges lost pool states (the fuzzer is deterministic), so the same bugs come
back. ``commit_window_s=0`` fsyncs every record, as pifuzz did before. A kill in the
middle of a write leaves a partial last line; readers detect it (no trailing newline or
invalid JSON) and drop it. ``campaign.json`` and ``summary.json`` are replaced
atomically.

One writer at a time: ``fuzz`` and ``fuzz --resume`` hold an exclusive ``flock`` on
``campaign.lock`` (which holds the holder's pid) for as long as they write; a second
one is refused with that pid. Readers (``replay``, ``report``) take no lock: they only
read, and skip a torn last line like any other.

Resuming (``CampaignStore.reopen``) repairs the folder before appending, and never drops
a record silently:

* torn last lines are cut off, and bug and error records of the state whose judgement was
  interrupted (no pool record yet) are dropped, because that state is judged again;
* a damaged ``bugs.jsonl`` (a torn or unreadable line anywhere, a missing line, an id out
  of sequence) or a pool state with fewer bug records than its pool record says it had
  (``judgement.bugs``; for older records, an oracle flagged with no bug record) makes
  that pool state and every later one be judged again: their pool records are kept in
  memory (``rejudge``) and rewritten as the judgement repeats, which is a pure function of
  the state, so the same bugs come back with the same ids;
* a bug naming a pool state that ``pool.jsonl`` does not hold is dropped, and that state is
  found (the fuzzer is deterministic) and judged again.

Each repair beyond the routine one is described in ``notes`` for the user.
"""

from __future__ import annotations

import fcntl
import json
import math
import os
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from pifuzz_dsl.inputs import InputFileError, describe_size, open_input_file, read_input_file

CAMPAIGN_FILE = "campaign.json"
POOL_FILE = "pool.jsonl"
BUGS_FILE = "bugs.jsonl"
ERRORS_FILE = "errors.jsonl"
SUMMARY_FILE = "summary.json"
IR_FILE = "spec.ir.json"
LOCK_FILE = "campaign.lock"


MAX_JSON_FILE_BYTES = 16 * 1024 * 1024
"""``campaign.json`` or ``summary.json`` larger than this is refused (they are KiB)."""
MAX_RECORD_BYTES = 64 * 1024 * 1024
"""One line of a JSONL file longer than this is refused (records are KiB to a few MiB)."""
DEFAULT_COMMIT_WINDOW_S = 0.05
"""Pool and error records are fsynced at most this often (bug records before they are
reported). One fsync costs ~6 ms on this machine's disk, about a tenth of judging a
Highway state, so fsyncing every record was ~10 % of a campaign; see ``GroupCommit``."""


class StoreError(Exception):
    """The campaign folder cannot be used (it holds another campaign, it is unreadable)."""


class CampaignFileError(StoreError):
    """A campaign file is not a regular file, is too large, or holds a malformed value;
    the message is one line naming the file (and the line and field), which are also
    kept as attributes. The one error type of a bad record (``records.RecordError``)."""

    def __init__(self, message: str, *, path: Path | None = None, line: int | None = None,
                 field: str | None = None) -> None:
        super().__init__(message)
        self.path = path
        self.line = line
        self.field = field


# -- reading campaign files: the one way every command opens them -------------------------
def read_json_file(path: Path, what: str = "campaign file",
                   max_bytes: int | None = None) -> Any:
    """The JSON value of the regular file ``path`` (never a FIFO or a device; at most
    ``max_bytes``), or a ``CampaignFileError`` naming it."""
    limit = MAX_JSON_FILE_BYTES if max_bytes is None else max_bytes
    try:
        data = read_input_file(path, what=what, max_bytes=limit)
    except InputFileError as err:
        raise CampaignFileError(str(err)) from None
    try:
        return json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError) as err:
        raise CampaignFileError(f"{path}: unreadable {what} ({err})", path=path) from None


def iter_lines(path: Path, max_line: int | None = None) -> Iterator[tuple[int, str, bool]]:
    """``(number, text, ended)`` for each line of the regular file ``path``, one at a time
    (1-based numbers; ``ended``: the line has its end of line). A FIFO, a device or a
    line longer than ``max_line`` bytes is a ``CampaignFileError``; bytes that are not
    UTF-8 are replaced (the line then is not JSON)."""
    try:
        fd = open_input_file(path, what="campaign record file")
    except InputFileError as err:
        raise CampaignFileError(str(err)) from None
    if max_line is None:
        max_line = MAX_RECORD_BYTES
    with os.fdopen(fd, "rb") as fh:
        number = 0
        while True:
            try:
                raw = fh.readline(max_line + 1)
            except OSError as err:
                raise CampaignFileError(
                    f"{path}: cannot read ({err.strerror or err})") from None
            if not raw:
                return
            number += 1
            ended = raw.endswith(b"\n")
            if not ended and len(raw) > max_line:
                raise CampaignFileError(
                    f"{path}:{number}: line longer than {describe_size(max_line)}; not a "
                    "campaign record", path=path, line=number)
            text = raw.decode("utf-8", errors="replace")
            yield number, text[:-1] if ended else text, ended


def _record(line: str) -> tuple[Any, str | None]:
    """The JSON value of a line, or why it is none."""
    try:
        return json.loads(line), None
    except ValueError as err:
        return None, f"is not a JSON record ({getattr(err, 'msg', err)})"
    except RecursionError:
        return None, "is not a JSON record (nested too deeply)"


def write_json_atomic(path: Path, data: Any) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w", encoding="utf-8") as fh:
        json.dump(data, fh, indent=2, sort_keys=True)
        fh.write("\n")
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def read_jsonl(path: Path) -> list[dict[str, Any]]:
    """All complete records of a JSONL file; a torn last line is dropped. A line that is
    not a JSON object (anywhere but a torn last line) is a ``StoreError`` naming it."""
    if not os.path.lexists(path):
        return []
    records: list[dict[str, Any]] = []
    pending: str | None = None  # a bad complete line: an error unless it is the last
    for number, line, ended in iter_lines(path):
        if pending is not None:
            raise StoreError(pending)
        if not ended:
            break  # torn write at the end (no end of line): dropped
        if not line.strip():
            continue
        record, why = _record(line)
        if why is not None:
            pending = f"{path}:{number}: {why.removeprefix('is ')}"
            continue
        if not isinstance(record, dict):
            raise CampaignFileError(f"{path}:{number}: not a JSON object (a record must be one)",
                                    path=path, line=number)
        records.append(record)
    return records


def rewrite_jsonl_atomic(path: Path, records: list[dict[str, Any]]) -> None:
    """Replace ``path`` by exactly ``records`` (temp file, fsync, rename, fsync the folder):
    a kill during the rewrite leaves either the old file or the new one, never a mix."""
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w", encoding="utf-8") as fh:
        for record in records:
            fh.write(json.dumps(record, sort_keys=True, separators=(",", ":")) + "\n")
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    try:
        fd = os.open(path.parent, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@dataclass
class JsonlScan:
    """A JSONL file read up to its first damaged line (torn, not JSON, not an object)."""

    records: list[dict[str, Any]]
    damaged_line: int | None = None
    """1-based number of the first line that is not a complete record (None: none)."""
    reason: str = ""
    lines_after: int = 0
    """Complete-looking lines after the damaged one (not read: their order is suspect)."""
    torn_tail: bool = False
    """The damage is only a partial last line: what a kill during a write leaves."""


def scan_jsonl(path: Path) -> JsonlScan:
    """The records of ``path`` before its first damaged line, and where that is."""
    if not os.path.lexists(path):
        return JsonlScan([])
    records: list[dict[str, Any]] = []
    damaged: tuple[int, str] | None = None
    after = 0
    for number, line, ended in iter_lines(path):
        if damaged is not None:
            after += bool(ended or line.strip())
            continue
        if not ended:
            if line.strip():
                return JsonlScan(records, number, "is torn (no end of line)", 0, True)
            break
        if not line.strip():
            continue
        record, why = _record(line)
        if why is None and not isinstance(record, dict):
            why = "is not a JSON object"
        if why is not None:
            damaged = (number, why)
            continue
        records.append(record)
    if damaged is not None:
        return JsonlScan(records, damaged[0], damaged[1], after)
    return JsonlScan(records)


class CampaignLock:
    """An exclusive ``flock`` on ``campaign.lock`` in the campaign folder, holding the
    holder's pid. The kernel releases it when the holder exits, even by SIGKILL, so a
    stale file never blocks anyone; only a live writer does."""

    def __init__(self, path: Path, fd: int) -> None:
        self.path = path
        self._fd: int | None = fd

    @classmethod
    def acquire(cls, root: Path) -> CampaignLock:
        path = Path(root) / LOCK_FILE
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as err:
            raise StoreError(f"cannot lock {root}: {err.strerror or err}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            holder = _read_pid(fd)
            os.close(fd)
            who = f"pid {holder}" if holder else "a process whose pid it has not written yet"
            raise StoreError(
                f"{root} is in use: another pifuzz process ({who}) is writing this campaign "
                f"and holds {path}; wait for it to end or stop it, then try again"
            ) from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        os.fsync(fd)
        return cls(path, fd)

    def release(self) -> None:
        if self._fd is None:
            return
        fcntl.flock(self._fd, fcntl.LOCK_UN)
        os.close(self._fd)
        self._fd = None


def _read_pid(fd: int) -> int | None:
    try:
        os.lseek(fd, 0, os.SEEK_SET)
        text = os.read(fd, 64).decode("ascii", "replace").strip()
    except OSError:
        return None
    return int(text) if text.isdigit() else None


def live_writer(root: Path) -> int | None:
    """The pid in ``root``'s lock file if that process is alive (a campaign being written
    now), else None. Reads only: probing the lock itself could make a starting writer
    see it taken."""
    try:
        text = (Path(root) / LOCK_FILE).read_text(encoding="ascii", errors="replace").strip()
    except OSError:
        return None
    if not text.isdigit() or int(text) == os.getpid():
        return None
    try:
        os.kill(int(text), 0)
    except PermissionError:
        return int(text)
    except OSError:
        return None
    return int(text)


class JsonlWriter:
    """One append-only JSONL file. ``append`` writes a line and flushes it to the OS (a
    killed process loses nothing); ``sync`` fsyncs what was appended since the last
    ``sync`` (an OS crash loses nothing synced). ``sync_each`` fsyncs every line, the
    behaviour of a writer nobody groups commits for."""

    def __init__(self, path: Path, sync_each: bool = True,
                 fsync: Callable[[int], None] = os.fsync) -> None:
        self.path = path
        self.sync_each = sync_each
        self._fsync = fsync
        self._fh: TextIO = path.open("a", encoding="utf-8")
        self.written = 0
        """Lines appended through this writer."""
        self.synced = 0
        """Of those, lines known to be fsynced."""
        self.fsyncs = 0
        self.fsync_seconds = 0.0

    @property
    def dirty(self) -> bool:
        return self.synced < self.written

    def append(self, record: dict[str, Any]) -> None:
        self._fh.write(json.dumps(record, sort_keys=True, separators=(",", ":")) + "\n")
        self._fh.flush()
        self.written += 1
        if self.sync_each:
            self.sync()

    def sync(self) -> None:
        """fsync the lines appended since the last sync (none: no system call)."""
        if not self.dirty:
            return
        started = time.perf_counter()
        self._fsync(self._fh.fileno())
        self.fsync_seconds += time.perf_counter() - started
        self.fsyncs += 1
        self.synced = self.written

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.flush()
            self.sync()
        self._fh.close()


class GroupCommit:
    """When the store fsyncs: the pure rule, kept apart from files so it can be tested on
    a fake clock.

    ``due()``: a record written now triggers a commit when at least ``window_s`` passed
    since the last one; so the window alone commits at most once per window, and the
    records not yet fsynced were all written within one window after the last commit
    (one record, if states take longer than a window to judge: nothing is written in
    between to trigger a commit, and a timer thread would have to share the files with
    the signal handlers). A bug record is never left to the window: the store commits
    before the bug is reported."""

    def __init__(self, window_s: float = DEFAULT_COMMIT_WINDOW_S,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if not (isinstance(window_s, (int, float)) and math.isfinite(window_s)
                and window_s >= 0):
            raise ValueError(f"commit window must be a finite number of seconds >= 0, "
                             f"not {window_s!r}")
        self.window_s = float(window_s)
        self.clock = clock
        self.last = -math.inf
        self.commits = 0

    def due(self) -> bool:
        return self.window_s == 0 or self.clock() - self.last >= self.window_s

    def committed(self) -> None:
        self.last = self.clock()
        self.commits += 1


class CampaignStore:
    """A campaign folder open for appending: the writer's lock, the three JSONL files and
    their group commit (see the module's notes). ``commit_window_s`` bounds how long pool
    and error records may wait for their fsync; ``clock`` and ``fsync`` are there for
    tests and the bench."""

    def __init__(self, root: Path, lock: CampaignLock | None = None, *,
                 commit_window_s: float = DEFAULT_COMMIT_WINDOW_S,
                 clock: Callable[[], float] = time.monotonic,
                 fsync: Callable[[int], None] = os.fsync) -> None:
        self.root = root
        self.lock = lock
        self.pool: JsonlWriter | None = None
        self.bugs: JsonlWriter | None = None
        self.errors: JsonlWriter | None = None
        self.group = GroupCommit(commit_window_s, clock)
        self._fsync = fsync

    def _open_writers(self) -> None:
        for name, attr in ((POOL_FILE, "pool"), (BUGS_FILE, "bugs"), (ERRORS_FILE, "errors")):
            setattr(self, attr, JsonlWriter(self.root / name, sync_each=False,
                                            fsync=self._fsync))

    @property
    def fsyncs(self) -> int:
        """fsync calls on the JSONL files so far."""
        return sum(w.fsyncs for w in self._writers())

    @property
    def fsync_seconds(self) -> float:
        """Seconds spent in those fsync calls."""
        return sum(w.fsync_seconds for w in self._writers())

    def _writers(self) -> list[JsonlWriter]:
        return [w for w in (self.errors, self.bugs, self.pool) if w is not None]

    @classmethod
    def create(cls, root: Path, campaign: dict[str, Any], ir: dict[str, Any], *,
               commit_window_s: float = DEFAULT_COMMIT_WINDOW_S,
               clock: Callable[[], float] = time.monotonic,
               fsync: Callable[[int], None] = os.fsync) -> CampaignStore:
        """A new campaign folder holding ``campaign`` (``campaign.json``, checked against
        ``records.CampaignMeta`` before anything is written) and the IR copy."""
        root = Path(root)
        if root.exists() and not root.is_dir():
            raise StoreError(f"{root} exists and is not a folder; choose a new or empty folder")
        if _holds_anything(root) and not (root / CAMPAIGN_FILE).exists():
            raise StoreError(f"{root} is not empty; choose an empty or new --out folder")
        try:
            root.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise StoreError(f"cannot create {root}: {err.strerror}") from None
        lock = CampaignLock.acquire(root)
        try:
            if (root / CAMPAIGN_FILE).exists():
                raise StoreError(
                    f"{root} already holds a campaign; continue it with --resume {root} "
                    "or choose another --out folder"
                )
            if _holds_anything(root):  # filled between the check above and the lock
                raise StoreError(f"{root} is not empty; choose an empty or new --out folder")
            from pifuzz_dsl.engine.records import parse_campaign_meta

            parse_campaign_meta(campaign, root / CAMPAIGN_FILE)  # what readers will check
            store = cls(root, lock, commit_window_s=commit_window_s, clock=clock, fsync=fsync)
            write_json_atomic(root / IR_FILE, ir)
            write_json_atomic(root / CAMPAIGN_FILE, campaign)
        except BaseException:
            lock.release()
            raise
        store._open_writers()
        return store

    @classmethod
    def reopen(
        cls, root: Path, lock: CampaignLock | None = None, *,
        commit_window_s: float = DEFAULT_COMMIT_WINDOW_S,
        clock: Callable[[], float] = time.monotonic,
        fsync: Callable[[int], None] = os.fsync,
    ) -> tuple[CampaignStore, dict[str, Any]]:
        """Repair a stopped or killed campaign's folder and open it for appending.

        Takes the folder's lock unless ``lock`` (already held) is given. Returns the store
        and the records kept: ``pool`` (a gap-free prefix of the pool whose bug records
        are complete), ``rejudge`` (the recorded pool states after it, to be judged
        again), ``bugs`` and ``errors`` of the ``pool`` states only, fuzzer-phase errors of
        trials up to the last recorded pool state's (later trials are re-run, so
        re-recorded), and ``notes``: what was repaired, for the user."""
        root = Path(root)
        own = lock is None
        lock = lock or CampaignLock.acquire(root)
        try:
            plan = plan_repair(root)
            for name, records in ((POOL_FILE, plan.pool), (BUGS_FILE, plan.bugs),
                                  (ERRORS_FILE, plan.errors)):
                rewrite_jsonl_atomic(root / name, records)
            (root / SUMMARY_FILE).unlink(missing_ok=True)  # rewritten when this session ends
        except BaseException:
            if own:
                lock.release()
            raise
        store = cls(root, lock, commit_window_s=commit_window_s, clock=clock, fsync=fsync)
        store._open_writers()
        return store, {"pool": plan.pool, "rejudge": plan.rejudge, "bugs": plan.bugs,
                       "errors": plan.errors, "notes": plan.notes}

    def add_pool_state(self, record: dict[str, Any]) -> None:
        """Append a pool record. It ends its state's judgement, whose bug records came
        before it: if any bug record waits for its fsync, everything is committed now,
        before the campaign reports the bug; else only when the window is due."""
        assert self.pool is not None and self.bugs is not None
        self.pool.append(record)
        if self.bugs.dirty or self.group.due():
            self.commit()

    def add_bug(self, record: dict[str, Any]) -> None:
        """Append a bug record; it is fsynced with its state's pool record at the latest
        (or by ``commit``), before the bug is reported."""
        assert self.bugs is not None
        self.bugs.append(record)
        if self.group.due():
            self.commit()

    def add_error(self, record: dict[str, Any]) -> None:
        assert self.errors is not None
        self.errors.append(record)
        if self.group.due():
            self.commit()

    def commit(self) -> None:
        """fsync every record appended so far (errors, bugs, then pool). The kernel may
        write any of them back earlier on its own; whatever order an OS crash leaves
        them in, ``--resume`` repairs (a pool state with fewer bug records than it counts
        is judged again)."""
        for writer in self._writers():
            writer.sync()
        self.group.committed()

    def write_summary(self, summary: dict[str, Any]) -> None:
        from pifuzz_dsl.engine.records import parse_summary

        parse_summary(summary, self.root / SUMMARY_FILE)  # what readers will check
        self.commit()  # the summary counts records: they are durable first
        write_json_atomic(self.root / SUMMARY_FILE, summary)

    def close(self) -> None:
        """Commit and close the files, release the lock (every stop path ends here)."""
        try:
            if any(w.dirty for w in self._writers()):
                self.commit()
        finally:
            for writer in (self.pool, self.bugs, self.errors):
                if writer is not None:
                    writer.close()
        if self.lock is not None:
            self.lock.release()
            self.lock = None


def _holds_anything(root: Path) -> bool:
    """Does ``root`` hold files other than a lock file (a folder that does not exist holds
    nothing)?"""
    try:
        return any(p.name != LOCK_FILE for p in root.iterdir())
    except (FileNotFoundError, NotADirectoryError):
        return False


@dataclass
class RepairPlan:
    pool: list[dict[str, Any]]
    rejudge: list[dict[str, Any]]
    bugs: list[dict[str, Any]]
    errors: list[dict[str, Any]]
    notes: list[str] = field(default_factory=list)


def _states(indices: list[int]) -> str:
    if len(indices) == 1:
        return f"pool state {indices[0]}"
    return f"pool states {indices[0]}–{indices[-1]}"


def plan_repair(root: Path) -> RepairPlan:
    """What ``reopen`` keeps, re-judges and drops (reads only; see the module's notes)."""
    root = Path(root)
    notes: list[str] = []
    scan = scan_jsonl(root / POOL_FILE)
    pool = scan.records
    for position, record in enumerate(pool):
        if record.get("index") != position:
            raise StoreError(f"{root / POOL_FILE}: pool record {position} is out of order")
    if scan.damaged_line is not None and not scan.torn_tail:
        notes.append(
            f"{POOL_FILE}: line {scan.damaged_line} {scan.reason}; it and the "
            f"{scan.lines_after} lines after it are dropped, and those pool states are "
            "found and judged again (the fuzzer is deterministic)"
        )
    kept = len(pool)
    last_trial = pool[-1]["trial"] if pool else -1

    bugs_scan = scan_jsonl(root / BUGS_FILE)
    good: list[dict[str, Any]] = []
    damage = None if bugs_scan.torn_tail else bugs_scan.damaged_line
    problem = bugs_scan.reason
    previous = 0
    for position, bug in enumerate(bugs_scan.records):
        index = bug.get("pool_index")
        why = None
        if bug.get("id") != f"B{position:06d}":
            why = f"has id {bug.get('id')!r} where B{position:06d} was expected"
        elif isinstance(index, bool) or not isinstance(index, int) or index < previous:
            why = f"names pool_index {index!r} after pool state {previous}"
        elif not isinstance(bug.get("oracle"), str):
            why = "names no oracle"
        if why is not None:
            damage, problem = _line_of(root / BUGS_FILE, position), why
            break
        previous = index
        good.append(bug)
    torn_bug = bugs_scan.torn_tail and damage is None
    beyond = [b for b in good if b["pool_index"] >= kept]
    in_pool = [b for b in good if b["pool_index"] < kept]
    far = sorted({b["pool_index"] for b in beyond if b["pool_index"] > kept})
    if far:
        notes.append(
            f"{BUGS_FILE}: {sum(b['pool_index'] > kept for b in beyond)} bug records name "
            f"{_states(far)}, which {POOL_FILE} does not hold (it ends at {kept}); they are "
            "dropped, and those states are judged again when the fuzzer finds them"
        )

    # Which recorded states lack bug records? The first one, and all after it, are
    # judged again (bug ids run in pool order, so later ids depend on it).
    found: Counter[int] = Counter(b["pool_index"] for b in in_pool)
    oracles_seen: dict[int, set[str]] = {}
    for b in in_pool:
        oracles_seen.setdefault(b["pool_index"], set()).add(b["oracle"])
    # Older records say only which oracles flagged a state, not how many bugs it had: a
    # file cut after some of the last state's bug records (even at a line's end) would
    # look complete, so that state is judged again unless a later state's bugs follow.
    uncertain = in_pool[-1]["pool_index"] if in_pool and not beyond else None
    first_bad = kept
    counted_short: tuple[int, int] | None = None  # (found, expected) of first_bad
    for record in pool:
        i = record["index"]
        judged = record.get("judgement") if isinstance(record.get("judgement"), dict) else {}
        expected = judged.get("bugs")
        old_record = False
        if isinstance(expected, int) and not isinstance(expected, bool):
            complete = found[i] == expected
            counted_short = (found[i], expected)
        else:  # older records: every flagged oracle must have a bug record here
            flagged = {o for o, v in (record.get("verdicts") or {}).items() if v}
            complete = oracles_seen.get(i, set()) == flagged and i != uncertain
            old_record = True
        if not complete:
            first_bad = i
            break
    else:
        old_record = False
    if damage is not None or first_bad < kept:
        lost = [r["index"] for r in pool[first_bad:]]
        if damage is not None:
            where = f"line {damage} {problem}"
        elif torn_bug:
            where = f"line {bugs_scan.damaged_line} {bugs_scan.reason}"
        elif old_record and first_bad == uncertain:
            where = (f"the pool records (written by an older pifuzz) do not count their bugs, "
                     f"so the last bug records, of pool state {first_bad}, may be cut short")
        elif not old_record and counted_short is not None:
            where = (f"pool state {first_bad} has {counted_short[0]} bug records where its "
                     f"pool record ({POOL_FILE}, judgement.bugs) counts {counted_short[1]}")
        else:
            where = "bug records are missing"
        redone = sum(b["pool_index"] >= first_bad for b in in_pool)
        if lost:
            notes.append(
                f"{BUGS_FILE}: {where}; {_states(lost)} (recorded in {POOL_FILE}) are judged "
                f"again before the campaign goes on, and their bug records are written anew "
                f"with the same ids ({redone} of those were still readable)"
            )
        else:
            notes.append(f"{BUGS_FILE}: {where}; it concerns no recorded pool state, so "
                         "nothing recorded is lost")

    def kept_error(e: dict[str, Any]) -> bool:
        if e.get("pool_index") is not None:
            return bool(e["pool_index"] < first_bad)
        return bool(e.get("trial", last_trial + 1) <= last_trial)

    errors_scan = scan_jsonl(root / ERRORS_FILE)
    if errors_scan.damaged_line is not None and not errors_scan.torn_tail:
        notes.append(
            f"{ERRORS_FILE}: line {errors_scan.damaged_line} {errors_scan.reason}; it and "
            f"the {errors_scan.lines_after} lines after it are dropped (environment faults "
            "of states judged again are recorded again)"
        )
    errors = [e for e in errors_scan.records if kept_error(e)]
    return RepairPlan(
        pool=pool[:first_bad],
        rejudge=pool[first_bad:],
        bugs=[b for b in in_pool if b["pool_index"] < first_bad],
        errors=errors,
        notes=notes,
    )


def _line_of(path: Path, position: int) -> int:
    """The 1-based line number of the ``position``-th non-blank line of ``path``."""
    seen = -1
    for number, line, _ in iter_lines(path):
        if line.strip():
            seen += 1
            if seen == position:
                return number
    return position + 1


# -- campaign.json: parsed by records.py (the one loader); kept here for older callers ------
def check_campaign_record(meta: Any, path: Path) -> dict[str, Any]:
    """``meta`` (campaign.json's value) if it has the shape and ranges of a campaign
    record (``records.CampaignMeta``), else a ``CampaignFileError`` naming the file and
    the field."""
    from pifuzz_dsl.engine.records import parse_campaign_meta

    parse_campaign_meta(meta, path)
    return dict(meta)


def read_campaign_record(root: Path) -> dict[str, Any]:
    """``root``'s ``campaign.json`` as read, checked (``records.read_campaign_meta``)."""
    from pifuzz_dsl.engine.records import read_campaign_meta

    return read_campaign_meta(root).as_dict()


def finite_number(value: Any) -> bool:
    return (isinstance(value, (int, float)) and not isinstance(value, bool)
            and math.isfinite(value))


def load_campaign(root: Path) -> dict[str, Any]:
    """A campaign folder as plain dicts: ``campaign`` (checked), ``pool``, ``bugs``,
    ``errors`` and ``summary`` (checked; None before a session ended), read by
    ``records.load_folder``, the one loader."""
    from pifuzz_dsl.engine.records import load_folder

    folder = load_folder(Path(root))
    return {
        "campaign": folder.meta.as_dict(),
        "pool": folder.pool,
        "bugs": folder.bugs,
        "errors": folder.errors,
        "summary": folder.summary.as_dict() if folder.summary is not None else None,
    }
