"""Replay every bug of a toy campaign folder in this (fresh) process.

Usage: python tests/reports/replay_all.py DIR — prints "<records> <ids that failed>" as
JSON, for the fresh-process replay test.
"""

import json
import sys
from pathlib import Path

from pifuzz_dsl.reports.bug_replay import read_bug_records, replay_bug
from tests.reports.toy_helpers import open_toy_campaign

if __name__ == "__main__":
    root = Path(sys.argv[1])
    opened = open_toy_campaign(root)
    records = read_bug_records(root / "bugs.jsonl")
    failed = [r["id"] for n, r in enumerate(records) if not replay_bug(opened, r, n).reproduced]
    print(json.dumps({"records": len(records), "failed": failed}))
