"""Find the adapter's declared ``StateSchema`` for a spec's `adapter` binding.

A spec names its adapter as ``"module.path:ClassName"`` or ``"file.py:ClassName"``.
Looking the schema up imports code, so every import here goes through the trust rule
(`pifuzz_dsl.trust`, docs/security.md): pifuzz's own ``envs.`` modules, module prefixes
the user allows, and ``.py`` files beside the spec that it names by a relative path;
anything else is an RLX208 error, and nothing from the spec is ever evaluated. To keep
compilation light, a binding to ``<pkg>.adapter`` first tries the sibling
``<pkg>.schema`` module's ``SCHEMA``; otherwise the class attribute ``schema`` of the
imported class is used. When the adapter cannot be imported, ``envs.<domain>.schema`` is
tried; when neither exists the caller checks the spec against its own ``state`` block
(warning RLX209).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, replace

from pifuzz_dsl import trust
from pifuzz_dsl.schema import StateSchema

DEFAULT_ALLOWED_PREFIXES: tuple[str, ...] = ("envs.",)
_MODULE_RE = re.compile(r"^[A-Za-z_][\w.]*$")
_CLASS_RE = re.compile(r"^[A-Za-z_]\w*$")


@dataclass(frozen=True)
class SchemaLookup:
    schema: StateSchema | None
    source: str | None
    """Where the schema came from, e.g. ``envs.highway.schema:SCHEMA``."""
    error: str | None = None
    """Why the binding itself is unacceptable (an RLX208 error), if it is."""
    note: str | None = None
    """Why no schema was found (RLX209 warning), if none was."""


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
    if target is not None:
        try:
            resolved = trust.resolve(target, "adapter", gate)
        except trust.TrustError as err:
            return SchemaLookup(None, None, error=err.reason)
        sibling = _sibling_schema(target)
        if sibling is not None:
            schema = _schema_module(sibling, gate)
            if schema is not None:
                return SchemaLookup(schema, f"{sibling}:SCHEMA")
            tried.append(sibling)
        try:
            mod = trust.import_resolved(resolved)
        except Exception as exc:
            tried.append(f"{target.rsplit(':', 1)[0]} ({type(exc).__name__}: {exc})")
        else:
            klass = getattr(mod, resolved.attr, None)
            if isinstance(klass, StateSchema):  # a binding may name the schema itself
                return SchemaLookup(klass, target)
            schema = getattr(klass, "schema", None) if klass is not None else None
            if isinstance(schema, StateSchema):
                return SchemaLookup(schema, f"{target}.schema")
            tried.append(f"{target}.schema")
    if domain is not None and _MODULE_RE.match(domain) and ".." not in domain:
        fallback = f"envs.{domain}.schema"
        schema = _schema_module(fallback, gate)
        if schema is not None:
            return SchemaLookup(schema, f"{fallback}:SCHEMA")
        tried.append(fallback)
    return SchemaLookup(None, None, note="no adapter schema found (tried "
                        + (", ".join(tried) if tried else "nothing") + ")")
