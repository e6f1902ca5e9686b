"""What ``pifuzz regress`` shows and writes: the terminal tables, the JSON file, JUnit XML.

The three are views of one ``RegressReport`` (``pifuzz_dsl.engine.regress``), so they
cannot disagree: the JSON is the model itself, the JUnit file has one test case per
judged bug (a failure when it still fails) and one per regressed pool state (always a
failure), which is what CI systems list and count; clean pool states are not test cases
(hundreds of passing cases would bury the few that matter) but are counted in the
suite's properties.
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from pathlib import Path

from rich.table import Table

from pifuzz_dsl.engine.regress import BugVerdict, RegressReport, StateVerdict

P_PHI_ORACLES = ("mmbug", "mmbugsound", "mmseedbug2bug", "perfectbug")


def _atomic_write(path: Path, data: bytes) -> None:
    """Write through a temporary file and a rename: a CI job that reads the file never
    sees half of it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def write_json(report: RegressReport, path: Path) -> None:
    _atomic_write(path, (report.model_dump_json(indent=2) + "\n").encode("utf-8"))


# -- JUnit XML ---------------------------------------------------------------------------------
def _bug_case_name(bv: BugVerdict) -> str:
    parts = [bv.id, f"pool state {bv.pool_index}"]
    if bv.seed is not None:
        parts.append(f"seed {bv.seed}")
    return " · ".join(parts)


def _bug_details(bv: BugVerdict) -> str:
    lines = [f"oracle {bv.oracle}, record line {bv.line + 1} of bugs.jsonl", bv.reason]
    if bv.run is not None:
        lines.append(f"bug state: {bv.run.outcome} after {bv.run.steps} steps, actions "
                     f"{bv.run.actions}")
    if bv.witness_run is not None:
        lines.append(f"witness: {bv.witness_run.outcome} after {bv.witness_run.steps} steps")
    if bv.phi is not None:
        p = bv.phi
        lines.append(f"P_φ on the {p.n} {p.seeds}: {p.p_phi_before:.3f} before, "
                     f"{p.p_phi_after:.3f} after")
        if p.witness_p_phi_before is not None:
            lines.append(f"witness P_φ: {p.witness_p_phi_before:.3f} before, "
                         f"{p.witness_p_phi_after:.3f} after")
    if bv.avoidable is not None:
        lines.append("avoidable (exhaustive search)" if bv.avoidable
                     else "unavoidable (exhaustive search: no action sequence wins)")
    return "\n".join(lines)


def _state_details(sv: StateVerdict) -> str:
    if sv.run is None:
        return sv.error or ""
    lines = [f"the campaign's policy won pool state {sv.pool_index} under seed {sv.seed}; "
             f"the policy under test: {sv.run.outcome} after {sv.run.steps} steps, actions "
             f"{sv.run.actions}"]
    if sv.avoidable is True:
        lines.append("avoidable (exhaustive search)"
                     + (f": winning actions {sv.winning_actions}" if sv.winning_actions else ""))
    elif sv.avoidable is False:
        lines.append("exhaustive search finds no winning action sequence")
    return "\n".join(lines)


def junit_tree(report: RegressReport) -> ET.ElementTree:
    """One test case per judged bug and per regressed (or unjudgeable) pool state."""
    regressed = [s for s in report.states if s.status != "clean"]
    root = ET.Element("testsuites", {
        "name": "pifuzz regress",
        "tests": str(len(report.bugs) + len(regressed)),
        "failures": str(report.still_failing + report.new_failures),
        "errors": str(report.errors),
        "time": f"{report.seconds:.3f}",
    })
    bug_suite = ET.SubElement(root, "testsuite", {
        "name": "pifuzz regress: recorded bugs",
        "tests": str(len(report.bugs)),
        "failures": str(report.still_failing),
        "errors": str(sum(b.status == "error" for b in report.bugs)),
        "skipped": "0",
        "time": f"{report.seconds:.3f}",
    })
    props = ET.SubElement(bug_suite, "properties")
    for name, value in (("campaign", report.campaign), ("policy", report.policy.source),
                        ("policy.sha256", report.policy.sha256 or ""),
                        ("campaign_policy.sha256", report.campaign_policy.sha256 or ""),
                        ("fixed", str(report.fixed))):
        ET.SubElement(props, "property", {"name": name, "value": value})
    for bv in report.bugs:
        case = ET.SubElement(bug_suite, "testcase", {
            "classname": f"pifuzz.regress.{bv.oracle}", "name": _bug_case_name(bv),
            "time": "0"})
        if bv.status == "still_failing":
            failure = ET.SubElement(case, "failure", {"type": "still_failing",
                                                      "message": bv.reason})
            failure.text = _bug_details(bv)
        elif bv.status == "error":
            error = ET.SubElement(case, "error", {"type": "error", "message": bv.reason})
            error.text = bv.reason
        else:
            out = ET.SubElement(case, "system-out")
            out.text = _bug_details(bv)
    state_suite = ET.SubElement(root, "testsuite", {
        "name": "pifuzz regress: pool states the campaign's policy won",
        "tests": str(len(regressed)),
        "failures": str(report.new_failures),
        "errors": str(sum(s.status == "error" for s in report.states)),
        "skipped": "0",
        "time": "0",
    })
    props = ET.SubElement(state_suite, "properties")
    ET.SubElement(props, "property", {"name": "clean_states", "value": str(report.clean_states)})
    ET.SubElement(props, "property", {"name": "states_judged",
                                      "value": str(report.states_judged)})
    for sv in regressed:
        case = ET.SubElement(state_suite, "testcase", {
            "classname": "pifuzz.regress.pool",
            "name": f"pool state {sv.pool_index} · seed {sv.seed}", "time": "0"})
        if sv.status == "new_failure":
            failure = ET.SubElement(case, "failure", {
                "type": "new_failure",
                "message": f"new failure: {sv.run.outcome if sv.run else '?'} where the "
                           "campaign's policy won"})
            failure.text = _state_details(sv)
        else:
            error = ET.SubElement(case, "error", {"type": "error",
                                                  "message": sv.error or "error"})
            error.text = sv.error or ""
    ET.indent(root)
    return ET.ElementTree(root)


def write_junit(report: RegressReport, path: Path) -> None:
    tree = junit_tree(report)
    data = ET.tostring(tree.getroot(), encoding="utf-8", xml_declaration=True) + b"\n"
    _atomic_write(path, data)


# -- the terminal -----------------------------------------------------------------------------
def _mean(values: list[float]) -> float:
    return sum(values) / len(values)


def bug_table(report: RegressReport) -> Table:
    title = (f"Recorded bugs, re-judged with {report.policy.source}"
             + (" (the campaign's own policy)" if report.own_policy else ""))
    table = Table(title=title, title_justify="left",
                  caption="P_φ: mean over the oracle's bugs, on each record's own seeds",
                  caption_justify="left")
    for n, name in enumerate(["oracle", "bugs", "fixed", "still failing", "unavoidable",
                              "P_φ before→after"]):
        table.add_column(name, justify="left" if n == 0 else "right", no_wrap=n in (0, 5))
    errors = any(row.errors for row in report.oracles.values())
    if errors:
        table.add_column("errors", justify="right")
    for oracle, row in report.oracles.items():
        phis = [b.phi for b in report.bugs if b.oracle == oracle and b.phi is not None]
        phi = (f"{_mean([p.p_phi_before for p in phis]):.3f} → "
               f"{_mean([p.p_phi_after for p in phis]):.3f}") if phis else "–"
        searched = any(b.avoidable is not None for b in report.bugs if b.oracle == oracle)
        cells = [oracle, str(row.bugs), str(row.fixed), str(row.still_failing),
                 str(row.unavoidable) if searched else "–", phi]
        if errors:
            cells.append(str(row.errors))
        table.add_row(*cells)
    table.add_section()
    total = [
        "all", str(report.bugs_judged), str(report.fixed), str(report.still_failing),
        str(sum(r.unavoidable for r in report.oracles.values())), "",
    ]
    if errors:
        total.append(str(sum(r.errors for r in report.oracles.values())))
    table.add_row(*total)
    return table


def state_table(report: RegressReport) -> Table:
    table = Table(title="Pool states the campaign's policy won under their seeds",
                  title_justify="left")
    for n, name in enumerate(["pool states", "won before", "still won (clean)",
                              "new failures", "avoidable"]):
        table.add_column(name, justify="left" if n == 0 else "right")
    searched = [s for s in report.states if s.status == "new_failure"]
    avoidable = (str(sum(s.avoidable is True for s in searched))
                 if any(s.avoidable is not None for s in searched) else "–")
    table.add_row(str(report.pool_states), str(report.states_judged),
                  str(report.clean_states), str(report.new_failures), avoidable)
    return table


def failure_lines(report: RegressReport, limit: int = 10) -> list[str]:
    """The regressions and the still-failing bugs, one line each (at most ``limit`` of
    each; the JSON and JUnit files hold them all)."""
    lines: list[str] = []
    regressed = [s for s in report.states if s.status == "new_failure"]
    for sv in regressed[:limit]:
        assert sv.run is not None
        extra = {True: ", avoidable", False: ", search finds no win", None: ""}[sv.avoidable]
        lines.append(f"new failure: pool state {sv.pool_index} (seed {sv.seed}) ends "
                     f"{sv.run.outcome} after {sv.run.steps} steps{extra}")
    if len(regressed) > limit:
        lines.append(f"… and {len(regressed) - limit} more new failures")
    failing = [b for b in report.bugs if b.status != "fixed"]
    for bv in failing[:limit]:
        word = "still failing" if bv.status == "still_failing" else "error"
        lines.append(f"{word}: {bv.id} ({bv.oracle}, pool state {bv.pool_index}): {bv.reason}")
    if len(failing) > limit:
        lines.append(f"… and {len(failing) - limit} more bugs not fixed")
    return lines


def verdict_line(report: RegressReport) -> str:
    per_state = (f", {report.seconds_per_pool_state * 1000:.1f} ms per pool state"
                 if report.seconds_per_pool_state is not None else "")
    head = (f"{report.fixed} fixed, {report.still_failing} still failing, "
            f"{report.new_failures} new failures, {report.clean_states} clean states"
            + (f", {report.errors} errors" if report.errors else ""))
    return f"{head} ({report.rollouts:,} runs in {report.seconds:.1f} s{per_state})"
