"""The trust rule: which Python code pifuzz imports, decided in one place.

Specs, compiled IRs and campaign folders are files people hand to each other, so none of
them may make pifuzz run code on its own say-so. Every import of code that a user, a
spec or a record names -- adapters, their schema modules, ``module:callable`` and
``file.py:callable`` policies -- goes through `resolve` and `import_code` here, which allow
exactly this (docs/security.md says the same for users):

(a) pifuzz's own packages: modules under ``pifuzz_dsl.`` and the shipped ``envs.``;
(b) what the user names for this run: the ``--policy`` source itself, and module prefixes
    given with ``--allow-adapter-module`` / ``--allow-policy-module`` or listed in the
    ``[tool.pifuzz]`` table of the project's ``pyproject.toml`` (the nearest one above the
    current folder): ``allow-adapter-modules = [...]``, ``allow-policy-modules = [...]``;
(c) ``.py`` files inside the spec's own folder tree that the spec names by a relative
    path: ``adapter "my_adapter.py:MyAdapter"``, ``policy "my_policy.py:act"``, or the
    module form ``"my_env.adapter:MyAdapter"`` for ``my_env/adapter.py`` beside the spec.
    Without any PYTHONPATH: the spec's folder is a package of its own (`SpecFolder`,
    ``pifuzz_spec_<hash>``), so such code may import its siblings, relatively or by their
    plain names, and two spec folders never share a module; each file that runs is read
    once and hashed, and ``campaign.json`` records them all (``trust.spec_files``).

Code that a *record* names (``campaign.json``, a campaign's IR copy) is imported only if
it is one of those for this run (the record's own allow-lists grant nothing), it lies
outside the campaign folder, a spec-local file is one the recorded spec (still on disk)
declares, and its sha256 equals the recorded one (what such a file imports from beside
the spec: one of the recorded ``spec_files``, with its recorded sha256). The hash is
taken of the bytes read once, before anything runs, and those very bytes are what is
executed: no cached ``.pyc``, no second read.

Everything else raises `TrustError`, whose message names what was refused, who named it,
and the flag that would allow it; the CLI prints it and exits with status 2.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.abc
import importlib.machinery
import importlib.util
import inspect
import json
import os
import re
import stat
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import ModuleType
from typing import Any, Literal

SECURITY_DOC = "docs/security.md"
BUILTIN_PREFIXES: tuple[str, ...] = ("pifuzz_dsl.", "envs.")
"""Rule (a): pifuzz's own packages and its shipped adapters."""
MAX_CODE_BYTES = 8 * 1024 * 1024
"""A code file larger than this is refused: nobody's adapter is 8 MiB of source."""
MAX_SPEC_BYTES = 16 * 1024 * 1024
"""Bound on a recorded spec read to check what it declares."""

Role = Literal["adapter", "policy"]
Origin = Literal["command-line", "spec", "record"]
Flags = Literal["fuzz", "replay", "lint"]

_IDENT = r"[A-Za-z_]\w*"
_MODULE_TARGET = re.compile(rf"^(?P<module>{_IDENT}(\.{_IDENT})*):(?P<attr>{_IDENT}(\.{_IDENT})*)$")
_FILE_TARGET = re.compile(rf"^(?P<file>.+\.py):(?P<attr>{_IDENT}(\.{_IDENT})*)$")
_PREFIX = re.compile(rf"^{_IDENT}(\.{_IDENT})*\.?$")


class TrustError(Exception):
    """Code was named that the trust rule does not allow; the message is complete.

    ``reason`` is the message without its leading ``where:``, for callers (the compiler)
    that locate it themselves."""

    def __init__(self, message: str, reason: str | None = None) -> None:
        super().__init__(message)
        self.reason = reason or message


def _error(trust: Trust, body: str) -> TrustError:
    return TrustError(f"{trust.named_by}: {body}", body)


@dataclass(frozen=True)
class Trust:
    """Who named the code about to be resolved, and what this run allows beyond rule (a).

    Plain data (it crosses into worker processes): ``origin`` decides which rules apply;
    ``named_by`` is where the name came from, for messages (``specs/x.relax:3:1``,
    ``runs/r1/campaign.json``)."""

    origin: Origin = "command-line"
    named_by: str = "--policy"
    spec_root: str | None = None
    """Rule (c): the resolved folder of the spec (``None``: no spec-local code)."""
    spec_file: str | None = None
    """Record origin: the spec the campaign ran, whose declarations a spec-local file
    named by the record must be among."""
    campaign_root: str | None = None
    """Record origin: the campaign folder; nothing inside it is ever imported."""
    adapter_prefixes: tuple[str, ...] = ()
    policy_prefixes: tuple[str, ...] = ()
    recorded: tuple[tuple[str, str], ...] = ()
    """Record origin: (target, sha256) pairs the record holds, for imports made on the
    way (the compiler's schema lookup) that are not handed a hash themselves."""
    pinned: tuple[tuple[str, str], ...] = ()
    """(file, sha256) pairs the parent process verified: a worker imports the same bytes."""
    recorded_files: tuple[tuple[str, str], ...] = ()
    """Record origin: (file, sha256) of every file beside the spec that the campaign's
    code imported (``trust.spec_files`` of ``campaign.json``): the only ones a replay
    lets that code import from there."""
    flags: Flags = "fuzz"
    """Which command's flags a refusal suggests."""


@dataclass(frozen=True)
class Resolved:
    """Where a target's code comes from, decided before anything is imported."""

    target: str
    rule: Literal["builtin", "named", "allowed", "spec-local"]
    module: str
    """The module name it is imported as (synthetic for a file: ``pifuzz_user_...``)."""
    attr: str
    file: str | None = None
    sha256: str | None = None
    data: bytes | None = field(default=None, repr=False)
    """The verified bytes to execute (files and hash-checked modules)."""
    gate: Trust | None = field(default=None, repr=False, compare=False)
    """Spec-local code: the trust context that governs what it imports from beside the
    spec (its folder is a package of its own, `SpecFolder`)."""

    def record(self) -> dict[str, Any]:
        """What ``campaign.json`` keeps so that a replay can check the same code."""
        return {"target": self.target, "rule": self.rule, "file": self.file,
                "sha256": self.sha256}


# -- the project's pyproject.toml ------------------------------------------------------


@dataclass(frozen=True)
class ProjectConfig:
    path: Path | None
    adapter_prefixes: tuple[str, ...] = ()
    policy_prefixes: tuple[str, ...] = ()


def find_pyproject(start: Path | None = None) -> Path | None:
    """The project's pyproject.toml: the nearest one in the current folder or above."""
    here = (start or Path.cwd()).resolve()
    for folder in (here, *here.parents):
        candidate = folder / "pyproject.toml"
        if candidate.is_file():
            return candidate
    return None


def project_config(start: Path | None = None) -> ProjectConfig:
    """The ``[tool.pifuzz]`` allow-lists of the project pifuzz runs in (empty if none).

    A pyproject.toml that does not parse is ignored unless it mentions ``tool.pifuzz``
    (an unrelated project's broken file must not stop pifuzz); a malformed table is a
    `TrustError` naming the file and key."""
    path = find_pyproject(start)
    if path is None:
        return ProjectConfig(None)
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10: no TOML reader in the standard library
        return ProjectConfig(path)
    try:
        text = _read_regular(path, 1024 * 1024, "pyproject.toml").decode("utf-8", "replace")
    except TrustError:
        return ProjectConfig(path)  # not a regular file, or huge: not a project file
    try:
        table = tomllib.loads(text).get("tool", {}).get("pifuzz", {})
    except tomllib.TOMLDecodeError as err:
        if "tool.pifuzz" in text:
            raise TrustError(f"{path}: cannot read its [tool.pifuzz] table ({err})") from None
        return ProjectConfig(path)
    if not isinstance(table, dict):
        raise TrustError(f"{path}: [tool.pifuzz] must be a table")
    lists: dict[str, tuple[str, ...]] = {}
    for key in ("allow-adapter-modules", "allow-policy-modules"):
        value = table.get(key, [])
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise TrustError(f"{path}: [tool.pifuzz] {key} must be a list of module prefixes "
                             "(strings such as \"mypkg.envs\")")
        lists[key] = tuple(normalize_prefix(v, f"{path}: [tool.pifuzz] {key}") for v in value)
    return ProjectConfig(path, lists["allow-adapter-modules"], lists["allow-policy-modules"])


def normalize_prefix(prefix: str, where: str) -> str:
    """``mypkg`` and ``mypkg.`` both allow ``mypkg`` and ``mypkg.*``; anything that is not
    a dotted name (``""``, ``"."``, a path) is refused rather than allowing everything."""
    if not _PREFIX.match(prefix):
        raise TrustError(f"{where}: {prefix!r} is not a module prefix (a dotted name such "
                         "as mypkg or mypkg.envs)")
    return prefix if prefix.endswith(".") else prefix + "."


def _matches(module: str, prefixes: tuple[str, ...]) -> bool:
    return any(module == p.rstrip(".") or module.startswith(p) for p in prefixes)


# -- reading files without surprises ----------------------------------------------------


def _read_regular(path: Path | str, limit: int, what: str) -> bytes:
    """The bytes of a regular file of at most ``limit`` bytes (`inputs.read_input_file`:
    a FIFO or a device is never read)."""
    from pifuzz_dsl.inputs import InputFileError, read_input_file

    try:
        return read_input_file(path, what=what, max_bytes=limit)
    except InputFileError as err:
        raise TrustError(f"{what}: {err}") from None


def sha256_of(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


# -- the rule --------------------------------------------------------------------------


def _flag(role: Role, trust: Trust, module: str | None, target: str, file: str | None) -> str:
    """The flag (or setting) that would allow ``target``, for the refusal's last clause."""
    key = f"[tool.pifuzz] allow-{role}-modules in the project's pyproject.toml"
    shown = f"{file}:{target.rsplit(':', 1)[1]}" if file else target
    if trust.flags == "replay":
        if module is not None:
            return f"add {module.split('.')[0]!r} to {key}"
        if role == "policy":
            return (f"keep it beside the spec that names it (replay imports only such a "
                    f"file, unchanged), or make it a module and add its prefix to {key}")
    elif module is not None:
        top = module.split(".")[0]
        if role == "adapter":
            return f"pass --allow-adapter-module {top} (or add it to {key})"
        if trust.flags == "fuzz":
            return (f"pass --allow-policy-module {top} (or add it to {key}), or name it "
                    f"yourself with --policy {target}")
        return f"name it yourself with --policy {target} (or add {top!r} to {key})"
    elif role == "policy":
        return f"name it yourself with --policy {shown}"
    return ("keep the file inside the spec's folder and name it there by a relative path, "
            "or make it an importable module and pass --allow-adapter-module")


def _refuse(role: Role, target: str, trust: Trust, why: str, *, module: str | None = None,
            file: str | None = None) -> TrustError:
    how = _flag(role, trust, module, target, file)
    return _error(trust, f"{role} {target!r}: {why} ({SECURITY_DOC}). To allow it, {how}")


def parse_target(target: str, role: Role, trust: Trust) -> tuple[str | None, str | None, str]:
    """(module, file, attr) of ``pkg.mod:attr`` or ``path/file.py:attr``."""
    f = _FILE_TARGET.match(target)  # first: "my_adapter.py:A" is a file, not module .py
    if f and "\x00" not in target:
        return None, f.group("file"), f.group("attr")
    m = _MODULE_TARGET.match(target)
    if m:
        return m.group("module"), None, m.group("attr")
    shape = "'package.module:ClassName' or 'file.py:ClassName'" if role == "adapter" else \
        "'package.module:callable' or 'file.py:callable'"
    raise _error(trust, f"{role} {target!r} is not of the form {shape}")


def _inside(path: str, root: str) -> bool:
    try:
        return os.path.commonpath([path, root]) == root
    except ValueError:
        return False


def _spec_local(relative: str, trust: Trust) -> str | None:
    """Rule (c): the resolved file ``relative`` names inside the spec's folder, or None
    when it is absolute, climbs out with ``..``, or resolves (through a symlink) outside."""
    if trust.spec_root is None or not relative or os.path.isabs(relative):
        return None
    parts = Path(relative).parts
    if ".." in parts or relative.startswith("~"):
        return None
    root = os.path.realpath(trust.spec_root)
    resolved = os.path.realpath(os.path.join(root, relative))
    return resolved if _inside(resolved, root) and resolved != root else None


def _synthetic_name(role: Role, file: str) -> str:
    """A module name unique to the file (the same in every process, so that objects
    pickled between workers find their classes)."""
    return f"pifuzz_user_{role}_{hashlib.sha256(file.encode()).hexdigest()[:16]}"


def _check_sha(role: Role, target: str, trust: Trust, file: str, data: bytes,
               recorded: str | None) -> str:
    digest = sha256_of(data)
    for pinned_file, pinned_sha in trust.pinned:
        if pinned_file == file and pinned_sha != digest:
            raise _error(trust, f"{role} {target!r}: {file} changed while pifuzz "
                             f"ran (sha256 {digest[:12]}…, verified as {pinned_sha[:12]}…); "
                             "not imported")
    if trust.origin == "record":
        if not recorded:
            raise _refuse(role, target, trust, "the record holds no sha256 for this code, so "
                          "it cannot be checked before import", file=file)
        if digest != recorded:
            raise _error(trust, f"{role} {target!r}: {file} has sha256 {digest[:12]}…, "
                         f"which differs from the campaign's recorded {recorded[:12]}…: the "
                         "code changed since the campaign, so it is not imported "
                         f"({SECURITY_DOC})")
    elif recorded and digest != recorded:
        raise _error(trust, f"{role} {target!r}: {file} has sha256 {digest[:12]}…, which "
                     f"differs from the campaign's recorded {recorded[:12]}…: not the code "
                     "the campaign ran, so it is not imported")
    return digest


def declared_targets(spec_file: str) -> dict[str, str]:
    """What a spec (``.relax``, or a compiled IR) declares: ``{"adapter": target,
    "policy": source}``. Only read and parsed, never compiled (compiling imports)."""
    data = _read_regular(spec_file, MAX_SPEC_BYTES, "spec")
    out: dict[str, str] = {}
    if spec_file.endswith(".relax"):
        from pifuzz_dsl.language import ast
        from pifuzz_dsl.language.parser import parse_source

        spec, _ = parse_source(data.decode("utf-8", "replace"), spec_file)
        for item in spec.items if spec is not None else []:
            if isinstance(item, ast.AdapterDecl):
                out.setdefault("adapter", item.target)
            elif isinstance(item, ast.PolicyDecl):
                out.setdefault("policy", item.path)
        return out
    try:
        ir = json.loads(data)
    except (ValueError, RecursionError):
        return out
    if isinstance(ir, dict):
        if isinstance(ir.get("adapter"), dict) and isinstance(ir["adapter"].get("target"), str):
            out["adapter"] = ir["adapter"]["target"]
        if isinstance(ir.get("policy"), str):
            out["policy"] = ir["policy"]
    return out


def _local_file_for(module: str | None, file: str | None, trust: Trust) -> str | None:
    """The spec-local file a target names under rule (c), if any (not yet checked)."""
    if file is not None:
        return _spec_local(file, trust)
    assert module is not None
    candidate = _spec_local(module.replace(".", "/") + ".py", trust)
    return candidate if candidate is not None and os.path.isfile(candidate) else None


def _declared_by_spec(role: Role, file: str, attr: str, trust: Trust) -> bool:
    """Record origin: does the recorded spec, as it is on disk, name this very file?"""
    if trust.spec_file is None or trust.spec_root is None:
        return False
    try:
        declared = declared_targets(trust.spec_file).get(role)
    except TrustError:
        return False
    if declared is None:
        return False
    spec_trust = replace(trust, origin="spec")
    try:
        dmodule, dfile, dattr = parse_target(declared, role, spec_trust)
    except TrustError:
        return False
    return _local_file_for(dmodule, dfile, spec_trust) == file and dattr == attr


def resolve(target: str, role: Role, trust: Trust, recorded_sha256: str | None = None
            ) -> Resolved:
    """Decide whether ``target`` may be imported, and from where, without running it.

    For a file (and for a module named by a record) the bytes are read and hashed here;
    `import_resolved` executes exactly those bytes."""
    module, file, attr = parse_target(target, role, trust)
    if recorded_sha256 is None:
        recorded_sha256 = dict(trust.recorded).get(target)
    if role == "adapter" and "." in attr:
        raise _error(trust, f"adapter {target!r}: the class name must be a "
                         "plain name")
    if module is not None and _matches(module, BUILTIN_PREFIXES):
        if role == "policy" and trust.origin != "command-line":
            # pifuzz's packages hold no policies; what they hold that is callable with no
            # arguments (a CLI entry point, say) must not become one because a spec or a
            # record says so
            raise _error(trust, f"policy {target!r}: pifuzz's own packages hold no "
                         "policies, and a spec or a record may not name code in them "
                         f"(docs/security.md). To run it, name it yourself with --policy "
                         f"{target}")
        return Resolved(target, "builtin", module, attr)  # rule (a)
    project = project_config()
    own = trust.adapter_prefixes if role == "adapter" else trust.policy_prefixes
    prefixes = tuple(normalize_prefix(p, f"--allow-{role}-module") for p in own)
    prefixes += project.adapter_prefixes if role == "adapter" else project.policy_prefixes

    if trust.origin == "command-line":  # rule (b): the user typed this very source
        if module is not None and recorded_sha256 is None:
            return Resolved(target, "named", module, attr)
        if module is not None:  # e.g. --resume --policy mod:fn: the campaign's hash first
            path = _module_file(module, role, target, trust)
            data = _read_regular(path, MAX_CODE_BYTES, f"{role} module")
            digest = _check_sha(role, target, trust, path, data, recorded_sha256)
            return Resolved(target, "allowed", module, attr, path, digest, data)
        assert file is not None
        path = os.path.realpath(file)
        if not os.path.isfile(path):
            raise TrustError(f"{role} {target}: file not found: {file}")
        data = _read_regular(path, MAX_CODE_BYTES, f"{role} file")
        digest = _check_sha(role, target, trust, path, data, recorded_sha256)
        return Resolved(target, "named", _synthetic_name(role, path), attr, path, digest, data)

    if module is not None and _matches(module, prefixes):  # rule (b): an allowed prefix
        if trust.origin != "record":
            return Resolved(target, "allowed", module, attr)
        path = _module_file(module, role, target, trust)
        data = _read_regular(path, MAX_CODE_BYTES, f"{role} module")
        digest = _check_sha(role, target, trust, path, data, recorded_sha256)
        return Resolved(target, "allowed", module, attr, path, digest, data)

    # rule (c): a .py file inside the spec's folder tree, named relatively by the spec;
    # a record may name it by its absolute path, which must lie in the recorded spec's
    # folder and be a file that spec declares.
    local: str | None
    if trust.origin == "record" and file is not None and os.path.isabs(file):
        root = os.path.realpath(trust.spec_root) if trust.spec_root else None
        real = os.path.realpath(file)
        local = real if root is not None and _inside(real, root) else None
    else:
        local = _local_file_for(module, file, trust)
    if local is None:
        if module is not None:
            why = (f"module {module} is not one of pifuzz's own packages "
                   f"({', '.join(BUILTIN_PREFIXES)}) nor under a prefix you allow"
                   + (f" ({', '.join(prefixes)})" if prefixes else "")
                   + (", and no such .py file lies in the spec's folder"
                      if trust.spec_root else ""))
            raise _refuse(role, target, trust, why, module=module)
        assert file is not None
        if trust.origin == "record" and trust.spec_root is None:
            why = ("the campaign records no spec that is still on disk, so no file is "
                   "trusted beside one")
        elif trust.origin == "record":
            why = (f"it lies outside the folder of the campaign's spec ({trust.spec_root}), "
                   "and a campaign may name only code beside its spec")
        elif trust.spec_root is None:
            why = "a file named here is trusted only beside a spec, and there is none"
        elif os.path.isabs(file):
            why = ("it names Python code by an absolute path; a spec may name only files "
                   "inside its own folder, by a relative path")
        elif ".." in Path(file).parts:
            why = ("it names Python code outside the spec's folder (by '..'); a spec may "
                   "name only files inside its own folder")
        else:
            why = "the file resolves outside the spec's folder"
        shown = file if os.path.isabs(file) else os.path.normpath(
            os.path.join(trust.spec_root or ".", file))
        raise _refuse(role, target, trust, why, file=shown)
    if trust.campaign_root is not None and _inside(local, os.path.realpath(trust.campaign_root)):
        raise _refuse(role, target, trust, "it lies inside the campaign folder, whose "
                      "contents are data and never imported", file=local)
    if not os.path.isfile(local):
        raise _error(trust, f"{role} {target!r}: file not found: {local}")
    if trust.origin == "record" and not _declared_by_spec(role, local, attr, trust):
        raise _refuse(role, target, trust, f"it is not the {role} that the campaign's spec "
                      f"({trust.spec_file}) names", file=local)
    data = _read_regular(local, MAX_CODE_BYTES, f"{role} file")
    digest = _check_sha(role, target, trust, local, data, recorded_sha256)
    name = _spec_module_name(local, trust) or _synthetic_name(role, local)
    return Resolved(target, "spec-local", name, attr, local, digest, data, gate=trust)


def _path_spec(module: str) -> Any:
    """The path finder's spec of ``module`` (None: not found), found folder by folder
    without importing anything: no package's ``__init__`` runs."""
    search: list[str] | None = None
    spec = None
    for part in module.split("."):
        try:
            spec = importlib.machinery.PathFinder.find_spec(part, search)
        except (ImportError, ValueError):
            return None
        if spec is None:
            return None
        search = list(spec.submodule_search_locations or [])
    return spec


def module_source_file(module: str) -> str | None:
    """The ``.py`` source file of ``module`` on the module search path, or None (not
    found, a namespace package, or compiled code). Nothing is imported."""
    spec = _path_spec(module)
    origin = getattr(spec, "origin", None)
    if not origin or not str(origin).endswith(".py") or not os.path.isfile(origin):
        return None
    return os.path.realpath(origin)


def module_package_folders(module: str) -> list[str]:
    """The folders of the package ``module`` on the module search path ([] when it is no
    package or is not found). Nothing is imported."""
    spec = _path_spec(module)
    return list(getattr(spec, "submodule_search_locations", None) or [])


def spec_local_module_file(module: str, trust: Trust) -> str | None:
    """The file beside the spec that the module name ``module`` stands for under rule (c)
    (``pkg/mod.py``), if it exists there."""
    return _local_file_for(module, None, trust)


def _module_file(module: str, role: Role, target: str, trust: Trust) -> str:
    """The source file of an allowed module, to hash before import, found on sys.path by
    the path finder alone (it reads folders; no package's ``__init__`` runs)."""
    search: list[str] | None = None
    spec = None
    for part in module.split("."):
        spec = importlib.machinery.PathFinder.find_spec(part, search)
        if spec is None:
            raise _error(trust, f"{role} {target!r}: cannot find module {module} on the "
                         "module search path")
        search = list(spec.submodule_search_locations or [])
    origin = getattr(spec, "origin", None)
    if not origin or not str(origin).endswith(".py") or not os.path.isfile(origin):
        raise _error(trust, f"{role} {target!r}: module {module} has no .py source file "
                     "whose sha256 could be checked; not imported")
    return os.path.realpath(origin)


# -- importing -------------------------------------------------------------------------


class _VerifiedSourceLoader(importlib.abc.InspectLoader):
    """Runs exactly the bytes that were hashed: never a cached .pyc, never a re-read.
    For a module beside a spec (``folder``), its imports of modules in that folder go to
    the folder's package (`_folder_import`), and the file is remembered as executed."""

    def __init__(self, path: str, data: bytes, package: bool,
                 folder: SpecFolder | None = None, sha256: str | None = None) -> None:
        self._path, self._data, self._package = path, data, package
        self._folder, self._sha256 = folder, sha256

    def exec_module(self, module: ModuleType) -> None:
        if self._folder is not None:
            import builtins

            if not self._folder.legacy:
                own = dict(vars(builtins))
                own["__import__"] = _folder_import(self._folder)
                module.__dict__["__builtins__"] = own
            assert self._sha256 is not None
            self._folder.loaded[self._path] = self._sha256
        super().exec_module(module)

    def get_source(self, fullname: str) -> str:
        return importlib.util.decode_source(self._data)

    def get_code(self, fullname: str) -> Any:
        return self.source_to_code(self._data, self._path)

    def is_package(self, fullname: str) -> bool:
        return self._package

    def get_filename(self, fullname: str) -> str:
        return self._path


_LOADED: dict[str, tuple[str, ModuleType]] = {}
"""file -> (sha256, module) for code this process has executed from verified bytes."""

SPEC_PACKAGE_PREFIX = "pifuzz_spec_"
"""Code beside a spec is imported as modules of one package per spec folder, named after
the folder (``pifuzz_spec_<hash of its path>``): two specs in different folders, each with
its own ``adapter.py``, never share or shadow a module, and the name is the same in every
process (objects pickled between workers find their classes)."""


def _spec_package(root: str) -> str:
    return SPEC_PACKAGE_PREFIX + hashlib.sha256(root.encode()).hexdigest()[:16]


def _spec_module_name(file: str, trust: Trust) -> str | None:
    """``pifuzz_spec_<h>.pkg.mod`` for ``pkg/mod.py`` in the spec's folder; None when a
    part of its path is no Python name (``my-adapter.py``: it is loaded on its own)."""
    if trust.spec_root is None:
        return None
    root = os.path.realpath(trust.spec_root)
    parts = list(Path(os.path.relpath(file, root)).parts)
    if not parts or not parts[-1].endswith(".py"):
        return None
    parts[-1] = parts[-1][:-3]
    if parts[-1] == "__init__":
        parts.pop()
    if not parts or not all(p.isidentifier() for p in parts):
        return None
    return ".".join([_spec_package(root), *parts])


def _trust_key(trust: Trust) -> tuple[Any, ...]:
    """What decides which files beside a spec its code may import (not who named it)."""
    return (trust.origin, trust.campaign_root, trust.recorded_files, trust.pinned)


@dataclass
class SpecFolder:
    """One spec folder as a package: what its code imports from beside the spec is found
    here, checked by the trust context it was opened with, and remembered with its
    sha256 (for ``campaign.json`` and for worker processes)."""

    root: str
    package: str
    trust: Trust
    verified: dict[str, tuple[str, bytes]] = field(default_factory=dict)
    """file -> (sha256, bytes) read and checked once, before they ran (or will run)."""
    loaded: dict[str, str] = field(default_factory=dict)
    """file -> sha256 of every file executed from this folder."""

    def locate(self, name: str) -> tuple[str, bool] | None:
        """(path, is_package) of module ``name`` (dotted, below the package) in the
        folder: ``a/b.py``, ``a/b/__init__.py``, or a folder ``a/b`` holding Python code
        (a package without an ``__init__``); None when there is none."""
        base = os.path.join(self.root, *name.split("."))
        if os.path.isfile(base + ".py"):
            return base + ".py", False
        if os.path.isfile(os.path.join(base, "__init__.py")):
            return os.path.join(base, "__init__.py"), True
        if os.path.isdir(base) and _holds_python(base):
            return base, True
        return None

    @property
    def legacy(self) -> bool:
        """A record written before pifuzz kept ``spec_files``: its code imported its
        siblings (if at all) through ``PYTHONPATH``, so they are imported that way again
        (unredirected) rather than refused as unrecorded."""
        return self.trust.origin == "record" and not self.trust.recorded_files

    def bytes_of(self, path: str) -> tuple[str, bytes]:
        """The verified bytes of ``path`` (read once): inside the folder (no symbolic link
        out), never inside the campaign folder, pinned files unchanged, and for a record
        only files the campaign recorded, with the recorded sha256."""
        real = os.path.realpath(path)
        if real in self.verified:
            return self.verified[real]
        trust = self.trust
        if not _inside(real, self.root):
            raise _error(trust, f"{path} resolves outside the spec's folder ({self.root}); "
                         f"not imported ({SECURITY_DOC})")
        if trust.campaign_root is not None and _inside(real, os.path.realpath(
                trust.campaign_root)):
            raise _error(trust, f"{real} lies inside the campaign folder, whose contents are "
                         f"data and never imported ({SECURITY_DOC})")
        data = _read_regular(real, MAX_CODE_BYTES, "module beside the spec")
        digest = sha256_of(data)
        for pinned_file, pinned_sha in trust.pinned:
            if pinned_file == real and pinned_sha != digest:
                raise _error(trust, f"{real} changed while pifuzz ran (sha256 "
                             f"{digest[:12]}…, verified as {pinned_sha[:12]}…); not imported")
        if trust.origin == "record":
            recorded = dict(trust.recorded_files).get(real)
            if recorded is None:
                raise _error(trust, f"{real}: the campaign's code imports it from beside the "
                             "spec, but the campaign records no sha256 for it, so it cannot "
                             f"be checked before import; not imported ({SECURITY_DOC})")
            if recorded != digest:
                raise _error(trust, f"{real} has sha256 {digest[:12]}…, which differs from "
                             f"the campaign's recorded {recorded[:12]}…: the code changed "
                             f"since the campaign, so it is not imported ({SECURITY_DOC})")
        self.verified[real] = (digest, data)
        return digest, data


_FOLDERS: dict[str, SpecFolder] = {}
"""package name -> the spec folder it stands for, in this process."""


def _holds_python(folder: str) -> bool:
    try:
        return any(e.endswith(".py") or os.path.isdir(os.path.join(folder, e))
                   for e in os.listdir(folder) if not e.startswith("."))
    except OSError:
        return False


def _open_folder(trust: Trust) -> SpecFolder:
    """The package of the spec's folder under ``trust``. Opened again under another
    trust context (a replay after a fuzz in one process), its modules are forgotten, so
    that every file is checked again under the new rules before it runs."""
    assert trust.spec_root is not None
    root = os.path.realpath(trust.spec_root)
    package = _spec_package(root)
    folder = _FOLDERS.get(package)
    if folder is not None and _trust_key(folder.trust) == _trust_key(trust):
        return folder
    if folder is not None:
        for name in [m for m in sys.modules if m == package or m.startswith(package + ".")]:
            del sys.modules[name]
        for file in folder.loaded:
            _LOADED.pop(file, None)
    folder = SpecFolder(root, package, trust)
    _FOLDERS[package] = folder
    if not any(isinstance(f, _SpecFolderFinder) for f in sys.meta_path):
        sys.meta_path.insert(0, _SpecFolderFinder())
    return folder


class _SpecFolderFinder(importlib.abc.MetaPathFinder):
    """Finds ``pifuzz_spec_<h>[.a.b]`` in the spec folder it stands for, and nothing else:
    the package itself (no code), then each module by the folder's rules."""

    def find_spec(self, fullname: str, path: Any = None, target: Any = None) -> Any:
        if not fullname.startswith(SPEC_PACKAGE_PREFIX):
            return None
        package, _, rest = fullname.partition(".")
        folder = _FOLDERS.get(package)
        if folder is None:
            return None
        if not rest:
            spec = importlib.machinery.ModuleSpec(fullname, None, is_package=True)
            spec.submodule_search_locations = [folder.root]
            return spec
        found = folder.locate(rest)
        if found is None:
            return None
        where, is_package = found
        if os.path.isdir(where):  # a folder of modules without an __init__.py
            spec = importlib.machinery.ModuleSpec(fullname, None, is_package=True)
            spec.submodule_search_locations = [where]
            return spec
        digest, data = folder.bytes_of(where)
        loader = _VerifiedSourceLoader(os.path.realpath(where), data, is_package,
                                       folder=folder, sha256=digest)
        return importlib.util.spec_from_file_location(
            fullname, where, loader=loader,
            submodule_search_locations=[os.path.dirname(where)] if is_package else None)


def spec_files(spec_root: str | None) -> list[dict[str, str]]:
    """``[{file, sha256}]`` of every file this process executed from beside the spec in
    ``spec_root``: what ``campaign.json`` records so that a replay checks them all."""
    if spec_root is None:
        return []
    folder = _FOLDERS.get(_spec_package(os.path.realpath(spec_root)))
    if folder is None:
        return []
    return [{"file": f, "sha256": s} for f, s in sorted(folder.loaded.items())]


def loaded_spec_files() -> tuple[tuple[str, str], ...]:
    """(file, sha256) of every file executed from beside any spec in this process, for
    worker processes to pin."""
    return tuple(sorted((f, s) for folder in _FOLDERS.values() for f, s in folder.loaded.items()))


def _folder_import(folder: SpecFolder) -> Any:
    """``__import__`` for code beside a spec: ``import helpers`` or ``from my_env.schema
    import SCHEMA`` of a module that lies in the spec's folder imports it from there (as
    running the file as a script with its folder on the path would), everything else as
    usual. So code written for ``PYTHONPATH=<spec folder>`` runs without it."""
    import builtins

    plain = builtins.__import__
    beside: dict[str, bool] = {}  # an import inside a hot function asks again and again

    def folder_import(name: str, globals: Any = None, locals: Any = None,
                      fromlist: Any = (), level: int = 0) -> Any:
        top = name.partition(".")[0]
        if level == 0 and top not in beside:
            beside[top] = top.isidentifier() and folder.locate(top) is not None
        if level != 0 or not beside[top]:
            return plain(name, globals, locals, fromlist, level)
        module = plain(f"{folder.package}.{name}", globals, locals, fromlist, 0)
        return module if fromlist else sys.modules[f"{folder.package}.{top}"]

    return folder_import


def import_resolved(resolved: Resolved) -> ModuleType:
    """Import what `resolve` allowed. Errors raised by the module itself propagate
    (the caller words them); an import that cannot start is an ImportError."""
    if resolved.data is None:
        return importlib.import_module(resolved.module)
    assert resolved.file is not None and resolved.sha256 is not None
    if resolved.rule == "spec-local" and resolved.module.startswith(SPEC_PACKAGE_PREFIX):
        assert resolved.gate is not None
        folder = _open_folder(resolved.gate)
        real = os.path.realpath(resolved.file)
        folder.verified.setdefault(real, (resolved.sha256, resolved.data))
        if folder.verified[real][0] != resolved.sha256:  # read again since: a new file
            folder.verified[real] = (resolved.sha256, resolved.data)
            _LOADED.pop(real, None)
            sys.modules.pop(resolved.module, None)
        cached = _LOADED.get(real)
        if cached is not None and cached[0] == resolved.sha256:
            return cached[1]
        module = importlib.import_module(resolved.module)
        _LOADED[real] = (resolved.sha256, module)
        return module
    cached = _LOADED.get(resolved.file)
    if cached is not None and cached[0] == resolved.sha256:
        return cached[1]
    existing = sys.modules.get(resolved.module)
    if resolved.rule == "allowed" and existing is not None:
        return existing  # already imported in this process, and its file hashes as recorded
    parent, _, child = resolved.module.rpartition(".")
    if resolved.rule == "allowed" and parent:
        # As an ordinary import would: the parent package first (it lies under the allowed
        # prefix, or is the package that prefix names a part of).
        parent_module = importlib.import_module(parent)
    package = os.path.basename(resolved.file) == "__init__.py"
    loader = _VerifiedSourceLoader(resolved.file, resolved.data, package)
    spec = importlib.util.spec_from_file_location(resolved.module, resolved.file,
                                                  loader=loader)
    if spec is None:
        raise ImportError(f"cannot import {resolved.file}")
    module = importlib.util.module_from_spec(spec)
    sys.modules[resolved.module] = module
    try:
        loader.exec_module(module)
    except BaseException:
        sys.modules.pop(resolved.module, None)
        raise
    if resolved.rule == "allowed" and parent:
        setattr(parent_module, child, module)
    _LOADED[resolved.file] = (resolved.sha256, module)
    return module


def import_code(target: str, role: Role, trust: Trust, recorded_sha256: str | None = None
                ) -> tuple[ModuleType, Resolved]:
    """The one gate: `resolve` ``target`` under the trust rule, then import it."""
    resolved = resolve(target, role, trust, recorded_sha256)
    return import_resolved(resolved), resolved


def check_policy_source(source: str, recorded_sha256: str | None, trust: Trust
                        ) -> Resolved | None:
    """For a policy a record names: refuse it, before anything is loaded, unless it is
    allowed code with the recorded sha256 (returns its `Resolved`), or a model file
    whose bytes have the recorded sha256 when one is recorded (returns None)."""
    if is_code_source(source) and not os.path.isfile(source):
        return resolve(source, "policy", trust, recorded_sha256)
    if recorded_sha256 and os.path.isfile(source):
        digest = _sha256_file(source, trust)
        if digest != recorded_sha256:
            raise _error(trust, f"policy {source}: sha256 {digest[:12]}… differs from the "
                         f"campaign's recorded {recorded_sha256[:12]}…: the policy changed "
                         "since the campaign, so it is not loaded")
    return None


def _sha256_file(path: str, trust: Trust) -> str:
    """The sha256 of a regular file, streamed (a model may be large); never reads a FIFO
    or a device."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except OSError as err:
        raise _error(trust, f"policy {path}: cannot open ({err.strerror or err})") from None
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise _error(trust, f"policy {path}: not a regular file")
        digest = hashlib.sha256()
        while chunk := os.read(fd, 1 << 20):
            digest.update(chunk)
        return digest.hexdigest()
    finally:
        os.close(fd)


def is_code_source(source: str) -> bool:
    """Does ``source`` name Python code (``pkg.mod:attr`` or ``file.py:attr``)?"""
    return bool(_MODULE_TARGET.match(source) or _FILE_TARGET.match(source))


def resolve_attr(module: ModuleType, attr: str) -> Any:
    """``module.a.b`` for ``attr`` = ``"a.b"``, staying inside ``module``: a dotted path
    may step through a class or an object defined there, never into another module it
    imports (``trust:os.abort``), and a function or class must be the module's own, not
    one it imported (name it where it is defined). AttributeError names a missing part;
    TrustError a path that leaves the module."""
    obj: Any = module
    for i, part in enumerate(attr.split(".")):
        obj = getattr(obj, part)
        if isinstance(obj, ModuleType):
            raise TrustError(f"`{attr}` reaches the module {obj.__name__} through "
                             f"{module.__name__}: name code in its own module")
        if i == 0 and (inspect.isfunction(obj) or inspect.isclass(obj)
                       or inspect.isbuiltin(obj)):
            owner = getattr(obj, "__module__", None)
            if owner != module.__name__:
                raise TrustError(f"`{part}` is imported into {module.__name__} from "
                                 f"{owner}: name code in the module that defines it")
    return obj


# -- the prefix tuple that carries a Trust through the compiler ------------------------


class TrustedPrefixes(tuple):  # type: ignore[type-arg]
    """A tuple of allowed adapter prefixes that also carries this run's `Trust`.

    The compiler and the IR runtime (other modules, other owners) pass an
    ``allowed_prefixes`` tuple down to `binding.lookup_schema`; a tuple subclass lets the
    spec's folder and the origin travel that way unchanged, without widening their
    signatures. A plain tuple means: command-line prefixes, no spec folder."""

    trust: Trust

    def __new__(cls, trust: Trust) -> TrustedPrefixes:
        self = super().__new__(cls, BUILTIN_PREFIXES[1:] + trust.adapter_prefixes)
        self.trust = trust
        return self

    def __reduce__(self) -> tuple[Any, ...]:
        return (TrustedPrefixes, (self.trust,))


def trust_of(prefixes: tuple[str, ...] | None, *, origin: Origin = "spec",
             named_by: str = "the spec") -> Trust:
    """The `Trust` an ``allowed_prefixes`` argument stands for."""
    if isinstance(prefixes, TrustedPrefixes):
        return prefixes.trust
    extra = tuple(p for p in (prefixes or ()) if p not in BUILTIN_PREFIXES)
    return Trust(origin=origin, named_by=named_by, adapter_prefixes=extra)


def for_spec_file(prefixes: tuple[str, ...] | None, path: str | Path) -> tuple[str, ...]:
    """``prefixes`` with the folder of the spec at ``path`` attached (rule (c)), unless
    they already carry a `Trust`."""
    if isinstance(prefixes, TrustedPrefixes):
        return prefixes
    base = trust_of(prefixes, named_by=str(path))
    return TrustedPrefixes(replace(base, spec_root=str(Path(path).resolve().parent)))
