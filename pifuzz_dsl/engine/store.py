"""The campaign folder: append-only JSONL files that lose nothing already found.

Every record is written as one line, flushed and fsynced as soon as it exists, so a
killed campaign keeps every pool state and bug it reported. A kill in the middle of a
write leaves a partial last line; readers detect it (no trailing newline or invalid
JSON) and drop it. ``campaign.json`` and ``summary.json`` are replaced atomically.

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
import os
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

CAMPAIGN_FILE = "campaign.json"
POOL_FILE = "pool.jsonl"
BUGS_FILE = "bugs.jsonl"
ERRORS_FILE = "errors.jsonl"
SUMMARY_FILE = "summary.json"
IR_FILE = "spec.ir.json"
LOCK_FILE = "campaign.lock"


class StoreError(Exception):
    """The campaign folder cannot be used (it holds another campaign, it is unreadable)."""


def write_json_atomic(path: Path, data: Any) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w", encoding="utf-8") as fh:
        json.dump(data, fh, indent=2, sort_keys=True)
        fh.write("\n")
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def read_jsonl(path: Path) -> list[dict[str, Any]]:
    """All complete records of a JSONL file; a torn last line is dropped."""
    if not path.exists():
        return []
    records: list[dict[str, Any]] = []
    with path.open("r", encoding="utf-8") as fh:
        lines = fh.read().split("\n")
    # A file written by this module ends with "\n": the final element is then empty.
    complete, tail = lines[:-1], lines[-1]
    for number, line in enumerate(complete, start=1):
        if not line.strip():
            continue
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError as err:
            if number == len(complete) and not tail:
                break  # torn write followed by nothing: drop it
            raise StoreError(f"{path}:{number}: not a JSON record ({err.msg})") from None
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
    if not path.exists():
        return JsonlScan([])
    with path.open("r", encoding="utf-8", errors="replace") as fh:
        lines = fh.read().split("\n")
    complete, tail = lines[:-1], lines[-1]
    records: list[dict[str, Any]] = []
    for number, line in enumerate(complete, start=1):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
        except json.JSONDecodeError as err:
            return JsonlScan(records, number, f"is not a JSON record ({err.msg})",
                             len(complete) - number + bool(tail.strip()))
        if not isinstance(record, dict):
            return JsonlScan(records, number, "is not a JSON object",
                             len(complete) - number + bool(tail.strip()))
        records.append(record)
    if tail.strip():
        return JsonlScan(records, len(complete) + 1, "is torn (no end of line)", 0, True)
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
    def __init__(self, path: Path) -> None:
        self.path = path
        self._fh: TextIO = path.open("a", encoding="utf-8")

    def append(self, record: dict[str, Any]) -> None:
        self._fh.write(json.dumps(record, sort_keys=True, separators=(",", ":")) + "\n")
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def close(self) -> None:
        self._fh.close()


class CampaignStore:
    def __init__(self, root: Path, lock: CampaignLock | None = None) -> None:
        self.root = root
        self.lock = lock
        self.pool: JsonlWriter | None = None
        self.bugs: JsonlWriter | None = None
        self.errors: JsonlWriter | None = None

    @classmethod
    def create(cls, root: Path, campaign: dict[str, Any], ir: dict[str, Any]) -> CampaignStore:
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
            store = cls(root, lock)
            write_json_atomic(root / IR_FILE, ir)
            write_json_atomic(root / CAMPAIGN_FILE, campaign)
        except BaseException:
            lock.release()
            raise
        store.pool = JsonlWriter(root / POOL_FILE)
        store.bugs = JsonlWriter(root / BUGS_FILE)
        store.errors = JsonlWriter(root / ERRORS_FILE)
        return store

    @classmethod
    def reopen(
        cls, root: Path, lock: CampaignLock | None = None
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
        store = cls(root, lock)
        store.pool = JsonlWriter(root / POOL_FILE)
        store.bugs = JsonlWriter(root / BUGS_FILE)
        store.errors = JsonlWriter(root / ERRORS_FILE)
        return store, {"pool": plan.pool, "rejudge": plan.rejudge, "bugs": plan.bugs,
                       "errors": plan.errors, "notes": plan.notes}

    def add_pool_state(self, record: dict[str, Any]) -> None:
        assert self.pool is not None
        self.pool.append(record)

    def add_bug(self, record: dict[str, Any]) -> None:
        assert self.bugs is not None
        self.bugs.append(record)

    def add_error(self, record: dict[str, Any]) -> None:
        assert self.errors is not None
        self.errors.append(record)

    def write_summary(self, summary: dict[str, Any]) -> None:
        write_json_atomic(self.root / SUMMARY_FILE, summary)

    def close(self) -> None:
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
    for record in pool:
        i = record["index"]
        judged = record.get("judgement") if isinstance(record.get("judgement"), dict) else {}
        expected = judged.get("bugs")
        if isinstance(expected, int) and not isinstance(expected, bool):
            complete = found[i] == expected
        else:  # older records: every flagged oracle must have a bug record here
            flagged = {o for o, v in (record.get("verdicts") or {}).items() if v}
            complete = oracles_seen.get(i, set()) == flagged and i != uncertain
        if not complete:
            first_bad = i
            break
    if damage is not None or first_bad < kept:
        lost = [r["index"] for r in pool[first_bad:]]
        if damage is not None:
            where = f"line {damage} {problem}"
        elif torn_bug:
            where = f"line {bugs_scan.damaged_line} {bugs_scan.reason}"
        elif first_bad == uncertain:
            where = (f"the pool records (written by an older pifuzz) do not count their bugs, "
                     f"so the last bug records, of pool state {first_bad}, may be cut short")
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
    with path.open("r", encoding="utf-8", errors="replace") as fh:
        for number, line in enumerate(fh, start=1):
            if line.strip():
                seen += 1
                if seen == position:
                    return number
    return position + 1


def load_campaign(root: Path) -> dict[str, Any]:
    """Read a campaign folder: settings, pool, bugs, summary."""
    root = Path(root)
    path = root / CAMPAIGN_FILE
    if not path.exists():
        raise StoreError(f"{root} holds no campaign (no {CAMPAIGN_FILE})")
    try:
        campaign = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as err:
        raise StoreError(f"{path}: unreadable ({err})") from None
    summary_path = root / SUMMARY_FILE
    summary = json.loads(summary_path.read_text()) if summary_path.exists() else None
    return {
        "campaign": campaign,
        "pool": read_jsonl(root / POOL_FILE),
        "bugs": read_jsonl(root / BUGS_FILE),
        "errors": read_jsonl(root / ERRORS_FILE),
        "summary": summary,
    }
