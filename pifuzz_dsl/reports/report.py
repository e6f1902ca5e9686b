"""The written report: ``report.md`` (or ``report.html``) plus ``bugs_vs_pool.png``.

The report is built once as a list of blocks (heading, paragraph, table, image, list)
and rendered to either format, so the Markdown and HTML reports always say the same
thing. It holds: the campaigns and their settings, the per-oracle table, Figure 3 (with
a warning where the seed oracles' precision says nothing), guard rejections in total and
per operation, fuzzer statistics and the top unique bugs with the command that replays
each one.
"""

from __future__ import annotations

import html
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pifuzz_dsl.engine.oracles import REGISTRY
from pifuzz_dsl.engine.store import BUGS_FILE
from pifuzz_dsl.reports.figure import common_grid_size, plot_bugs_vs_pool
from pifuzz_dsl.reports.runs import CampaignRun, oracle_order
from pifuzz_dsl.reports.table import (
    COLUMNS,
    fuzzer_table,
    ground_truth_table,
    oracle_rows,
    rejection_table,
)

FIGURE_FILE = "bugs_vs_pool.png"
TOP_BUGS = 10
BY_OPERATION = "rejections_by_operation"
"""The summary's rejection counts per operation and kind (absent before pifuzz kept them)."""


def operation_rejection_table(runs: list[CampaignRun]) -> tuple[list[str], list[list[str]]]:
    """Rejections broken down per operation: a row per (operation, kind), a column per
    run; ``—`` for a run that kept no such counts (no summary, or written before them).
    A guard that rejects nearly every candidate of one operation is invisible in the
    totals when the other operations are fine; here it stands out."""
    keys = sorted({(op, kind) for run in runs for op, kinds in _by_operation(run).items()
                   for kind in kinds})
    header = ["operation", "rejection", *[run.label for run in runs]]
    rows = []
    for op, kind in keys:
        cells = [op, kind]
        for run in runs:
            counts = _by_operation(run)
            kept = run.summary is not None and isinstance(run.summary.get(BY_OPERATION), dict)
            cells.append(str(counts.get(op, {}).get(kind, 0)) if kept else "—")
        rows.append(cells)
    return header, rows


def _by_operation(run: CampaignRun) -> dict[str, dict[str, int]]:
    table = run.summary.get(BY_OPERATION) if run.summary is not None else None
    if not isinstance(table, dict):
        return {}
    return {str(op): {str(k): n for k, n in kinds.items() if isinstance(n, int)}
            for op, kinds in table.items() if isinstance(kinds, dict)}


def seed_precision_warnings(runs: list[CampaignRun]) -> list[str]:
    """A warning for each campaign on which PerfectSeedBug flagged exactly the states
    FailureSeedBug did: under the recorded seeds every failure was avoidable, so each
    seed oracle's precision against PerfectSeedBug is 1 by construction and says nothing
    about it there (PerfectBug, over the seeds' distribution, still does)."""
    out = []
    for run in runs:
        if "failureseedbug" not in run.oracles or "perfectseedbug" not in run.oracles:
            continue
        failures = {int(b["pool_index"]) for b in run.bugs if b["oracle"] == "failureseedbug"}
        perfect = {int(b["pool_index"]) for b in run.bugs if b["oracle"] == "perfectseedbug"}
        if failures and failures == perfect:
            out.append(
                f"{run.root}: PerfectSeedBug flagged exactly the {len(failures)} states "
                "FailureSeedBug did: under its seed every failure was avoidable, so the seed "
                "oracles' precision against PerfectSeedBug is 1 by construction and says "
                "nothing on this campaign (compare MMBug with PerfectBug instead)")
    return out


@dataclass
class Heading:
    text: str
    level: int = 2


@dataclass
class Paragraph:
    text: str


@dataclass
class Table:
    header: list[str]
    rows: list[list[str]]


@dataclass
class Image:
    path: str
    alt: str


@dataclass
class Bullets:
    items: list[str]


Block = Heading | Paragraph | Table | Image | Bullets


def _campaign_table(runs: list[CampaignRun]) -> Table:
    rows = []
    for run in runs:
        spec = run.meta.get("spec") or {}
        policy = run.meta.get("policy") or {}
        rows.append(
            [
                run.label,
                str(spec.get("domain", "—")),
                str(spec.get("source", "—")),
                str(policy.get("source", "—")),
                str(run.meta.get("master_seed", "—")),
                str(run.pool_size),
                "yes" if run.finished else "no (no summary.json)",
            ]
        )
    header = ["campaign", "domain", "spec", "policy", "master seed", "pool size", "finished"]
    return Table(header, rows)


def _settings_blocks(runs: list[CampaignRun]) -> list[Block]:
    settings = [run.meta.get("settings") for run in runs]
    known = [s for s in settings if isinstance(s, dict)]
    if not known:
        return [Paragraph("The campaign records hold no fuzzer/oracle settings.")]
    first = known[0]
    rows = [[key, json.dumps(first[key])] for key in sorted(first)]
    blocks: list[Block] = [Table(["setting", "value"], rows)]
    if any(s != first for s in known[1:]):
        blocks.append(
            Paragraph(
                "Warning: the campaigns do not share these settings; "
                "the table shows the first campaign's."
            )
        )
    options = runs[0].meta.get("options")
    if isinstance(options, dict):
        rows = [[key, json.dumps(options[key])] for key in sorted(options)]
        blocks.append(Table(["campaign option", "value"], rows))
    return blocks


def _describe_witness(witness: Any) -> str:
    if not isinstance(witness, dict):
        return "—"
    params = ", ".join(f"{k}={v}" for k, v in sorted((witness.get("params") or {}).items()))
    return f"{witness.get('operation', '?')}({params}) [{witness.get('role', '?')}]"


def _describe_outcomes(outcomes: Any) -> str:
    if not isinstance(outcomes, dict):
        return "—"
    parts = []
    for key, value in outcomes.items():
        parts.append(f"{key}={value:.3g}" if isinstance(value, float) else f"{key}={value}")
    return ", ".join(parts)


@dataclass
class BuggyState:
    run: CampaignRun
    pool_index: int
    oracles: list[str]
    representative: int
    """Position in ``run.bugs`` of the bug shown (and replayed) for this state."""


def _rank(oracle: str) -> int:
    """Which bug of a state to show and replay: the oracle's own rank (``Oracle.rank``:
    one with a witness, the most specific first); another version's oracles last."""
    return REGISTRY.rank(oracle)


def top_states(runs: list[CampaignRun], limit: int = TOP_BUGS) -> list[BuggyState]:
    """Pool states with unique bugs, ranked by how many oracles flagged them (a state
    several independent oracles agree on is the most convincing), then by run and
    discovery order."""
    found: list[BuggyState] = []
    for run in runs:
        groups: dict[int, list[int]] = {}
        for k, bug in enumerate(run.bugs):
            if bug.get("unique", True):
                groups.setdefault(int(bug["pool_index"]), []).append(k)
        for index, ks in groups.items():
            oracles = oracle_order({run.bugs[k]["oracle"] for k in ks})
            best = min(ks, key=lambda k: (_rank(run.bugs[k]["oracle"]), k))
            found.append(BuggyState(run, index, oracles, best))
    order = {id(run): n for n, run in enumerate(runs)}
    found.sort(key=lambda s: (-len(s.oracles), order[id(s.run)], s.pool_index))
    return found[:limit]


def _bug_table(runs: list[CampaignRun]) -> list[Block]:
    chosen = top_states(runs)
    if not chosen:
        return [Paragraph("No bugs were found.")]
    rows = []
    for state in chosen:
        run = state.run
        bug = run.bugs[state.representative]
        rows.append(
            [
                (f"{run.label} #" if len(runs) > 1 else "#") + str(state.pool_index),
                ", ".join(state.oracles),
                str(bug.get("id", "?")),
                "—" if bug.get("seed") is None else str(bug["seed"]),
                _describe_witness(bug.get("witness")),
                _describe_outcomes(bug.get("outcomes")),
                f"pifuzz replay {run.root / BUGS_FILE} --index "
                f"{run.bug_lines[state.representative]}",
            ]
        )
    header = [
        "pool state",
        "oracles flagging it",
        "bug shown",
        "seed",
        "witness",
        "outcomes",
        "replay",
    ]
    return [
        Paragraph(
            f"Up to {TOP_BUGS} pool states with unique bugs, most oracles agreeing first; "
            "each row shows one of the state's bugs (one with a witness when there is one)."
        ),
        Table(header, rows),
    ]


def build_report(runs: list[CampaignRun], figure_name: str = FIGURE_FILE) -> list[Block]:
    n = len(runs)
    blocks: list[Block] = [Heading("pifuzz report", 1)]
    blocks.append(Heading("Campaigns"))
    blocks.append(_campaign_table(runs))
    for run in runs:
        for note in run.notes:
            blocks.append(Paragraph(f"Note: {note}."))
    blocks.append(Heading("Bugs per oracle"))
    if n > 1:
        blocks.append(Paragraph(f"Mean ± sample standard deviation over {n} campaigns."))
    blocks.append(Table(list(COLUMNS), [row.cells() for row in oracle_rows(runs)]))
    blocks.append(
        Paragraph(
            "Seconds per state: oracle time per pool state, from "
            "summary.json (— when the campaign did not finish)."
        )
    )
    blocks.append(Heading("Unique bugs against pool size"))
    grid = common_grid_size(runs)
    caption = (
        f"Cumulative unique bugs per oracle; a bug counts once its pool state is judged "
        f"(pool size = its pool index + 1). x runs to {grid}"
        + (
            f", the smallest final pool size of the {n} campaigns; shading is ±1 std."
            if n > 1
            else "."
        )
    )
    blocks.append(Image(figure_name, "unique bugs against pool size per oracle"))
    blocks.append(Paragraph(caption))
    header, rows = ground_truth_table(runs)
    if rows:
        blocks.append(Heading("Against the perfect oracles"))
        blocks.append(Paragraph(
            "Flagged pool states confirmed by the exhaustive search of the same kind: "
            "precision is the confirmed share of what the oracle flagged (for "
            "FailureSeedBug, the share of failures that were avoidable), recall the share "
            "of the perfect oracle's states the oracle found."
        ))
        blocks.append(Table(header, rows))
        for warning in seed_precision_warnings(runs):
            blocks.append(Paragraph(f"Warning: {warning}."))
    blocks.append(Heading("Guard rejections"))
    header, rows = rejection_table(runs)
    if rows:
        blocks.append(Table(header, rows))
        header, rows = operation_rejection_table(runs)
        if rows:
            blocks.append(Paragraph("Per operation:"))
            blocks.append(Table(header, rows))
        else:
            blocks.append(Paragraph("Per operation: not recorded by these campaigns "
                                    "(written before pifuzz kept the counts per operation)."))
    else:
        blocks.append(Paragraph("No candidate was rejected (or no campaign has a summary)."))
    blocks.append(Heading("Fuzzer"))
    header, rows = fuzzer_table(runs)
    blocks.append(Table(header, rows))
    blocks.append(Heading("Settings"))
    blocks.extend(_settings_blocks(runs))
    blocks.append(Heading("Top unique bugs"))
    blocks.extend(_bug_table(runs))
    return blocks


# -- rendering -------------------------------------------------------------------------
def _md_cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def to_markdown(blocks: list[Block]) -> str:
    out: list[str] = []
    for block in blocks:
        if isinstance(block, Heading):
            out.append(f"{'#' * block.level} {block.text}\n")
        elif isinstance(block, Paragraph):
            out.append(f"{block.text}\n")
        elif isinstance(block, Image):
            out.append(f"![{block.alt}]({block.path})\n")
        elif isinstance(block, Bullets):
            out.append("".join(f"- {item}\n" for item in block.items))
        else:
            lines = [
                "| " + " | ".join(_md_cell(h) for h in block.header) + " |",
                "|" + "---|" * len(block.header),
            ]
            lines += ["| " + " | ".join(_md_cell(c) for c in row) + " |" for row in block.rows]
            out.append("\n".join(lines) + "\n")
    return "\n".join(out)


def to_html(blocks: list[Block]) -> str:
    e = html.escape
    body: list[str] = []
    for block in blocks:
        if isinstance(block, Heading):
            body.append(f"<h{block.level}>{e(block.text)}</h{block.level}>")
        elif isinstance(block, Paragraph):
            body.append(f"<p>{e(block.text)}</p>")
        elif isinstance(block, Image):
            body.append(f'<p><img src="{e(block.path)}" alt="{e(block.alt)}"></p>')
        elif isinstance(block, Bullets):
            body.append("<ul>" + "".join(f"<li>{e(i)}</li>" for i in block.items) + "</ul>")
        else:
            head = "".join(f"<th>{e(h)}</th>" for h in block.header)
            rows = "".join(
                "<tr>" + "".join(f"<td>{e(c)}</td>" for c in row) + "</tr>" for row in block.rows
            )
            body.append(f"<table><thead><tr>{head}</tr></thead><tbody>{rows}</tbody></table>")
    style = (
        "body{font-family:sans-serif;max-width:70em;margin:2em auto}"
        "table{border-collapse:collapse;margin:1em 0}"
        "td,th{border:1px solid #bbb;padding:.2em .5em;text-align:left}"
    )
    return (
        '<!DOCTYPE html>\n<html><head><meta charset="utf-8"><title>pifuzz report</title>'
        f"<style>{style}</style></head><body>\n" + "\n".join(body) + "\n</body></html>\n"
    )


def write_report(runs: list[CampaignRun], out_dir: Path, fmt: str = "md") -> Path:
    """Write the figure and the report into ``out_dir``; returns the report's path."""
    if fmt not in ("md", "html"):
        raise ValueError(f"unknown report format {fmt!r}; choose md or html")
    out_dir.mkdir(parents=True, exist_ok=True)
    plot_bugs_vs_pool(runs, out_dir / FIGURE_FILE)
    blocks = build_report(runs)
    path = out_dir / f"report.{fmt}"
    text = to_markdown(blocks) if fmt == "md" else to_html(blocks)
    path.write_text(text, encoding="utf-8")
    return path
