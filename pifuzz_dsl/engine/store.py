"""The campaign folder: append-only JSONL files that lose nothing already found.

Every record is written as one line, flushed and fsynced as soon as it exists, so a
killed campaign keeps every pool state and bug it reported. A kill in the middle of a
write leaves a partial last line; readers detect it (no trailing newline or invalid
JSON) and drop it. ``campaign.json`` and ``summary.json`` are replaced atomically.

Resuming (``CampaignStore.reopen``) repairs a killed campaign's folder before appending:
torn last lines are cut off, and bug and error records of the state whose judgement was
interrupted (no pool record yet) are dropped by an atomic rewrite, because that state is
judged again. What remains is exactly what an uninterrupted run had written by then.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, TextIO

CAMPAIGN_FILE = "campaign.json"
POOL_FILE = "pool.jsonl"
BUGS_FILE = "bugs.jsonl"
ERRORS_FILE = "errors.jsonl"
SUMMARY_FILE = "summary.json"
IR_FILE = "spec.ir.json"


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
    def __init__(self, root: Path) -> None:
        self.root = root
        self.pool: JsonlWriter | None = None
        self.bugs: JsonlWriter | None = None
        self.errors: JsonlWriter | None = None

    @classmethod
    def create(cls, root: Path, campaign: dict[str, Any], ir: dict[str, Any]) -> CampaignStore:
        root = Path(root)
        if root.exists() and any(root.iterdir()):
            if (root / CAMPAIGN_FILE).exists():
                raise StoreError(
                    f"{root} already holds a campaign; continue it with --resume {root} "
                    "or choose another --out folder"
                )
            raise StoreError(f"{root} is not empty; choose an empty or new --out folder")
        try:
            root.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise StoreError(f"cannot create {root}: {err.strerror}") from None
        store = cls(root)
        write_json_atomic(root / IR_FILE, ir)
        write_json_atomic(root / CAMPAIGN_FILE, campaign)
        store.pool = JsonlWriter(root / POOL_FILE)
        store.bugs = JsonlWriter(root / BUGS_FILE)
        store.errors = JsonlWriter(root / ERRORS_FILE)
        return store

    @classmethod
    def reopen(cls, root: Path) -> tuple[CampaignStore, dict[str, list[dict[str, Any]]]]:
        """Repair a stopped or killed campaign's folder and open it for appending.

        Returns the store and the records kept: ``pool`` (a gap-free prefix of the pool),
        ``bugs`` and ``errors`` of those states only, and fuzzer-phase errors of trials
        before the last kept pool state's (later trials are re-run, so re-recorded)."""
        root = Path(root)
        pool = read_jsonl(root / POOL_FILE)
        for position, record in enumerate(pool):
            if record.get("index") != position:
                raise StoreError(f"{root / POOL_FILE}: pool record {position} is out of order")
        kept = len(pool)
        last_trial = pool[-1]["trial"] if pool else -1
        bugs = [b for b in read_jsonl(root / BUGS_FILE) if b.get("pool_index", kept) < kept]
        for position, bug in enumerate(bugs):
            if bug.get("id") != f"B{position:06d}":
                raise StoreError(f"{root / BUGS_FILE}: bug record {position} is out of order")

        def kept_error(e: dict[str, Any]) -> bool:
            if e.get("pool_index") is not None:
                return bool(e["pool_index"] < kept)
            return bool(e.get("trial", last_trial + 1) <= last_trial)

        errors = [e for e in read_jsonl(root / ERRORS_FILE) if kept_error(e)]
        for name, records in ((POOL_FILE, pool), (BUGS_FILE, bugs), (ERRORS_FILE, errors)):
            rewrite_jsonl_atomic(root / name, records)
        (root / SUMMARY_FILE).unlink(missing_ok=True)  # rewritten when this session ends
        store = cls(root)
        store.pool = JsonlWriter(root / POOL_FILE)
        store.bugs = JsonlWriter(root / BUGS_FILE)
        store.errors = JsonlWriter(root / ERRORS_FILE)
        return store, {"pool": pool, "bugs": bugs, "errors": errors}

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
