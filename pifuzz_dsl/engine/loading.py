"""Turning what the user names (a spec or IR, a policy, a campaign folder) into objects.

Every failure here is a user's mistake or a bad file, so every failure is a
``LoadError`` with a one-line message; the CLI prints it and exits with status 2.

Two rules hold for everything read here. Inputs are read only if they are regular files
under a size limit (`pifuzz_dsl.inputs`: a FIFO or ``/dev/zero`` is refused, never read).
And every import of code an input names -- the adapter, a ``module:callable`` policy --
goes through the trust rule (`pifuzz_dsl.trust`, docs/security.md): a spec, an IR or a
campaign folder is data and cannot make pifuzz import code on its own say-so. For a
campaign folder the policy is checked (its sha256 against the record) before anything
is imported at all.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from pifuzz_dsl import trust
from pifuzz_dsl.compiler.binding import DEFAULT_ALLOWED_PREFIXES
from pifuzz_dsl.domain.wrapper import as_env_adapter_class
from pifuzz_dsl.engine.adapter import EnvAdapter
from pifuzz_dsl.engine.store import (
    BUGS_FILE,
    CAMPAIGN_FILE,
    ERRORS_FILE,
    IR_FILE,
    POOL_FILE,
    SUMMARY_FILE,
    StoreError,
    read_campaign_record,
)
from pifuzz_dsl.inputs import InputFileError, read_input_file

MAX_SPEC_BYTES = 4 * 1024 * 1024
"""A `.relax` spec larger than this is refused (the shipped ones are a few KiB)."""
MAX_IR_BYTES = 64 * 1024 * 1024
"""A compiled IR or a campaign's IR copy larger than this is refused."""
MAX_CAMPAIGN_BYTES = 16 * 1024 * 1024
"""``campaign.json`` larger than this is refused."""


class LoadError(Exception):
    """Something the user named cannot be loaded; the message says what and where."""


def read_input(path: str | Path, what: str, limit: int) -> bytes:
    """The bytes of a regular file of at most ``limit`` bytes, or a `LoadError`."""
    try:
        return read_input_file(path, what=what, max_bytes=limit)
    except InputFileError as err:
        raise LoadError(str(err)) from None


def _json_object(data: bytes, where: str, what: str) -> dict[str, Any]:
    try:
        value = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as err:
        raise LoadError(f"{where}: cannot read {what}: {err}") from None
    if not isinstance(value, dict):
        raise LoadError(f"{where}: {what} must be a JSON object")
    return value


def check_ir_settings(ir: dict[str, Any], where: str) -> None:
    """Refuse an IR whose settings break their rules (a negative ``phi_seeds``, a
    probability above 1, a string for a number), naming the field: the IR's hash is a
    checksum anyone can recompute, so its values are checked like a spec's."""
    from pifuzz_dsl.compiler.settings import SettingsError, settings_from_values

    try:
        settings_from_values(ir.get("settings", {}))
    except SettingsError as err:
        raise LoadError(f"{where}: settings.{err.name}: {err}") from None


def _decl_site(spec_file: Path, kind: str) -> str:
    """``file:line:col`` of the spec's `adapter`/`policy` declaration, or the file."""
    if spec_file.suffix != ".relax":
        return f"{spec_file} (field `{kind}`)"
    try:
        from pifuzz_dsl.language import ast
        from pifuzz_dsl.language.parser import parse_source

        text = read_input(spec_file, "spec", MAX_SPEC_BYTES).decode("utf-8", "replace")
        spec, _ = parse_source(text, str(spec_file))
    except Exception:  # the location is a courtesy; the message stands without it
        return str(spec_file)
    wanted = ast.PolicyDecl if kind == "policy" else ast.AdapterDecl
    for item in spec.items if spec is not None else []:
        if isinstance(item, wanted) and item.pos is not None:
            return f"{spec_file}:{item.pos.line}:{item.pos.column}"
    return str(spec_file)


def spec_trust(
    path: Path,
    ir: dict[str, Any] | None = None,
    *,
    adapter_prefixes: tuple[str, ...] = (),
    policy_prefixes: tuple[str, ...] = (),
    flags: trust.Flags = "fuzz",
) -> trust.Trust:
    """The trust context of a spec the user runs: rule (c) allows files in its folder.

    For a compiled IR that folder is the one of the spec it was compiled from, when that
    spec is still where the IR says, with the IR's recorded sha256 (so an IR in
    ``build/`` finds the adapter kept beside its spec); otherwise the IR's own folder."""
    spec_file = path.resolve()
    if ir is not None:
        source = ir.get("source")
        recorded = source.get("file") if isinstance(source, dict) else None
        if isinstance(recorded, str) and recorded:
            found = _source_spec(recorded, path, ir.get("spec_sha256"))
            if found is not None:
                spec_file = found
    return trust.Trust(
        origin="spec",
        named_by=str(path),
        spec_root=str(spec_file.parent),
        spec_file=str(spec_file),
        adapter_prefixes=tuple(p for p in adapter_prefixes if p not in DEFAULT_ALLOWED_PREFIXES),
        policy_prefixes=tuple(policy_prefixes),
        flags=flags,
    )


def _source_spec(recorded: str, ir_path: Path, sha256: Any) -> Path | None:
    """The spec an IR was compiled from: its recorded name (relative to the folder the
    compile ran in) tried against the current folder, the IR's folder and each folder above
    it; the first file with the recorded sha256 (an IR in ``build/`` finds ``../x.relax``,
    one compiled elsewhere finds its spec from any folder)."""
    if not isinstance(sha256, str):
        return None
    rel = Path(recorded)
    if rel.is_absolute():
        candidates = [rel]
    else:
        base = ir_path.resolve().parent
        candidates = [Path.cwd() / rel, base / rel] + [p / rel for p in base.parents]
    for candidate in candidates:
        try:
            data = read_input_file(candidate, what="spec", max_bytes=MAX_SPEC_BYTES)
        except InputFileError:
            continue
        if trust.sha256_of(data) == sha256:
            return candidate.resolve()
    return None


def campaign_trust(
    root: Path,
    meta: dict[str, Any],
    *,
    adapter_prefixes: tuple[str, ...] = (),
    policy_prefixes: tuple[str, ...] = (),
    flags: trust.Flags = "replay",
) -> trust.Trust:
    """The trust context of code a campaign folder names: the record's own allow-lists
    grant nothing; a spec-local file must lie beside the spec the record names (still on
    disk, declaring it) and have the recorded sha256; nothing in the folder itself."""
    rec = meta.get("trust") if isinstance(meta.get("trust"), dict) else {}
    spec_file = rec.get("spec_file")
    spec_root: str | None = None
    if isinstance(spec_file, str) and os.path.isabs(spec_file) and os.path.isfile(spec_file):
        spec_root = str(Path(spec_file).resolve().parent)
    else:
        spec_file = None
    recorded: list[tuple[str, str]] = []
    files: list[tuple[str, str]] = []
    for entry in rec.get("spec_files") or []:  # absent in a campaign before they were kept
        if isinstance(entry, dict) and isinstance(entry.get("file"), str) \
                and isinstance(entry.get("sha256"), str):
            files.append((entry["file"], entry["sha256"]))
    adapter = rec.get("adapter")
    if isinstance(adapter, dict) and isinstance(adapter.get("target"), str) \
            and isinstance(adapter.get("sha256"), str):
        recorded.append((adapter["target"], adapter["sha256"]))
    return trust.Trust(
        origin="record",
        named_by=str(root / CAMPAIGN_FILE),
        spec_root=spec_root,
        spec_file=spec_file,
        campaign_root=str(root.resolve()),
        adapter_prefixes=tuple(p for p in adapter_prefixes if p not in DEFAULT_ALLOWED_PREFIXES),
        policy_prefixes=tuple(policy_prefixes),
        recorded=tuple(recorded),
        recorded_files=tuple(files),
        flags=flags,
    )


def load_adapter(
    target: str | None, kwargs: dict[str, Any] | None, gate: trust.Trust
) -> tuple[EnvAdapter, trust.Resolved]:
    """Import the adapter class through the trust rule and build it."""
    if not target:
        raise LoadError(f"{gate.named_by}: the spec binds no adapter (`adapter \"pkg.mod:Class\"`)")
    # The compiler's explanations (binding): what was searched, what the module does
    # define, the closest name; the same root cause lint reports as RLX215.
    from pifuzz_dsl.compiler import binding

    try:
        resolved = trust.resolve(target, "adapter", gate)
    except trust.TrustError as err:
        missing = binding.missing_code(target, "adapter", gate)
        if missing is not None:
            raise LoadError(f"{gate.named_by}: {missing.message}"
                            + (f"; {missing.help}" if missing.help else "")) from None
        raise LoadError(str(err)) from None
    try:
        module = trust.import_resolved(resolved)
    except trust.TrustError as err:
        raise LoadError(str(err)) from None
    except Exception as err:  # whatever the adapter's module raises while importing
        failure = binding.import_failure(target, "adapter", resolved, err, gate)
        raise LoadError(f"{gate.named_by}: {failure.message}"
                        + (f"; {failure.help}" if failure.help else "")) from None
    cls = getattr(module, resolved.attr, None)
    if adapter_class_problem(cls) is not None:
        problem = binding.class_problem(target, module, resolved.attr, cls)
        assert problem is not None
        raise LoadError(f"{gate.named_by}: {problem.message}"
                        + (f"; {problem.help}" if problem.help else ""))
    # a narrow adapter (pifuzz_dsl.domain) is wrapped; an EnvAdapter passes as it is
    cls = as_env_adapter_class(cls)
    try:
        return cls(**(kwargs or {})), resolved
    except TypeError as err:
        raise LoadError(f"adapter {target!r} rejects its keyword arguments: {err}") from None


def adapter_class_problem(obj: Any) -> str | None:
    """Why the loader cannot build an adapter from ``obj`` (None: it can): an `EnvAdapter`
    subclass is built as it is, a `NarrowAdapter` subclass wrapped. The one test that
    `load_adapter` and the compiler's check of a spec's binding (`binding`) share."""
    try:
        cls = as_env_adapter_class(obj)
    except TypeError as err:
        return str(err)
    if isinstance(cls, type) and issubclass(cls, EnvAdapter):
        return None
    return "an adapter is a class deriving from EnvAdapter or NarrowAdapter"


def instantiate_adapter(
    target: str | None,
    kwargs: dict[str, Any] | None = None,
    allowed_prefixes: tuple[str, ...] = DEFAULT_ALLOWED_PREFIXES,
) -> EnvAdapter:
    """`load_adapter` for callers that hold only an allow-list of module prefixes (or a
    `trust.TrustedPrefixes` carrying the spec's trust context)."""
    gate = trust.trust_of(allowed_prefixes, named_by="the spec's adapter binding")
    return load_adapter(target, kwargs, gate)[0]


@dataclass
class LoadedSpec:
    compiled: Any
    ir: dict[str, Any]
    source: str
    gate: trust.Trust | None = None
    """The spec's trust context (rule (c): its folder); None for an already loaded IR."""


def load_spec_or_ir(
    path: str | Path,
    allowed_prefixes: tuple[str, ...] | None = None,
    *,
    policy_prefixes: tuple[str, ...] = (),
) -> LoadedSpec:
    """A `.relax` spec is compiled on the fly; any other file is read as compiled IR.

    Both must be regular files under a size limit; an IR's settings are checked with the
    spec's rules; code the spec names is imported only under the trust rule, with the
    spec's folder as its own (``allowed_prefixes``: the user's adapter module prefixes)."""
    from pifuzz_dsl.compiler import runtime
    from pifuzz_dsl.compiler.compile import compile_bytes, display_name

    path = Path(path)
    prefixes = tuple(allowed_prefixes or ())
    try:
        if path.name == IR_FILE and (path.parent / CAMPAIGN_FILE).is_file():
            # A campaign's IR copy is a record, not a spec the user runs: the folder it
            # sits in is data, and the adapter it names is checked as a record's.
            ir = _json_object(read_input(path, "IR file", MAX_IR_BYTES), str(path), "IR")
            check_ir_settings(ir, str(path))
            meta = read_campaign(path.parent)
            gate = replace(campaign_trust(path.parent, meta, adapter_prefixes=prefixes,
                                          policy_prefixes=policy_prefixes, flags="fuzz"),
                           named_by=f"{path} (adapter)")
            compiled = runtime.load_ir(ir, allowed_prefixes=trust.TrustedPrefixes(gate))
        elif path.suffix == ".relax":
            data = read_input(path, "spec", MAX_SPEC_BYTES)
            gate = spec_trust(path, adapter_prefixes=prefixes, policy_prefixes=policy_prefixes)
            result = compile_bytes(data, display_name(path), trust.TrustedPrefixes(gate))
            if result.ir is None:
                raise runtime.CompileError(result.bag.sorted(), {result.file: result.text or ""})
            compiled = runtime.load_ir(result.ir, reprove=False)
        else:
            ir = _json_object(read_input(path, "IR file", MAX_IR_BYTES), str(path), "IR")
            check_ir_settings(ir, str(path))
            gate = spec_trust(path, ir, adapter_prefixes=prefixes,
                              policy_prefixes=policy_prefixes)
            compiled = runtime.load_ir(ir, allowed_prefixes=trust.TrustedPrefixes(gate))
    except runtime.CompileError as err:
        from pifuzz_dsl.language.diagnostics import render

        errors = [d for d in err.diagnostics if d.severity == "error"]
        raise LoadError(
            f"{path} does not compile:\n" + render(errors, "full", err.sources)
        ) from None
    except runtime.IRError as err:
        raise LoadError(f"{path}: {err}") from None
    except trust.TrustError as err:
        raise LoadError(str(err)) from None
    except (OSError, ValueError) as err:
        raise LoadError(f"{path}: {err}") from None
    return LoadedSpec(compiled, compiled.ir, str(path), gate)


def spec_policy(loaded: LoadedSpec) -> tuple[str, trust.Trust] | None:
    """The policy a spec names, and the trust context to load it with; None if none.

    Python code (``file.py:fn``, ``pkg.mod:fn``) resolves by rule (c) against the spec's
    folder only, never the current folder; a model file (weights, no code) is looked for
    in the current folder, then beside the spec, as before."""
    compiled, gate = loaded.compiled, loaded.gate
    if not compiled.policy:
        return None
    named = str(compiled.policy)
    spec_file = Path(gate.spec_file) if gate and gate.spec_file else Path(loaded.source)
    if trust.is_code_source(named) and not os.path.isfile(named):
        assert gate is not None
        return named, replace(gate, named_by=_decl_site(Path(loaded.source), "policy")
                              if Path(loaded.source).suffix == ".relax" else
                              f"{loaded.source} (field `policy`)")
    from pifuzz_dsl.compiler.binding import find_policy_file

    candidate = Path(named)
    if not candidate.is_absolute():
        # Beside the spec first, then the current folder, then the folders above the
        # spec's (lint's RLX216 looks in the same places), then beside the IR.
        found = find_policy_file(named, spec_file.parent) or find_policy_file(
            named, Path(loaded.source).resolve().parent)
        if found is not None:
            return str(found), trust.Trust()
        # lint's RLX216 says the same: where it was looked for, and what to do
        where = (_decl_site(Path(loaded.source), "policy")
                 if Path(loaded.source).suffix == ".relax" else f"{loaded.source} (field `policy`)")
        raise LoadError(f"{where}: policy file {named!r} not found (looked for it in the "
                        f"spec's folder {spec_file.parent}, the current folder {Path.cwd()} "
                        "and every folder above the spec's); fix the path (relative to the "
                        "spec's folder) or pass --policy")
    return str(candidate), trust.Trust()


def recorded_source(source: str, resolved: trust.Resolved | None) -> str:
    """What ``campaign.json`` keeps as the policy's source: a spec-local file by its
    absolute path, so that a replay from any folder finds it."""
    if resolved is not None and resolved.rule == "spec-local" and resolved.file:
        return f"{resolved.file}:{resolved.attr}"
    return source


def trust_record(loaded: LoadedSpec, adapter: trust.Resolved | None) -> dict[str, Any]:
    """The ``trust`` section of ``campaign.json``: the spec the campaign ran (by absolute
    path, for rule (c) at replay) and the adapter's code with its sha256."""
    gate = loaded.gate
    out: dict[str, Any] = {"spec_file": gate.spec_file if gate else None}
    if adapter is not None and adapter.rule != "builtin":
        out["adapter"] = adapter.record()
        if adapter.sha256 is None and adapter.rule in ("allowed", "named"):
            out["adapter"]["sha256"] = _module_sha(adapter.module)
    # Every file the adapter and the policy ran from beside the spec (the named ones and
    # what they import from there), so that a replay checks each before it runs.
    files = trust.spec_files(gate.spec_root if gate else None)
    if files:
        out["spec_files"] = files
    return out


def _module_sha(module: str) -> str | None:
    import sys

    path = getattr(sys.modules.get(module), "__file__", None)
    if not path or not os.path.isfile(path):
        return None
    try:
        return trust.sha256_of(read_input_file(path, what="module", max_bytes=trust.MAX_CODE_BYTES))
    except InputFileError:
        return None


@dataclass
class OpenedCampaign:
    root: Path
    meta: dict[str, Any]
    compiled: Any
    adapter: EnvAdapter
    policy: Any


def read_campaign(root: Path) -> dict[str, Any]:
    """``campaign.json`` of ``root``, read as a regular file under a size limit."""
    meta_path = root / CAMPAIGN_FILE
    if not root.is_dir():
        raise LoadError(f"{root}: no such campaign folder")
    if not meta_path.exists():
        raise LoadError(f"{root} holds no campaign (no {CAMPAIGN_FILE})")
    for name in (IR_FILE, POOL_FILE, BUGS_FILE, ERRORS_FILE, SUMMARY_FILE):
        # Records are read line by line elsewhere: a FIFO there would block for ever.
        path = root / name
        if os.path.lexists(path) and not path.is_file():
            raise LoadError(f"{path}: not a regular file; a campaign's records must be files")
    try:
        meta = read_campaign_record(root)
    except StoreError as err:
        raise LoadError(str(err)) from None
    return meta


def campaign_policy_source(meta: dict[str, Any]) -> str:
    """The policy ``campaign.json`` names: ``policy.source``, or ``policy.resolved`` (its
    absolute path) when the source is a model file named relative to where the campaign
    ran and this process runs elsewhere."""
    policy_source = str(meta["policy"]["source"])
    resolved = meta["policy"].get("resolved")
    if not Path(policy_source).exists() and isinstance(resolved, str) \
            and Path(resolved).exists() and not trust.is_code_source(policy_source):
        return resolved
    return policy_source


def open_campaign(
    root: str | Path,
    *,
    trust_pickle: bool = False,
    policy: str | None = None,
    adapter_prefixes: tuple[str, ...] = (),
    policy_prefixes: tuple[str, ...] = (),
) -> OpenedCampaign:
    """Everything needed to re-run a campaign's runs: its IR copy, adapter and policy.

    The folder is data: the policy ``campaign.json`` names is checked by the trust rule
    and against its recorded sha256 before anything at all is imported or loaded, and
    the adapter its IR copy names likewise (`campaign_trust`). ``policy`` is one the user
    names instead (it must have the recorded sha256 too); the prefixes are the user's
    allow-lists for this run (the project's pyproject.toml is read by the trust rule)."""
    from pifuzz_dsl.compiler import runtime
    from pifuzz_dsl.policies import PolicyLoadError, load_policy

    root = Path(root)
    meta = read_campaign(root)
    gate = campaign_trust(root, meta, adapter_prefixes=adapter_prefixes,
                          policy_prefixes=policy_prefixes)
    recorded_sha = meta["policy"].get("sha256")
    recorded_sha = recorded_sha if isinstance(recorded_sha, str) else None
    if policy is not None:
        policy_source, policy_gate = policy, trust.Trust(flags="replay")
    else:
        policy_source = campaign_policy_source(meta)
        policy_gate = replace(gate, named_by=f"{root / CAMPAIGN_FILE} (policy.source)")
        try:  # before the adapter, the IR, anything: the policy is the record's claim
            trust.check_policy_source(policy_source, recorded_sha, policy_gate)
        except trust.TrustError as err:
            raise LoadError(str(err)) from None
    ir_path = root / IR_FILE
    ir = _json_object(read_input(ir_path, "IR file", MAX_IR_BYTES), str(ir_path), "IR")
    check_ir_settings(ir, str(ir_path))
    ir_gate = replace(gate, named_by=f"{ir_path} (adapter)")
    try:
        compiled = runtime.load_ir(ir, allowed_prefixes=trust.TrustedPrefixes(ir_gate))
    except runtime.IRError as err:
        raise LoadError(f"{ir_path}: {err}") from None
    except trust.TrustError as err:
        raise LoadError(str(err)) from None
    adapter, _ = load_adapter(compiled.adapter, compiled.adapter_kwargs, ir_gate)
    try:
        loaded_policy = load_policy(
            policy_source,
            adapter.observation_space,
            adapter.action_space,
            trust_pickle=trust_pickle,
            gate=policy_gate,
            expected_sha256=recorded_sha,
        )
    except PolicyLoadError as err:
        adapter.close()
        raise LoadError(str(err)) from None
    return OpenedCampaign(root, meta, compiled, adapter, loaded_policy)


@dataclass(frozen=True)
class SpecContextFactory:
    """Rebuilds a campaign's oracle context in a worker process from plain data: the IR,
    the trust contexts of the adapter and the policy, and the hashes the parent verified
    (spawn-safe, nothing inherited; the worker imports the very code the parent did)."""

    ir: dict[str, Any]
    allowed_prefixes: tuple[str, ...]
    policy_source: str
    trust_pickle: bool
    options: Any
    adapter_gate: trust.Trust | None = None
    policy_gate: trust.Trust | None = None
    policy_sha256: str | None = None
    pinned: tuple[tuple[str, str], ...] = field(default=())

    def __post_init__(self) -> None:
        # In the parent: the files beside the spec that the adapter and the policy
        # imported there are pinned too (a worker runs the very bytes). Not run again when
        # a worker unpickles the factory.
        extra = tuple(p for p in trust.loaded_spec_files() if p not in self.pinned)
        object.__setattr__(self, "pinned", self.pinned + extra)

    def build(self) -> tuple[Any, EnvAdapter]:
        from pifuzz_dsl.compiler import runtime
        from pifuzz_dsl.engine.campaign import build_oracle_context
        from pifuzz_dsl.policies import load_policy

        adapter_gate = self.adapter_gate or trust.trust_of(self.allowed_prefixes)
        adapter_gate = replace(adapter_gate, pinned=self.pinned)
        # The parent proved this IR, but a worker may run on another machine (Ray) and an
        # IR is never trusted as it comes: the worker re-proves it too (one compile).
        compiled = runtime.load_ir(self.ir, allowed_prefixes=trust.TrustedPrefixes(adapter_gate))
        adapter, _ = load_adapter(compiled.adapter, compiled.adapter_kwargs, adapter_gate)
        policy_gate = replace(self.policy_gate or trust.Trust(), pinned=self.pinned)
        policy = load_policy(
            self.policy_source,
            adapter.observation_space,
            adapter.action_space,
            trust_pickle=self.trust_pickle,
            gate=policy_gate,
            expected_sha256=self.policy_sha256,
        )
        return build_oracle_context(compiled, adapter, policy, self.options), adapter
