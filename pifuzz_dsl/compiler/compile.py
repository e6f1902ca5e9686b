"""The compiler driver: source text → diagnostics and, when clean, the IR (a JSON dict).

Phases, kept separate: parse (``language.parser``) → top-level declarations → the
adapter's schema (``binding``) → the spec's own ``state`` block checked against it →
``harder when`` → each operation (``checker``) → lint (``lints``) → settings → IR. The IR
is self-contained: the runtime needs nothing but it (``runtime.load_ir``).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from pifuzz_dsl.compiler.binding import DEFAULT_ALLOWED_PREFIXES, check_policy, lookup_schema
from pifuzz_dsl.compiler.checker import OpChecker, OpInfo
from pifuzz_dsl.compiler.lints import lint_ops
from pifuzz_dsl.compiler.monotone import Entry
from pifuzz_dsl.compiler.settings import Settings, check_settings, settings_json
from pifuzz_dsl.inputs import describe_size, read_input_file
from pifuzz_dsl.language import ast
from pifuzz_dsl.language.diagnostics import DYNAMIC_CODES, DiagnosticBag
from pifuzz_dsl.language.limits import MAX_SOURCE_BYTES
from pifuzz_dsl.language.parser import decode_source, parse_source
from pifuzz_dsl.language.suppress import (
    Suppression,
    apply_suppressions,
    find_suppressions,
    report_malformed,
)
from pifuzz_dsl.schema import (
    BoolType,
    FieldType,
    FloatType,
    IntType,
    ListType,
    RecordType,
    SetType,
    StateSchema,
    readonly_keys,
    without_marks,
)
from pifuzz_dsl.trust import for_spec_file

IR_VERSION = 2
"""2: the IR embeds its spec's source (``spec_source``), so a loader can re-prove it.
Version 1 IRs still load when their spec file is found with the recorded sha256."""
READABLE_IR_VERSIONS = (1, 2)


@dataclass
class CompileResult:
    file: str
    text: str | None
    bag: DiagnosticBag
    ir: dict[str, Any] | None = None
    spec: ast.Spec | None = None
    ops: list[OpInfo] = field(default_factory=list)
    suppressions: list[Suppression] = field(default_factory=list)
    """The spec's ``# pifuzz: allow`` comments; ``lint --dynamic`` applies them to its own
    diagnostics too."""

    @property
    def ok(self) -> bool:
        return self.ir is not None


def canonical_json(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, indent=2, ensure_ascii=False) + "\n"


def ir_hash(ir: dict[str, Any]) -> str:
    body = {k: v for k, v in ir.items() if k != "ir_hash"}
    return hashlib.sha256(canonical_json(body).encode("utf-8")).hexdigest()


def display_name(path: str | Path) -> str:
    """The file name diagnostics and source maps use: relative to the working directory
    when the file lies below it (so IR does not depend on where the checkout is)."""
    p = Path(path)
    try:
        return p.resolve().relative_to(Path.cwd().resolve()).as_posix()
    except ValueError:
        return p.as_posix()


def compile_path(path: str | Path, display: str | None = None,
                 allowed_prefixes: tuple[str, ...] = DEFAULT_ALLOWED_PREFIXES) -> CompileResult:
    """Compile the spec file ``path``. Raises ``inputs.InputFileError`` (an ``OSError``)
    when it is missing, not a regular file (a directory, a FIFO, a device) or larger than
    ``MAX_SOURCE_BYTES``; everything wrong *inside* the file is a diagnostic."""
    name = display if display is not None else display_name(path)
    data = read_input_file(path, what="spec", max_bytes=MAX_SOURCE_BYTES)
    # The trust rule (c): files beside the spec that it names may be imported (pifuzz_dsl.trust).
    return compile_bytes(data, name, for_spec_file(allowed_prefixes, path))


def compile_bytes(data: bytes, file: str,
                  allowed_prefixes: tuple[str, ...] = DEFAULT_ALLOWED_PREFIXES) -> CompileResult:
    bag = DiagnosticBag(file=file)
    if len(data) > MAX_SOURCE_BYTES:
        bag.error("RLX107", f"the spec is {describe_size(len(data))}; a spec may be at most "
                  f"{describe_size(MAX_SOURCE_BYTES)}", ast.Pos(line=1, column=1, end_line=1,
                                                                end_column=2),
                  help="split it into several specs")
        return CompileResult(file, None, bag)
    text = decode_source(data, bag)
    if text is None:
        return CompileResult(file, None, bag)
    result = compile_text(text, file, allowed_prefixes, bag=bag,
                          sha=hashlib.sha256(data).hexdigest())
    if result.ir is not None:
        # the exact bytes (a BOM included), so the embedded source hashes to spec_sha256
        result.ir["spec_source"] = data.decode("utf-8")
        result.ir["ir_hash"] = ir_hash(result.ir)
    return result


def compile_text(text: str, file: str = "<spec>",
                 allowed_prefixes: tuple[str, ...] = DEFAULT_ALLOWED_PREFIXES,
                 bag: DiagnosticBag | None = None, sha: str | None = None) -> CompileResult:
    """Compile ``text``. Positions are lines and columns of ``text`` as ``str.splitlines``
    splits it, whatever its line breaks (``language.lines``)."""
    bag = bag or DiagnosticBag(file=file)
    sha = sha or hashlib.sha256(text.encode("utf-8")).hexdigest()
    spec, bag = parse_source(text, file, bag)
    result = CompileResult(file, text, bag, spec=spec)
    if spec is None:
        return result
    try:
        _Compiler(spec, text, bag, allowed_prefixes, sha, result).run()
    except RecursionError:
        # Last resort: the parser's depth limit keeps trees shallow enough for every
        # phase, so this means a phase recursed far more than once per level.
        result.ir = None
        bag.error("RLX106", "the spec nests too deeply to be checked", spec.pos,
                  help="nest expressions, types and loops less deeply")
    suppressions, malformed = find_suppressions(spec)
    report_malformed(bag, malformed)
    apply_suppressions(bag, suppressions, not_judged=DYNAMIC_CODES)
    result.suppressions = suppressions
    return result


def _single(items: list[Any], what: str, bag: DiagnosticBag, required: bool,
            anchor: ast.Pos | None) -> Any:
    if not items:
        if required:
            bag.error("RLX105", f"missing `{what}` declaration", anchor,
                      help=f"add `{what} ...` at the top of the spec")
        return None
    for extra in items[1:]:
        first = items[0].pos.line if items[0].pos else "?"
        bag.error("RLX105", f"`{what}` is declared twice (first at line {first})", extra.pos)
    return items[0]


class _Compiler:
    def __init__(self, spec: ast.Spec, text: str, bag: DiagnosticBag,
                 allowed: tuple[str, ...], sha: str, result: CompileResult) -> None:
        self.spec, self.text, self.bag, self.allowed = spec, text, bag, allowed
        self.sha, self.result = sha, result
        self.lines = text.splitlines()

    def of(self, cls: type) -> list[Any]:
        return [i for i in self.spec.items if isinstance(i, cls)]

    def run(self) -> None:
        bag = self.bag
        start = ast.Pos(line=1, column=1, end_line=1, end_column=2)
        domain = _single(self.of(ast.DomainDecl), "domain", bag, True, start)
        env = _single(self.of(ast.EnvDecl), "env", bag, False, None)
        adapter = _single(self.of(ast.AdapterDecl), "adapter", bag, False, None)
        policy = _single(self.of(ast.PolicyDecl), "policy", bag, False, None)
        state = _single(self.of(ast.StateBlock), "state", bag, False, None)
        harder_block = _single(self.of(ast.HarderBlock), "harder when", bag, False, None)
        fuzz_blocks = self.of(ast.FuzzBlock)
        _single(fuzz_blocks, "fuzz", bag, False, None)

        lookup = lookup_schema(adapter.target if adapter else None,
                               domain.name if domain else None, self.allowed)
        schema = lookup.schema
        root_cause = None
        if lookup.error:
            bag.error("RLX208", lookup.error, adapter.pos if adapter else None,
                      help="adapters are imported only from allowed module prefixes "
                      "(--allow-adapter-module PREFIX)")
            root_cause = bag.items[-1]
        elif lookup.problem is not None:
            bag.error(lookup.problem.code, lookup.problem.message,
                      adapter.pos if adapter else None, help=lookup.problem.help)
            root_cause = bag.items[-1]
        elif schema is None:
            bag.warning("RLX209", lookup.note or "no adapter schema found",
                        adapter.pos if adapter else (domain.pos if domain else start),
                        help="the spec is checked against its own `state` block only")
        own_cause = None  # a policy that cannot be found is no follow-on of the adapter
        if policy is not None:
            policy_problem = check_policy(policy.path, self.allowed)
            if policy_problem is not None:
                bag.warning(policy_problem.code, policy_problem.message, policy.pos,
                            help=policy_problem.help)
                own_cause = bag.items[-1]
        if schema is not None and domain is not None and schema.domain != domain.name:
            bag.error("RLX210", f"domain `{domain.name}` differs from the adapter schema's "
                      f"domain `{schema.domain}`", domain.pos)

        variables = self.state_vars(state, schema)
        readonly = readonly_keys(schema.variables) if schema is not None else frozenset()
        helpers = dict(schema.helpers) if schema is not None else {}
        harder_items = harder_block.items if harder_block else []
        harder = self.harder(harder_items, variables)

        infos: list[OpInfo] = []
        names: dict[str, ast.OpDecl] = {}
        for op in self.of(ast.OpDecl):
            if op.name in names:
                bag.error("RLX205", f"operation `{op.name}` is declared twice", op.name_pos)
                continue
            names[op.name] = op
            try:
                infos.append(OpChecker(op, variables, helpers, harder, bag, self.lines,
                                       readonly=readonly).run())
            except RecursionError:  # last resort, see compile_text
                bag.error("RLX106", f"operation `{op.name}` nests too deeply to be checked",
                          op.name_pos, help="nest expressions and loops less deeply")
        lint_ops(infos, harder_items, domain.pos if domain else None, bag)
        settings = check_settings(fuzz_blocks[:1], bag)
        if root_cause is not None and schema is None:
            _drop_follow_ons(bag, root_cause, own_cause)
        self.result.ops = infos
        if bag.has_errors:
            return
        ir: dict[str, Any] = {
            "ir_version": IR_VERSION,
            "schema_version": _schema_version(variables, helpers),
            "schema_source": lookup.source or "spec",
            "spec_sha256": self.sha,
            "source": {"file": self.result.file},
            "domain": domain.name,
            "env_id": env.env_id if env else None,
            "adapter": {
                "target": adapter.target if adapter else None,
                "kwargs": {k.name: k.value.value for k in adapter.kwargs} if adapter else {},
            },
            "policy": policy.path if policy else None,
            "variables": {k: v.model_dump() for k, v in variables.items()},
            "helpers": sorted(helpers),
            "harder": [
                {"direction": h.direction, "ref": h.ref.text(),
                 "baseline": h.baseline.value if h.baseline else None,
                 "src": f"{self.result.file}:{h.pos.line}:{h.pos.column}" if h.pos else None}
                for h in harder_items
            ],
            "settings": settings_json(settings),
            "operators": [i.ir for i in infos],
            "spec_source": self.text,
        }
        ir["ir_hash"] = ir_hash(ir)
        self.result.ir = ir

    # ---- state ------------------------------------------------------------------------
    def state_vars(self, state: ast.StateBlock | None, schema: StateSchema | None
                   ) -> dict[str, FieldType]:
        if state is None:
            if schema is None:
                self.bag.error("RLX105", "no `state` block and no adapter schema: nothing "
                               "declares the state", None)
                return {}
            return {name: without_marks(t) for name, t in schema.variables.items()}
        out: dict[str, FieldType] = {}
        for v in state.variables:
            if v.name in out:
                self.bag.error("RLX205", f"state variable `{v.name}` is declared twice", v.pos)
                continue
            t = self.type_of(v.type)
            if t is None:
                continue
            if schema is not None:
                if v.name not in schema.variables:
                    near = _near(v.name, list(schema.variables))
                    self.bag.error("RLX206", f"the adapter's schema has no variable `{v.name}`",
                                   v.pos, help=f"did you mean `{near}`?" if near else
                                   f"it declares: {', '.join(schema.variables)}")
                    continue
                if not self.compare(v.type, t, schema.variables[v.name], v.name):
                    continue
            out[v.name] = t
        return out

    def type_of(self, n: Any) -> FieldType | None:
        bag = self.bag
        if isinstance(n, ast.IntTypeNode):
            if n.lo.is_float or n.hi.is_float:
                bag.error("RLX203", "an int range needs int bounds", n.pos,
                          help="write `float in lo..hi` for a real-valued variable")
                return None
            if n.lo.value > n.hi.value:
                bag.error("RLX303", f"empty range {n.lo.value}..{n.hi.value}", n.pos)
                return None
            return IntType(lo=int(n.lo.value), hi=int(n.hi.value))
        if isinstance(n, ast.FloatTypeNode):
            if n.lo.value > n.hi.value:
                bag.error("RLX303", f"empty range {n.lo.value}..{n.hi.value}", n.pos)
                return None
            return FloatType(lo=float(n.lo.value), hi=float(n.hi.value))
        if isinstance(n, ast.BoolTypeNode):
            return BoolType()
        if isinstance(n, ast.RecordTypeNode):
            fields: dict[str, FieldType] = {}
            for f in n.fields:
                if f.name in fields:
                    bag.error("RLX205", f"field `{f.name}` is declared twice", f.pos)
                    continue
                t = self.type_of(f.type)
                if t is not None:
                    fields[f.name] = t
            return RecordType(fields=fields)
        if isinstance(n, ast.ListTypeNode):
            el = self.type_of(n.element)
            if n.length < 1:
                bag.error("RLX303", "a list needs at least one element", n.pos)
                return None
            return ListType(element=el, length=n.length) if el is not None else None
        if isinstance(n, ast.SetTypeNode):
            el = self.type_of(n.element)
            return SetType(element=el, max_size=n.max_size) if el is not None else None
        return None

    def compare(self, node: Any, mine: FieldType, theirs: FieldType, path: str) -> bool:
        """Is the spec's type ``mine`` a restatement of the adapter's ``theirs``?"""
        bag = self.bag
        if mine.kind != theirs.kind:
            bag.error("RLX207", f"`{path}` is {theirs.kind} in the adapter's schema, "
                      f"{mine.kind} here", node.pos)
            return False
        if isinstance(mine, (IntType, FloatType)):
            if mine.lo < theirs.lo or mine.hi > theirs.hi:
                bag.error("RLX301", f"`{path}` bounds {mine.lo:g}..{mine.hi:g} exceed the "
                          f"adapter's {theirs.lo:g}..{theirs.hi:g}", node.pos,
                          help="a spec may narrow a variable's bounds, never widen them")
                return False
            return True
        if isinstance(mine, RecordType):
            ok = True
            for f in node.fields:
                if f.name not in mine.fields:
                    continue
                if f.name not in theirs.fields:
                    bag.error("RLX206", f"the adapter's schema has no field `{path}.{f.name}`",
                              f.pos, help=f"its fields are: {', '.join(theirs.fields)}")
                    ok = False
                    continue
                ok = self.compare(f.type, mine.fields[f.name], theirs.fields[f.name],
                                  f"{path}.{f.name}") and ok
            return ok
        if isinstance(mine, ListType):
            if mine.length != theirs.length:
                bag.error("RLX207", f"`{path}` has {theirs.length} elements in the adapter's "
                          f"schema, {mine.length} here", node.pos)
                return False
            return self.compare(node.element, mine.element, theirs.element, f"{path}[*]")
        if isinstance(mine, SetType):
            if mine.max_size > theirs.max_size:
                bag.error("RLX301", f"`{path}` may hold at most {theirs.max_size} elements in "
                          f"the adapter's schema, {mine.max_size} here", node.pos)
                return False
            return self.compare(node.element, mine.element, theirs.element, f"{path}[*]")
        return True

    # ---- harder when --------------------------------------------------------------------
    def harder(self, items: list[ast.HarderItem], variables: dict[str, FieldType]
               ) -> dict[str, list[Entry]]:
        out: dict[str, list[Entry]] = {}
        seen: dict[str, ast.HarderItem] = {}
        for h in items:
            t: Any = variables.get(h.ref.root)
            if t is None:
                near = _near(h.ref.root, list(variables))
                self.bag.error("RLX201", f"unknown state variable `{h.ref.root}`", h.ref.pos,
                               help=f"did you mean `{near}`?" if near else None)
                continue
            bad = False
            for step in h.ref.steps:
                if step == "*":
                    if not isinstance(t, (ListType, SetType)):
                        self.bag.error("RLX405", f"`[*]` needs a collection; `{h.ref.text()}` "
                                       f"steps into {t.kind}", h.ref.pos)
                        bad = True
                        break
                    t = t.element
                elif isinstance(t, RecordType) and step in t.fields:
                    t = t.fields[step]
                else:
                    hint = ("use `[*]` to reach the elements of a collection"
                            if isinstance(t, (ListType, SetType)) else None)
                    self.bag.error("RLX202", f"no field `{step}` in `{h.ref.text()}`",
                                   h.ref.pos, help=hint)
                    bad = True
                    break
            if bad:
                continue
            key = h.ref.text()
            if h.direction in ("more", "fewer"):
                if not isinstance(t, SetType):
                    self.bag.error("RLX405", f"`{h.direction}` needs a set (its size can "
                                   f"change); `{key}` is {t.kind}", h.pos)
                    continue
            elif not isinstance(t, (IntType, FloatType)):
                self.bag.error("RLX405", f"`{h.direction}` needs a number; `{key}` is {t.kind}",
                               h.pos, help="for a collection, write e.g. `higher "
                               f"{key}[*].FIELD`" if t.kind in ("list", "set") else None)
                continue
            opposite = {"more": "fewer", "fewer": "more", "higher": "lower", "lower": "higher"}
            prev = seen.get(key)
            if prev is not None and opposite.get(prev.direction) == h.direction:
                where = prev.pos.line if prev.pos else "?"
                self.bag.error("RLX406", f"`{h.direction} {key}` contradicts "
                               f"`{prev.direction} {key}` (line {where})", h.pos)
                continue
            seen.setdefault(key, h)
            out.setdefault(key, []).append(
                Entry(h.direction, float(h.baseline.value) if h.baseline else None))
        return out


FOLLOW_ON_KEPT = ("RLX1", "RLX6")
"""Code prefixes that an adapter which cannot be loaded does not cause (syntax, limits,
settings): kept beside its root cause; everything else it may have caused is dropped."""


def _drop_follow_ons(bag: DiagnosticBag, root: Any, other: Any = None) -> None:
    """The adapter could not be loaded and no schema stands in for it: every name, type,
    bound and direction check ran against nothing, so their diagnostics (unknown
    variables, unknown helpers, a missing `state` block, ...) only repeat the root cause.
    Keep the root cause once, with a count of what was dropped."""
    kept = [d for d in bag.items if d is root or d is other or (
        d.code.startswith(FOLLOW_ON_KEPT) and "no adapter schema" not in d.message)]
    dropped = len(bag.items) - len(kept)
    if dropped:
        note = (f"{dropped} follow-on diagnostic{'s' if dropped != 1 else ''} not shown; "
                "they go away once the adapter loads")
        fixed = replace(root, help=f"{root.help}; {note}" if root.help else note)
        kept = [fixed if d is root else d for d in kept]
    bag.items[:] = kept


def _schema_version(variables: dict[str, FieldType], helpers: dict[str, Any]) -> str:
    blob = canonical_json({"variables": {k: v.model_dump() for k, v in variables.items()},
                           "helpers": {k: v.model_dump() for k, v in sorted(helpers.items())}})
    return "sha256:" + hashlib.sha256(blob.encode("utf-8")).hexdigest()[:16]


def _near(name: str, options: list[str]) -> str | None:
    import difflib

    m = difflib.get_close_matches(name, options, n=1, cutoff=0.6)
    return m[0] if m else None


__all__ = ["IR_VERSION", "CompileResult", "Settings", "canonical_json", "compile_bytes",
           "compile_path", "compile_text", "ir_hash"]
