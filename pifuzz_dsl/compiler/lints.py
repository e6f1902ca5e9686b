"""Lint rules that read what the checker learned about each operation.

These are warnings: the spec compiles, but something is likely wrong with it as a test
design (an unguarded unrelax, a guard that checks only part of what changes, a step too
large, one direction only, something declared and never used).
"""

from __future__ import annotations

from pifuzz_dsl.compiler.checker import OpInfo, affects
from pifuzz_dsl.language import ast
from pifuzz_dsl.language.diagnostics import DiagnosticBag


def lint_ops(infos: list[OpInfo], harder: list[ast.HarderItem], domain_pos: ast.Pos | None,
             bag: DiagnosticBag) -> None:
    for info in infos:
        op = info.decl
        if op.unchecked:
            bag.warning("RLX404", f"`{op.name}` is `unchecked`: its effects are not proven to "
                        f"make the state {'easier' if op.direction == 'relax' else 'harder'}",
                        op.name_pos, help="remove `unchecked` once the effects are in a "
                        "provable form")
        if op.direction == "unrelax" and not info.requires:
            bag.warning("RLX501", f"unrelax `{op.name}` has no `require` guard: nothing keeps "
                        "it from creating an unavoidable failure", op.name_pos,
                        help="add a guard, e.g. a safe distance to the agent")
        elif op.direction == "unrelax" and not any(_safety_guard(info, reads, always)
                                                   for _, reads, always in info.guard_reads):
            bag.warning("RLX501", f"unrelax `{op.name}` has no guard on what it changes: its "
                        "`require`s read nothing the operation changes or uses, or cannot "
                        "fail, so they keep nothing unavoidable out", op.name_pos,
                        help="guard the changed values, e.g. a safe distance from the agent "
                        "to what is added or moved")
        _partial_guards(info, bag)
        _unused(info, bag)
    dirs = {i.decl.direction for i in infos}
    if infos and len(dirs) == 1:
        have = dirs.pop()
        missing = "unrelax" if have == "relax" else "relax"
        oracle = "MMSeedBugBasic" if missing == "unrelax" else "MMSeedBugExt"
        bag.warning("RLX504", f"the spec has only `{have}` operations; {oracle} needs a "
                    f"`{missing}` one", infos[0].decl.name_pos or domain_pos,
                    help=f"add an `{missing}` operation")
    changed = {e.key for i in infos for e in i.effects}
    for h in harder:
        key = h.ref.text()
        if key not in changed:
            bag.warning("RLX703", f"no operation changes `{key}`", h.pos,
                        help="remove the entry, or add an operation that changes it")


def _safety_guard(info: OpInfo, reads: frozenset[str], always: bool) -> bool:
    """A guard that can keep an unrelax's failures avoidable: it can fail, and it reads a
    value the operation changes, or one the effects compute the change from (a parameter,
    the agent's position)."""
    if always:
        return False
    used = {r for e in info.effects for r in e.reads}
    written = {e.key for e in info.effects}
    return any(r in used or any(affects(w, r) for w in written) for r in reads)


def _partial_guards(info: OpInfo, bag: DiagnosticBag) -> None:
    reported: set[tuple[int, str]] = set()
    for eff in info.effects:
        if not eff.in_loop:
            continue
        facts = [f for f in info.facts if f.key == eff.key]
        if not facts:
            continue
        full = [f for f in facts if not f.partial or
                (eff.filter_dump is not None and f.filter_dump == eff.filter_dump)]
        if full:
            continue
        f = facts[0]
        tag = (f.pos.line if f.pos else 0, eff.key)
        if tag in reported:
            continue
        reported.add(tag)
        where = "every element" if eff.filter_dump is None else "the elements of its filter"
        line = eff.pos.line if eff.pos else "?"
        bag.warning("RLX502", f"this guard checks `{eff.key}` only for some elements, but the "
                    f"effect at line {line} changes {where}", f.pos,
                    help="quantify the guard over the same elements the effect changes, "
                    "e.g. `require all t in ...: ...` with the effect's filter or none")


def _unused(info: OpInfo, bag: DiagnosticBag) -> None:
    for sym in info.symbols:
        if sym.used or sym.name.startswith("_"):
            continue
        if sym.kind == "param":
            bag.warning("RLX701", f"parameter `{sym.name}` is never used", sym.pos,
                        help="use it in an effect or guard, or remove it")
        elif sym.kind in ("pick", "bind", "index", "loop"):
            bag.warning("RLX702", f"`{sym.name}` is bound but never used", sym.pos,
                        help=f"remove it, or name it `_{sym.name}`")
