"""Find the adapter's declared ``StateSchema`` for a spec's `adapter` binding, and say, once
and at the right line, why a named adapter or policy cannot be loaded.

A spec names its adapter as ``"module.path:ClassName"`` or ``"file.py:ClassName"``.
Looking the schema up imports code, so every import here goes through the trust rule
(`pifuzz_dsl.trust`, docs/security.md): pifuzz's own ``envs.`` modules, module prefixes
the user allows, and code beside the spec that it names by a relative path; a binding the
rule refuses is an RLX208 error, and nothing from the spec is ever evaluated. To keep
compilation light, a binding to one of pifuzz's own ``<pkg>.adapter`` modules with a
sibling ``<pkg>.schema`` reads that module's ``SCHEMA`` and checks the class by reading
the adapter's source (Python's parser, nothing run); any other binding imports the
adapter module and checks the class itself: it must be one the loader builds adapters
from (`pifuzz_dsl.engine.loading.adapter_class_problem`). A binding may also name a
``StateSchema`` object itself (a schema-only binding: lint, never fuzz).

An adapter that cannot be loaded -- no such file or module, a module that raises while
importing, no such class, a class that is not an adapter -- is one RLX215 error whose help
says what was searched, what the module does define and the closest name; the compiler
then drops the follow-on diagnostics a missing schema causes. A policy the spec names is
checked without running anything (RLX216, a warning, since ``--policy`` replaces it): its
model file or its code file must exist (looked for where `policy_file_candidates` and
the trust rule say) and the code must define the name. When no adapter is bound and
``envs.<domain>.schema`` does not exist either, the spec is checked against its own
``state`` block (warning RLX209).
"""

from __future__ import annotations

import ast
import difflib
import importlib.machinery
import os
import re
import sys
import traceback
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from pifuzz_dsl import trust
from pifuzz_dsl.schema import StateSchema

DEFAULT_ALLOWED_PREFIXES: tuple[str, ...] = ("envs.",)
_MODULE_RE = re.compile(r"^[A-Za-z_][\w.]*$")
_CLASS_RE = re.compile(r"^[A-Za-z_]\w*$")
MISSING_ADAPTER = "RLX215"
MISSING_POLICY = "RLX216"
_MAX_LISTED = 8
"""At most this many names are listed in a hint (the closest first)."""


@dataclass(frozen=True)
class BindingProblem:
    """Why a named adapter or policy cannot be loaded: one located diagnostic."""

    code: str
    message: str
    help: str | None = None


@dataclass(frozen=True)
class SchemaLookup:
    schema: StateSchema | None
    source: str | None
    """Where the schema came from, e.g. ``envs.highway.schema:SCHEMA``."""
    error: str | None = None
    """Why the binding itself is unacceptable (an RLX208 error), if it is."""
    note: str | None = None
    """Why no schema was found (RLX209 warning), if none was."""
    problem: BindingProblem | None = None
    """Why the bound adapter cannot be loaded (RLX215), if it cannot; ``schema`` may
    still come from ``envs.<domain>.schema``."""


def split_target(target: str) -> tuple[str, str] | None:
    """``(module, ClassName)`` of a dotted ``module:ClassName`` binding, else None."""
    if target.count(":") != 1:
        return None
    module, cls = target.split(":")
    if not _MODULE_RE.match(module) or not _CLASS_RE.match(cls) or ".." in module:
        return None
    return module, cls


def _schema_module(module: str, gate: trust.Trust) -> StateSchema | None:
    """``module.SCHEMA``, if the module is pifuzz's own or under a prefix the user allows
    (a schema module is found by convention, not named: no spec-local file, no record
    hash) and it imports."""
    plain = replace(gate, origin="spec", spec_root=None, spec_file=None)
    try:
        mod, _ = trust.import_code(f"{module}:SCHEMA", "adapter", plain)
    except trust.TrustError:
        return None
    except Exception:  # the module's own import failed: no schema from it
        return None
    schema = getattr(mod, "SCHEMA", None)
    return schema if isinstance(schema, StateSchema) else None


def _sibling_schema(target: str) -> str | None:
    """``pkg.schema`` for a module binding ``pkg.adapter:Class``: where a schema kept apart
    from its adapter lives (a file binding's schema is its class attribute: rule (c)
    imports only the files a spec names)."""
    module_part = target.rsplit(":", 1)[0]
    if module_part.endswith(".adapter") and _MODULE_RE.match(module_part):
        return module_part[: -len(".adapter")] + ".schema"
    return None


def lookup_schema(
    target: str | None,
    domain: str | None,
    allowed_prefixes: tuple[str, ...] = DEFAULT_ALLOWED_PREFIXES,
) -> SchemaLookup:
    """Resolve the schema for ``target`` (``module:Class`` or ``file.py:Class``) or,
    failing that, ``domain``. ``allowed_prefixes`` may carry the spec's folder and the
    origin of the binding (`trust.TrustedPrefixes`)."""
    gate = trust.trust_of(allowed_prefixes)
    tried: list[str] = []
    problem: BindingProblem | None = None
    if target is not None:
        try:
            resolved = trust.resolve(target, "adapter", gate)
        except trust.TrustError as err:
            problem = missing_code(target, "adapter", gate)
            if problem is None:
                return SchemaLookup(None, None, error=err.reason)
        else:
            found, problem = _adapter_schema(target, resolved, gate, tried)
            if found is not None:
                return found
    if domain is not None and _MODULE_RE.match(domain) and ".." not in domain:
        fallback = f"envs.{domain}.schema"
        schema = _schema_module(fallback, gate)
        if schema is not None:
            return SchemaLookup(schema, f"{fallback}:SCHEMA", problem=problem)
        tried.append(fallback)
    return SchemaLookup(None, None, problem=problem, note="no adapter schema found (tried "
                        + (", ".join(tried) if tried else "nothing") + ")")


def _adapter_schema(target: str, resolved: trust.Resolved, gate: trust.Trust,
                    tried: list[str]) -> tuple[SchemaLookup | None, BindingProblem | None]:
    """The schema of a binding the trust rule allows, or why its adapter cannot load."""
    sibling = _sibling_schema(target)
    sibling_schema = _schema_module(sibling, gate) if sibling is not None else None
    if sibling_schema is not None and resolved.rule == "builtin":
        problem = _static_class_problem(target, resolved)
        return SchemaLookup(sibling_schema, f"{sibling}:SCHEMA", problem=problem), problem
    try:
        module = trust.import_resolved(resolved)
    except trust.TrustError as err:  # code it imports from beside the spec was refused
        return SchemaLookup(None, None, error=err.reason), None
    except Exception as exc:
        problem = import_failure(target, "adapter", resolved, exc, gate)
        if sibling_schema is not None:
            return SchemaLookup(sibling_schema, f"{sibling}:SCHEMA", problem=problem), problem
        return None, problem
    obj = getattr(module, resolved.attr, None)
    if isinstance(obj, StateSchema):  # a binding may name the schema itself
        return SchemaLookup(obj, target), None
    problem = class_problem(target, module, resolved.attr, obj)
    schema = getattr(obj, "schema", None) if problem is None else None
    if isinstance(schema, StateSchema):
        return SchemaLookup(schema, f"{target}.schema"), None
    if sibling_schema is not None:
        return SchemaLookup(sibling_schema, f"{sibling}:SCHEMA", problem=problem), problem
    if sibling is not None:
        tried.append(sibling)
    tried.append(f"{target}.schema")
    return None, problem


# -- explaining what cannot be loaded ----------------------------------------------------


def _closest(name: str, options: list[str]) -> list[str]:
    """``options`` with the ones closest to ``name`` first (at most `_MAX_LISTED`)."""
    near = difflib.get_close_matches(name, options, n=3, cutoff=0.6)
    rest = [o for o in sorted(options) if o not in near]
    return (near + rest)[:_MAX_LISTED]


def _suggest(name: str, options: list[str], what: str, list_near: bool = True) -> str:
    """``did you mean X? (WHAT: a, b, c)``, or just the list, or that there is none;
    ``list_near=False``: only ``did you mean X?`` when there is a close match."""
    if not options:
        return f"it has no {what}"
    near = difflib.get_close_matches(name, options, n=1, cutoff=0.6)
    if near and not list_near:
        return f"did you mean `{near[0]}`?"
    listed = ", ".join(_closest(name, options)) + (", …" if len(options) > _MAX_LISTED else "")
    return (f"did you mean `{near[0]}`? " if near else "") + f"({what}: {listed})"


def module_bindings(source: bytes) -> tuple[set[str], set[str]] | None:
    """(classes, every name) a module's source binds at its top level, read with Python's
    parser (nothing runs); None when it does not parse, or when any name could be bound
    (a star import, a module ``__getattr__``)."""
    try:
        tree = ast.parse(source)
    except (SyntaxError, ValueError, RecursionError):
        return None
    classes: set[str] = set()
    names: set[str] = set()

    def visit(body: list[ast.stmt]) -> bool:
        for node in body:
            if isinstance(node, ast.ClassDef):
                classes.add(node.name)
                names.add(node.name)
            elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                if node.name == "__getattr__":
                    return False
                names.add(node.name)
            elif isinstance(node, (ast.Import, ast.ImportFrom)):
                for alias in node.names:
                    if alias.name == "*":
                        return False
                    names.add((alias.asname or alias.name).split(".")[0])
            elif isinstance(node, (ast.Assign, ast.AnnAssign, ast.AugAssign)):
                targets = node.targets if isinstance(node, ast.Assign) else [node.target]
                for t in targets:
                    names.update(n.id for n in ast.walk(t) if isinstance(n, ast.Name))
            elif isinstance(node, (ast.If, ast.Try, ast.With)):
                blocks = [node.body, getattr(node, "orelse", []), getattr(node, "finalbody", [])]
                blocks += [h.body for h in getattr(node, "handlers", [])]
                if not all(visit(b) for b in blocks):
                    return False
        return True

    return (classes, names) if visit(tree.body) else None


def _source_of(resolved: trust.Resolved) -> bytes | None:
    """The bytes of a resolved target's module, read but never run."""
    if resolved.data is not None:
        return resolved.data
    path = trust.module_source_file(resolved.module)
    if path is None:
        return None
    try:
        return Path(path).read_bytes()
    except OSError:
        return None


def _static_class_problem(target: str, resolved: trust.Resolved) -> BindingProblem | None:
    """For one of pifuzz's own adapters whose schema is read apart: does the module's
    source define the class at all? (Read, not imported: compiling stays light.)"""
    source = _source_of(resolved)
    if source is None:
        module = target.rsplit(":", 1)[0]
        return _not_found_problem(target, "adapter", module, None, None, beside=False)
    bound = module_bindings(source)
    if bound is None or resolved.attr in bound[1]:
        return None
    module = target.rsplit(":", 1)[0]
    return BindingProblem(MISSING_ADAPTER, f"adapter {target!r}: module {module} defines no "
                          f"`{resolved.attr}`",
                          # read, not run: any class may be listed, so the closest alone
                          _suggest(resolved.attr, sorted(bound[0]), "classes it defines",
                                   list_near=False))


def class_problem(target: str, module: Any, attr: str, obj: Any) -> BindingProblem | None:
    """Why ``obj`` (``attr`` of the imported adapter module) is no adapter class the
    loader accepts, naming the module's adapter classes; None when it is one."""
    from pifuzz_dsl.engine.loading import adapter_class_problem

    if obj is not None and adapter_class_problem(obj) is None:
        return None
    adapters = {n: v for n, v in vars(module).items() if isinstance(v, type)
                and not n.startswith("_") and adapter_class_problem(v) is None}
    # the module's own classes (not the EnvAdapter it imports), unless it has none
    own = [n for n, v in adapters.items() if v.__module__ == module.__name__] or list(adapters)
    where = target.rsplit(":", 1)[0]
    if obj is None:
        return BindingProblem(MISSING_ADAPTER, f"adapter {target!r}: module {where} defines no "
                              f"`{attr}`", _suggest(attr, own, "adapter classes in it"))
    reason = adapter_class_problem(obj)
    if isinstance(obj, type) and reason and not reason.startswith("an adapter is"):
        return BindingProblem(MISSING_ADAPTER, f"adapter {target!r}: {reason}",
                              "declare it as a class attribute (docs/adapters.md)")
    kind = "a class" if isinstance(obj, type) else f"a {type(obj).__name__}"
    return BindingProblem(
        MISSING_ADAPTER, f"adapter {target!r}: `{attr}` is {kind}, not an adapter class "
        "(a subclass of EnvAdapter or NarrowAdapter: docs/adapters.md)",
        _suggest(attr, own, "adapter classes in the module") if own else
        f"the module defines no adapter class; {adapter_class_problem(obj)}")


def import_failure(target: str, role: str, resolved: trust.Resolved, exc: BaseException,
                   gate: trust.Trust) -> BindingProblem:
    """The module a target names raised while importing: a missing module is reported as
    such (with what was searched); anything else with the file and line it came from."""
    code = MISSING_ADAPTER if role == "adapter" else MISSING_POLICY
    module = target.rsplit(":", 1)[0]
    missing = getattr(exc, "name", None) if isinstance(exc, ModuleNotFoundError) else None
    if missing is not None and resolved.rule in ("builtin", "allowed") and (
            module == missing or module.startswith(missing + ".")):
        return _not_found_problem(target, role, module, None, gate, beside=False)
    where = _user_frame(exc, resolved)
    message = (f"{role} {target!r}: importing {resolved.file or module} raised "
               f"{type(exc).__name__}: {exc}" + (f" (at {where})" if where else ""))
    hint = "fix the module so that it imports (try `python -c 'import ...'` on it)"
    if missing is not None and gate.spec_root is not None:
        top = missing.split(".")[0]
        root = Path(gate.spec_root)
        if (root / f"{top}.py").is_file() or (root / top).is_dir():
            hint = (f"`{top}` lies beside the spec, which is not on the module search path: "
                    f"import it relatively (`from . import {top}` or `from .{top} import "
                    "...`), as the module is loaded as part of the spec's folder")
    return BindingProblem(code, message, hint)


def _user_frame(exc: BaseException, resolved: trust.Resolved) -> str | None:
    """``file:line`` of the innermost frame of the traceback in the user's own code."""
    frames = traceback.extract_tb(exc.__traceback__)
    folder = os.path.dirname(resolved.file) if resolved.file else None
    best = None
    for f in frames:
        if (resolved.file and f.filename == resolved.file) or (
                folder and f.filename.startswith(folder + os.sep)):
            best = f"{f.filename}:{f.lineno}"
    if best is None and isinstance(exc, SyntaxError) and exc.filename:
        best = f"{exc.filename}:{exc.lineno}"
    return best


def _listing(folder: Path) -> list[str]:
    try:
        return sorted(os.listdir(folder))
    except OSError:
        return []


def _py_names(folder: Path) -> list[str]:
    """Module names (``a``, ``pkg``) of the .py files and folders in ``folder``."""
    out = []
    for e in _listing(folder):
        if e.startswith((".", "_")):
            continue
        if e.endswith(".py") and e[:-3].isidentifier():
            out.append(e[:-3])
        elif (folder / e).is_dir() and e.isidentifier():
            out.append(e)
    return out


def _modules_near(module: str, spec_root: str | None) -> list[str]:
    """Modules that do exist next to the one ``module`` names: in the deepest package of
    its dotted path that exists beside the spec or on the module search path."""
    parts = module.split(".")
    options: list[str] = []
    for depth in range(len(parts) - 1, -1, -1):
        prefix = parts[:depth]
        folders: list[Path] = []
        if spec_root is not None:
            local = Path(spec_root, *prefix)
            if local.is_dir():
                folders.append(local)
        if prefix:
            pkg = trust.module_package_folders(".".join(prefix))
            folders.extend(Path(p) for p in pkg)
        if folders:
            for folder in folders:
                options += [".".join([*prefix, n]) for n in _py_names(folder)]
            break
    return sorted(set(options))


def _not_found_problem(target: str, role: str, module: str | None, file: str | None,
                       gate: trust.Trust | None, beside: bool = True) -> BindingProblem:
    """``beside``: the spec's folder was searched too (not for pifuzz's own packages and
    allowed prefixes, which are imported from the module search path only)."""
    code = MISSING_ADAPTER if role == "adapter" else MISSING_POLICY
    root = gate.spec_root if gate is not None and beside else None
    if file is not None:
        shown = os.path.normpath(os.path.join(root or ".", file))
        near = [n for n in _listing(Path(shown).parent) if n.endswith(".py")]
        base = os.path.basename(file)
        return BindingProblem(code, f"{role} {target!r}: no file {shown}"
                              + (" (the spec's folder)" if root else ""),
                              _suggest(base, near, "Python files there"))
    assert module is not None
    searched = []
    if root is not None:
        searched.append(f"{module.replace('.', '/')}.py in the spec's folder {root}")
    searched.append("the module search path")
    near = _modules_near(module, root)
    return BindingProblem(code, f"{role} {target!r}: cannot find module {module} (searched "
                          + " and ".join(searched) + ")",
                          _suggest(module, near, "modules there"))


def missing_code(target: str, role: str, gate: trust.Trust) -> BindingProblem | None:
    """The problem of a target whose code exists nowhere it could be found (not beside the
    spec, not on the module search path), or None when it exists (then a refusal by the
    trust rule is the whole story)."""
    try:
        module, file, _ = trust.parse_target(target, role, gate)  # type: ignore[arg-type]
    except trust.TrustError:
        return None
    if file is not None:
        if os.path.isabs(file) or ".." in Path(file).parts or gate.spec_root is None:
            return None  # outside the spec's folder: the refusal says so
        if os.path.exists(os.path.join(gate.spec_root, file)):
            return None
        return _not_found_problem(target, role, None, file, gate)
    assert module is not None
    if gate.spec_root is not None and trust.spec_local_module_file(module, gate) is not None:
        return None
    if not _absent(module):
        return None
    return _not_found_problem(target, role, module, None, gate)


def _absent(module: str) -> bool:
    """Is ``module`` certainly not importable? Its top-level name is found by no finder,
    or a package on its dotted path has no such submodule. Found without running any
    module; when it cannot be told (a part below a module that is no package, such as
    ``os.path``), False."""
    if module in sys.modules:
        return False
    parts = module.split(".")
    if parts[0] in sys.builtin_module_names:  # compiled in: it has no submodules
        return len(parts) > 1
    try:
        spec = importlib.machinery.PathFinder.find_spec(parts[0])  # reads folders only
    except (ImportError, ValueError):
        return False
    if spec is None:
        return True
    search = spec.submodule_search_locations
    for part in parts[1:]:
        if search is None:
            return False
        try:
            sub = importlib.machinery.PathFinder.find_spec(part, list(search))
        except (ImportError, ValueError):
            return False
        if sub is None:
            return True
        search = sub.submodule_search_locations
    return False


# -- the spec's policy ---------------------------------------------------------------------


def policy_file_candidates(named: str, spec_dir: Path) -> list[Path]:
    """Where a model file a spec names by a relative path is looked for, in order: the
    spec's folder, the current folder (as before), then each folder above the spec's (a
    spec in ``specs/`` naming ``policies/x.zip`` of its project, from any folder)."""
    path = Path(named)
    if path.is_absolute():
        return [path]
    spec_dir = spec_dir.resolve()
    out = [spec_dir / path, Path.cwd() / path]
    out += [parent / path for parent in spec_dir.parents]
    seen: list[Path] = []
    for p in out:
        if p not in seen:
            seen.append(p)
    return seen


def find_policy_file(named: str, spec_dir: Path) -> Path | None:
    """The first of `policy_file_candidates` that exists, or None."""
    for candidate in policy_file_candidates(named, spec_dir):
        if candidate.exists():
            return candidate
    return None


def check_policy(source: str, allowed_prefixes: tuple[str, ...]) -> BindingProblem | None:
    """Why the policy a spec names cannot be loaded, found without running anything: a
    model file that exists nowhere it is looked for, a code file or module that does not
    exist, a name the code does not define. Checked only for a spec with a folder (not
    for an IR a campaign folder re-proves: its policy is in ``campaign.json``); a policy
    the trust rule refuses is left to ``fuzz``, which knows the flags of its run."""
    gate = trust.trust_of(allowed_prefixes)
    if gate.origin != "spec" or gate.spec_root is None:
        return None
    spec_dir = Path(gate.spec_root)
    if not trust.is_code_source(source) or os.path.isfile(source):
        if find_policy_file(source, spec_dir) is not None:
            return None
        return BindingProblem(MISSING_POLICY, f"policy file {source!r} not found (looked "
                              "for it in the spec's folder, the current folder and every "
                              "folder above the spec's)",
                              "train or copy the policy there, fix the path (relative to "
                              "the spec's folder), or pass --policy when fuzzing")
    missing = missing_code(source, "policy", gate)
    if missing is not None:
        return missing
    try:
        resolved = trust.resolve(source, "policy", gate)
    except trust.TrustError:
        return None
    data = _source_of(resolved)
    bound = module_bindings(data) if data is not None else None
    first = resolved.attr.split(".")[0]
    if bound is None or first in bound[1]:
        return None
    module = source.rsplit(":", 1)[0]
    names = sorted(n for n in bound[1] if not n.startswith("_"))
    return BindingProblem(MISSING_POLICY, f"policy {source!r}: {module} defines no `{first}`",
                          _suggest(first, names, "names it defines"))
