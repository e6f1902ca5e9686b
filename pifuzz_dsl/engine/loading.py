"""Turning what the user names (a spec or IR, a policy, a campaign folder) into objects.

Every failure here is a user's mistake or a bad file, so every failure is a
``LoadError`` with a one-line message; the CLI prints it and exits with status 2.
The adapter class is imported only from a module path that looks like a dotted name
and starts with an allowed prefix (``envs.`` unless the user allows more): a spec is
data and cannot make pifuzz import arbitrary code.
"""

from __future__ import annotations

import importlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pifuzz_dsl.compiler.binding import DEFAULT_ALLOWED_PREFIXES, split_target
from pifuzz_dsl.engine.adapter import EnvAdapter
from pifuzz_dsl.engine.store import CAMPAIGN_FILE, IR_FILE, StoreError


class LoadError(Exception):
    """Something the user named cannot be loaded; the message says what and where."""


def _allowed(module: str, prefixes: tuple[str, ...]) -> bool:
    return any(module == p.rstrip(".") or module.startswith(p) for p in prefixes)


def instantiate_adapter(
    target: str,
    kwargs: dict[str, Any] | None = None,
    allowed_prefixes: tuple[str, ...] = DEFAULT_ALLOWED_PREFIXES,
) -> EnvAdapter:
    parts = split_target(target)
    if parts is None:
        raise LoadError(f"adapter {target!r} is not of the form 'package.module:ClassName'")
    module_name, class_name = parts
    if not _allowed(module_name, allowed_prefixes):
        raise LoadError(
            f"adapter module {module_name!r} is not in the allowed prefixes "
            f"({', '.join(allowed_prefixes)}); pass --allow-adapter-module to trust it"
        )
    try:
        module = importlib.import_module(module_name)
    except ImportError as err:
        raise LoadError(f"cannot import adapter module {module_name!r}: {err}") from None
    cls = getattr(module, class_name, None)
    if not (isinstance(cls, type) and issubclass(cls, EnvAdapter)):
        raise LoadError(f"{target!r} is not an EnvAdapter class")
    try:
        return cls(**(kwargs or {}))
    except TypeError as err:
        raise LoadError(f"adapter {target!r} rejects its keyword arguments: {err}") from None


@dataclass
class LoadedSpec:
    compiled: Any
    ir: dict[str, Any]
    source: str


def load_spec_or_ir(
    path: str | Path, allowed_prefixes: tuple[str, ...] | None = None
) -> LoadedSpec:
    """A `.relax` spec is compiled on the fly; a `.json` file is read as compiled IR."""
    from pifuzz_dsl.compiler import runtime

    path = Path(path)
    if not path.exists():
        raise LoadError(f"{path}: no such file")
    try:
        if path.suffix == ".relax":
            kwargs = {"allowed_prefixes": allowed_prefixes} if allowed_prefixes else {}
            compiled = runtime.compile_file(path, **kwargs)
        else:
            compiled = runtime.load_ir(path)
    except runtime.CompileError as err:
        from pifuzz_dsl.language.diagnostics import render

        errors = [d for d in err.diagnostics if d.severity == "error"]
        raise LoadError(
            f"{path} does not compile:\n" + render(errors, "full", err.sources)
        ) from None
    except runtime.IRError as err:
        raise LoadError(f"{path}: {err}") from None
    except (OSError, ValueError) as err:
        raise LoadError(f"{path}: {err}") from None
    return LoadedSpec(compiled, compiled.ir, str(path))


@dataclass
class OpenedCampaign:
    root: Path
    meta: dict[str, Any]
    compiled: Any
    adapter: EnvAdapter
    policy: Any


def open_campaign(root: str | Path, *, trust_pickle: bool = False) -> OpenedCampaign:
    """Everything needed to re-run a campaign's runs: its IR copy, adapter and policy."""
    from pifuzz_dsl.compiler import runtime
    from pifuzz_dsl.policies import PolicyLoadError, load_policy

    root = Path(root)
    meta_path = root / CAMPAIGN_FILE
    if not meta_path.exists():
        raise LoadError(f"{root} holds no campaign (no {CAMPAIGN_FILE})")
    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
        compiled = runtime.load_ir(root / IR_FILE)
    except (OSError, json.JSONDecodeError, StoreError) as err:
        raise LoadError(f"{root}: unreadable campaign ({err})") from None
    except runtime.IRError as err:
        raise LoadError(f"{root / IR_FILE}: {err}") from None
    allowed = tuple(meta.get("options", {}).get("allowed_adapter_modules") or ())
    adapter = instantiate_adapter(
        compiled.adapter, compiled.adapter_kwargs, DEFAULT_ALLOWED_PREFIXES + allowed
    )
    policy_source = meta["policy"]["source"]
    resolved = meta["policy"].get("resolved")
    if not Path(policy_source).exists() and resolved and Path(resolved).exists():
        policy_source = resolved  # recorded relative to the folder the campaign ran in
    try:
        policy = load_policy(
            policy_source,
            adapter.observation_space,
            adapter.action_space,
            trust_pickle=trust_pickle,
        )
    except PolicyLoadError as err:
        raise LoadError(str(err)) from None
    return OpenedCampaign(root, meta, compiled, adapter, policy)


@dataclass(frozen=True)
class SpecContextFactory:
    """Rebuilds a campaign's oracle context in a worker process from plain data: the IR,
    the adapter allow-list and the policy's source (spawn-safe, nothing inherited)."""

    ir: dict[str, Any]
    allowed_prefixes: tuple[str, ...]
    policy_source: str
    trust_pickle: bool
    options: Any

    def build(self) -> tuple[Any, EnvAdapter]:
        from pifuzz_dsl.compiler import runtime
        from pifuzz_dsl.engine.campaign import build_oracle_context
        from pifuzz_dsl.policies import load_policy

        compiled = runtime.load_ir(self.ir)
        adapter = instantiate_adapter(
            compiled.adapter, compiled.adapter_kwargs, self.allowed_prefixes
        )
        policy = load_policy(
            self.policy_source,
            adapter.observation_space,
            adapter.action_space,
            trust_pickle=self.trust_pickle,
        )
        return build_oracle_context(compiled, adapter, policy, self.options), adapter
