"""Campaign assembly: one builder from a typed request to a campaign ready to run.

``pifuzz fuzz``, ``pifuzz bench`` and the tests all need the same chain: load the spec (or,
to resume, the campaign folder's plan, checked against its records before anything is
imported), the adapter and the policy through the trust rule, resolve the oracles and
the options, run the preflight checks, open the store, start the executor, restore a
resumed campaign's records. The order matters (nothing is imported before the trust
checks that govern it; a second writer of a folder learns the lock holder first), so it
is written once, here. Whatever goes wrong is one ``BuildError`` whose message is what
the CLI prints (exit 2); every resource taken before the error is given back.

The builder knows no domain: what to load comes from the spec and the request.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from pifuzz_dsl import trust
from pifuzz_dsl.engine.adapter import EnvAdapter
from pifuzz_dsl.engine.campaign import (
    Campaign,
    CampaignError,
    CampaignOptions,
    campaign_metadata,
    resolve_oracles,
)
from pifuzz_dsl.engine.executors import ExecutorError, ProcessExecutor, RayExecutor
from pifuzz_dsl.engine.loading import (
    LoadedSpec,
    LoadError,
    SpecContextFactory,
    campaign_policy_source,
    campaign_trust,
    load_adapter,
    load_spec_or_ir,
    read_campaign,
    recorded_source,
    spec_policy,
    trust_record,
)
from pifuzz_dsl.engine.preflight import run_preflight
from pifuzz_dsl.engine.resume import (
    check_records,
    check_resume_inputs,
    lock_for_resume,
    plan_resume,
    read_campaign_meta,
    remember_limits,
)
from pifuzz_dsl.engine.store import CampaignLock, CampaignStore, StoreError
from pifuzz_dsl.policies import PolicyLoadError, load_policy
from pifuzz_dsl.policies.base import PolicyCallError

EXECUTORS = ("serial", "process", "ray")

_LOAD_ERRORS = (LoadError, PolicyLoadError, PolicyCallError, CampaignError, StoreError,
                trust.TrustError)


class BuildError(Exception):
    """A campaign could not be assembled; the message says why, for the user."""


@dataclass(frozen=True)
class CampaignRequest:
    """What to build. ``spec`` and ``out`` start a campaign, ``resume`` continues one
    (then ``spec`` is optional and must be the campaign's). Flag-level checks (ranges,
    names of checks, the executor's name) are the caller's; the builder checks what
    needs the spec, the folder or the code."""

    spec: Path | None = None
    out: Path | None = None
    resume: Path | None = None
    policy: str | None = None
    """A policy source; None: the spec's (or the resumed campaign's)."""
    oracles: list[str] | None = None
    """None: every oracle the adapter supports."""
    seed: int | None = None
    time_limit: float | None = None
    pool_size: int | None = None
    plain: bool = False
    alpha: float | None = None
    step_timeout: float | None = None
    preflight: bool = True
    skip_checks: frozenset[str] = frozenset()
    trust_pickle: bool = False
    adapter_prefixes: tuple[str, ...] = ()
    policy_prefixes: tuple[str, ...] = ()
    executor: str = "serial"
    workers: int = 0
    address: str | None = None
    store: bool = True
    """False: no campaign folder (``out`` is ignored): a measurement such as bench's."""
    settings_overrides: Mapping[str, Any] = field(default_factory=dict)
    """Spec settings replaced through the IR, so workers judge with them too (bench)."""
    options_extra: Mapping[str, Any] = field(default_factory=dict)
    """Further ``CampaignOptions`` fields, as given."""


@dataclass
class Inputs:
    """A loaded spec, adapter and policy, with the trust decisions they were loaded under
    (which workers must repeat)."""

    loaded: LoadedSpec
    adapter: EnvAdapter
    adapter_code: trust.Resolved | None
    adapter_gate: trust.Trust
    policy: Any
    policy_source: str
    policy_gate: trust.Trust
    policy_code: trust.Resolved | None
    adapter_prefixes: tuple[str, ...] = ()
    trust_pickle: bool = False

    @property
    def compiled(self) -> Any:
        return self.loaded.compiled


@dataclass
class BuiltCampaign:
    """A campaign ready to ``run`` and what it holds; ``close`` gives it all back."""

    campaign: Campaign
    inputs: Inputs
    options: CampaignOptions
    store: CampaignStore | None
    executor: Any
    out: Path | None

    @property
    def adapter(self) -> EnvAdapter:
        return self.inputs.adapter

    def close(self, wait: bool = True) -> None:
        if self.executor is not None:
            self.executor.close(wait=wait)
        if self.store is not None:
            self.store.close()
        self.inputs.adapter.close()


def with_settings(loaded: LoadedSpec, overrides: Mapping[str, Any]) -> LoadedSpec:
    """``loaded`` with some spec settings replaced, through the IR (re-hashed and loaded
    again), so that a worker process rebuilding from the IR judges with them too."""
    if not overrides:
        return loaded
    from pifuzz_dsl.compiler.compile import ir_hash
    from pifuzz_dsl.compiler.runtime import load_ir

    ir = {**loaded.ir, "settings": {**loaded.ir["settings"], **overrides}}
    ir["ir_hash"] = ir_hash(ir)
    return replace(loaded, compiled=load_ir(ir), ir=ir)


def choose_policy(explicit: str | None, loaded: LoadedSpec, spec_path: str
                  ) -> tuple[str, trust.Trust]:
    """The policy source and who named it: an explicit one (trusted as named) or the
    spec's."""
    if explicit:
        return explicit, trust.Trust()
    named = spec_policy(loaded)
    if named is None:
        raise LoadError(f"{spec_path}: the spec names no default policy; pass --policy PATH")
    return named


def load_inputs(loaded: LoadedSpec, policy_source: str, policy_gate: trust.Trust, *,
                adapter_prefixes: tuple[str, ...] = (), trust_pickle: bool = False,
                expected_sha: str | None = None) -> Inputs:
    """Import the adapter and load the policy (in that order: the policy needs the
    adapter's spaces), each through its trust gate. Raises the loaders' own errors."""
    compiled = loaded.compiled
    adapter_gate = loaded.gate or trust.trust_of(adapter_prefixes)
    adapter, adapter_code = load_adapter(compiled.adapter, compiled.adapter_kwargs,
                                         adapter_gate)
    policy_code = None
    if trust.is_code_source(policy_source) and not Path(policy_source).is_file():
        policy_code = trust.resolve(policy_source, "policy", policy_gate, expected_sha)
        expected_sha = policy_code.sha256 or expected_sha
    policy = load_policy(policy_source, adapter.observation_space, adapter.action_space,
                         trust_pickle=trust_pickle, gate=policy_gate,
                         expected_sha256=expected_sha)
    return Inputs(loaded, adapter, adapter_code, adapter_gate, policy, policy_source,
                  policy_gate, policy_code, adapter_prefixes, trust_pickle)


def load_spec_inputs(spec: Path, policy: str | None = None, *,
                     settings_overrides: Mapping[str, Any] | None = None,
                     adapter_prefixes: tuple[str, ...] = (),
                     policy_prefixes: tuple[str, ...] = (),
                     trust_pickle: bool = False) -> Inputs:
    """A spec (or IR) file with its adapter and its policy (``policy`` or the spec's)."""
    loaded = load_spec_or_ir(spec, adapter_prefixes, policy_prefixes=policy_prefixes)
    loaded = with_settings(loaded, settings_overrides or {})
    source, gate = choose_policy(policy, loaded, str(spec))
    return load_inputs(loaded, source, gate, adapter_prefixes=adapter_prefixes,
                       trust_pickle=trust_pickle)


def make_executor(inputs: Inputs, options: CampaignOptions, name: str, workers: int,
                  address: str | None = None) -> Any:
    """The executor ``name`` (None for serial) with ``workers`` workers that rebuild the
    campaign's context from the IR and check the bytes this process loaded. Raises
    ``ExecutorError``."""
    if name == "serial":
        return None
    policy_source = inputs.policy_source
    if Path(policy_source).exists():  # workers (Ray's too) may run in another folder
        policy_source = str(Path(policy_source).resolve())
    pinned = tuple((c.file, c.sha256) for c in (inputs.adapter_code, inputs.policy_code)
                   if c is not None and c.file and c.sha256)
    factory = SpecContextFactory(
        inputs.loaded.ir, inputs.adapter_prefixes, policy_source, inputs.trust_pickle,
        options, adapter_gate=inputs.adapter_gate, policy_gate=inputs.policy_gate,
        # Workers check the same bytes: a model file's hash, or the verified code's.
        policy_sha256=(inputs.policy_code.sha256 if inputs.policy_code is not None
                       else getattr(inputs.policy, "sha256", None)), pinned=pinned,
    )
    if name == "ray":
        return RayExecutor(factory, options.oracles, workers, address)
    return ProcessExecutor(factory, options.oracles, workers)


def build(request: CampaignRequest, on_note: Callable[[str], None] | None = None
          ) -> BuiltCampaign:
    """Assemble the campaign ``request`` describes. ``on_note`` hears a resumed
    campaign's notes (repairs, remembered limits) as soon as they are known. Raises
    ``BuildError``, having released the folder's lock and closed the store."""
    r = request
    if r.executor not in EXECUTORS:
        raise BuildError(f"unknown executor {r.executor!r}; choose serial, process or ray")
    records = None
    lock: CampaignLock | None = None
    plan: Any = None
    alpha, seed, plain, out = r.alpha, r.seed, r.plain, r.out
    try:
        expected_sha: str | None = None
        if r.resume is not None:
            lock = lock_for_resume(r.resume)  # first: a second writer learns the holder's pid
            # The policy campaign.json names is checked (trust rule, sha256) before any
            # spec, adapter or policy is imported or loaded.
            read_campaign(r.resume)  # a regular file under a size limit (never a FIFO)
            meta = read_campaign_meta(r.resume)
            gate = campaign_trust(r.resume, meta, adapter_prefixes=r.adapter_prefixes,
                                  policy_prefixes=r.policy_prefixes, flags="fuzz")
            recorded_sha = meta["policy"].get("sha256")
            expected_sha = recorded_sha if isinstance(recorded_sha, str) else None
            if r.policy is None:
                policy_source = campaign_policy_source(meta)  # from any working folder
                policy_gate = replace(gate, named_by=f"{gate.named_by} (policy.source)")
            else:
                policy_source, policy_gate = r.policy, trust.Trust()
            trust.check_policy_source(policy_source, expected_sha, policy_gate)
            plan = plan_resume(r.resume, r.spec, r.adapter_prefixes)
            check_records(r.resume, plan.meta, plan.loaded.compiled)  # before any work
            if alpha is None:
                alpha = plan.meta["options"].get("alpha")
            loaded, spec_name, out = plan.loaded, plan.spec_source, r.resume
        else:
            if r.spec is None or (r.store and r.out is None):
                raise BuildError("give a spec and --out FOLDER, or --resume FOLDER")
            loaded = load_spec_or_ir(r.spec, r.adapter_prefixes,
                                     policy_prefixes=r.policy_prefixes)
            loaded = with_settings(loaded, r.settings_overrides)
            spec_name = str(r.spec)
            policy_source, policy_gate = choose_policy(r.policy, loaded, spec_name)
        inputs = load_inputs(loaded, policy_source, policy_gate,
                             adapter_prefixes=r.adapter_prefixes,
                             trust_pickle=r.trust_pickle, expected_sha=expected_sha)
        oracles = resolve_oracles(r.oracles, inputs.adapter)
        if plan is not None:
            check_resume_inputs(plan.meta, inputs.policy, seed,
                                oracles if r.oracles else None, plain or None)
            oracles, seed = list(plan.meta["oracles"]), int(plan.meta["master_seed"])
            plain = not bool(plan.meta["options"].get("batched", True))
        options = CampaignOptions(
            oracles=oracles,
            master_seed=seed or 0,
            time_limit=r.time_limit,
            pool_size=r.pool_size,
            batched=not plain,
            alpha=alpha,
            step_timeout=r.step_timeout or None,
            **dict(r.options_extra),
        )
        if r.preflight:
            problems = run_preflight(inputs.compiled, inputs.adapter, inputs.policy,
                                     options.master_seed, set(r.skip_checks),
                                     step_timeout=options.step_timeout)
            if problems:
                hint = "skip a check with --skip-check NAME, or all with --no-preflight"
                raise CampaignError("; ".join(p.render() for p in problems) + f" ({hint})")
        store: CampaignStore | None = None
        if plan is not None:
            assert r.resume is not None
            store, records = CampaignStore.reopen(r.resume, lock)
            notes = [*records["notes"], *remember_limits(
                r.resume, plan.meta, options, records, r.pool_size, r.time_limit)]
            for note in notes:
                if on_note is not None:
                    on_note(note)
        elif r.store:
            assert out is not None
            meta = campaign_metadata(inputs.compiled, options, inputs.policy, spec_name,
                                     recorded_source(policy_source, inputs.policy_code))
            # Informational: a replay or resume is granted only what its own run allows.
            meta["options"]["allowed_adapter_modules"] = list(r.adapter_prefixes)
            meta["options"]["allowed_policy_modules"] = list(r.policy_prefixes)
            meta["trust"] = trust_record(loaded, inputs.adapter_code)
            store = CampaignStore.create(out, meta, loaded.ir)
    except _LOAD_ERRORS as err:
        if lock is not None:
            lock.release()
        raise BuildError(str(err)) from None
    except BuildError:
        if lock is not None:
            lock.release()
        raise

    try:
        executor = make_executor(inputs, options, r.executor, r.workers, r.address)
    except ExecutorError as err:
        if store is not None:
            store.close()
        raise BuildError(str(err)) from None
    campaign = Campaign(inputs.compiled, inputs.adapter, inputs.policy, options, store,
                        executor=executor)
    if records is not None:
        try:
            campaign.restore(records)
        except (KeyError, TypeError, ValueError, CampaignError) as err:
            if store is not None:
                store.close()
            raise BuildError(
                f"{r.resume}: cannot restore the campaign's records ({err})") from None
    return BuiltCampaign(campaign, inputs, options, store, executor, out)
