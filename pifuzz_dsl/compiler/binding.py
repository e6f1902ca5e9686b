"""Find the adapter's declared ``StateSchema`` for a spec's `adapter` binding.

A spec names its adapter as ``"module.path:ClassName"``. Only module paths that look like
dotted identifiers and start with an allowed prefix (``envs.`` by default) are imported;
nothing from the spec is ever evaluated. To keep compilation light, a binding to
``envs.<domain>.adapter`` first tries the sibling ``envs.<domain>.schema`` module's
``SCHEMA``; otherwise the class attribute ``schema`` of the imported class is used. When
the adapter cannot be imported, ``envs.<domain>.schema`` is tried; when neither exists
the caller checks the spec against its own ``state`` block (warning RLX209).
"""

from __future__ import annotations

import importlib
import re
from dataclasses import dataclass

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
    if target.count(":") != 1:
        return None
    module, cls = target.split(":")
    if not _MODULE_RE.match(module) or not _CLASS_RE.match(cls) or ".." in module:
        return None
    return module, cls


def _allowed(module: str, prefixes: tuple[str, ...]) -> bool:
    return any(module == p.rstrip(".") or module.startswith(p) for p in prefixes)


def _schema_module(module: str) -> StateSchema | None:
    try:
        mod = importlib.import_module(module)
    except ImportError:
        return None
    schema = getattr(mod, "SCHEMA", None)
    return schema if isinstance(schema, StateSchema) else None


def lookup_schema(
    target: str | None,
    domain: str | None,
    allowed_prefixes: tuple[str, ...] = DEFAULT_ALLOWED_PREFIXES,
) -> SchemaLookup:
    """Resolve the schema for ``target`` (``module:Class``) or, failing that, ``domain``."""
    tried: list[str] = []
    if target is not None:
        parts = split_target(target)
        if parts is None:
            return SchemaLookup(None, None, error=f"adapter {target!r} is not of the form "
                                "'package.module:ClassName'")
        module, cls = parts
        if not _allowed(module, allowed_prefixes):
            return SchemaLookup(None, None, error=f"adapter module {module!r} is outside the "
                                f"allowed prefixes ({', '.join(allowed_prefixes)})")
        if module.endswith(".adapter"):
            sibling = module[: -len(".adapter")] + ".schema"
            schema = _schema_module(sibling)
            if schema is not None:
                return SchemaLookup(schema, f"{sibling}:SCHEMA")
            tried.append(sibling)
        try:
            mod = importlib.import_module(module)
        except Exception as exc:
            tried.append(f"{module} ({type(exc).__name__})")
        else:
            klass = getattr(mod, cls, None)
            if isinstance(klass, StateSchema):  # a binding may name the schema itself
                return SchemaLookup(klass, f"{module}:{cls}")
            schema = getattr(klass, "schema", None) if klass is not None else None
            if isinstance(schema, StateSchema):
                return SchemaLookup(schema, f"{module}:{cls}.schema")
            tried.append(f"{module}:{cls}.schema")
    if domain is not None and _MODULE_RE.match(domain):
        fallback = f"envs.{domain}.schema"
        if _allowed(fallback, allowed_prefixes) or _allowed("envs.", allowed_prefixes):
            schema = _schema_module(fallback)
            if schema is not None:
                return SchemaLookup(schema, f"{fallback}:SCHEMA")
            tried.append(fallback)
    return SchemaLookup(None, None, note="no adapter schema found (tried "
                        + (", ".join(tried) if tried else "nothing") + ")")
