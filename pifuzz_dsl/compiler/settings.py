"""Fuzzer and oracle settings (paper names), their defaults and their checks.

Defaults are the paper's where it gives one (INC_PROB 0.8, POL_PROB 0.2, ORACLE_BUDGET
500, 30 seeds for P_φ). ``alpha`` and ``confirm_seeds`` are not the paper's: they
configure MMBugSound, the oracle with a stated confidence (docs/oracles.md).
DIV_THRESH and WALK_LENGTH are domain-specific; absent, they
default to ``DEFAULT_DIV_THRESH``/``DEFAULT_WALK_LENGTH`` and lint warns (RLX603).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from pydantic import BaseModel, ConfigDict

from pifuzz_dsl.language import ast
from pifuzz_dsl.language.diagnostics import DiagnosticBag

DEFAULT_DIV_THRESH = 1.0
DEFAULT_WALK_LENGTH = 3


class Settings(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")
    inc_prob: float = 0.8
    pol_prob: float = 0.2
    div_thresh: float = DEFAULT_DIV_THRESH
    walk_length: int = DEFAULT_WALK_LENGTH
    oracle_budget: int = 500
    phi_seeds: int = 30
    truncation: Literal["failure", "success"] = "success"
    max_steps: int | None = None
    alpha: float = 0.05
    """Significance level of MMBugSound's one-sided exact test (its false-report rate)."""
    confirm_seeds: int = 100
    """Fresh seeds on which MMBugSound confirms its selected witness."""
    compose: int = 1
    """Longest chain of operations an oracle candidate may be (1: one operation, the
    paper's; engine/candidates.py)."""
    candidates: Literal["sampled", "distinct"] = "sampled"
    """``distinct``: a candidate that repeats an earlier one of its stream is drawn again
    instead of spending budget, and a space smaller than the budget is enumerated once
    (always so when ``compose`` > 1)."""

    action_tolerance: float = 0.0
    """RuleSeedBug's "different first action": actions whose components all differ by at
    most this count as the same (continuous actions; 0, the default, compares exactly)."""

    @property
    def distinct_candidates(self) -> bool:
        return self.candidates == "distinct" or self.compose > 1


OMITTED_AT_DEFAULT = ("compose", "candidates", "action_tolerance")
"""Settings an IR holds only when a spec sets them to something else than the default:
IRs compiled before they existed hash as they did, and mean the same."""


def settings_json(settings: Settings) -> dict[str, object]:
    """The IR's ``settings`` table: every setting, less those of ``OMITTED_AT_DEFAULT``
    that keep their defaults."""
    out = settings.model_dump()
    for name in OMITTED_AT_DEFAULT:
        if out.get(name) == Settings.model_fields[name].default:
            del out[name]
    return out


@dataclass(frozen=True)
class _Rule:
    kind: Literal["prob", "open_prob", "float", "int", "choice"]
    lo: float = 0.0
    hi: float = float("inf")
    choices: tuple[str, ...] = ()
    warn_absent: bool = False
    doc: str = ""


RULES: dict[str, _Rule] = {
    "inc_prob": _Rule("prob", 0.0, 1.0, doc="INC_PROB: probability of mutating a pool state"),
    "pol_prob": _Rule("prob", 0.0, 1.0, doc="POL_PROB: probability of a policy-informed step"),
    "div_thresh": _Rule("float", 0.0, 1e9, warn_absent=True,
                        doc="DIV_THRESH: minimum Euclidean distance to the pool"),
    "walk_length": _Rule("int", 1, 10_000, warn_absent=True,
                         doc="WALK_LENGTH: steps of a mutation walk"),
    "oracle_budget": _Rule("int", 1, 10_000_000, doc="ORACLE_BUDGET: samples per pool state"),
    "phi_seeds": _Rule("int", 1, 100_000, doc="seeds used to estimate P_φ"),
    "truncation": _Rule("choice", choices=("failure", "success"),
                        doc="how a time-limit cut-off counts"),
    "max_steps": _Rule("int", 1, 100_000_000, doc="episode horizon (else the adapter's)"),
    "alpha": _Rule("open_prob", 0.0, 1.0,
                   doc="significance level of MMBugSound's confirmation test, in (0, 1)"),
    "confirm_seeds": _Rule("int", 1, 100_000,
                           doc="fresh seeds on which MMBugSound confirms a witness"),
    "compose": _Rule("int", 1, 8, doc="longest chain of operations an oracle candidate is"),
    "candidates": _Rule("choice", choices=("sampled", "distinct"),
                        doc="`distinct`: no candidate of a stream is drawn twice"),
    "action_tolerance": _Rule("float", 0.0, 1e9,
                              doc="RuleSeedBug: largest component difference of two "
                                  "actions that still counts as the same action"),
}


def check_settings(blocks: list[ast.FuzzBlock], bag: DiagnosticBag) -> Settings:
    """Validate the `fuzz` block(s) and return the effective settings (bad values dropped)."""
    values: dict[str, object] = {}
    seen: dict[str, ast.Setting] = {}
    for block in blocks:
        for s in block.settings:
            rule = RULES.get(s.name)
            if rule is None:
                near = _nearest(s.name)
                bag.error("RLX602", f"unknown setting `{s.name}`", s.pos,
                          help=f"did you mean `{near}`?" if near else
                          f"settings are: {', '.join(RULES)}")
                continue
            if s.name in seen:
                bag.error("RLX604", f"setting `{s.name}` is given twice", s.pos,
                          help=f"first given at line {seen[s.name].pos.line}"
                          if seen[s.name].pos else None)
                continue
            seen[s.name] = s
            value = _check_value(s, rule, bag)
            if value is not None:
                values[s.name] = value
    for name, rule in RULES.items():
        if rule.warn_absent and name not in seen:
            anchor = blocks[0].pos if blocks else None
            default = Settings.model_fields[name].default
            bag.warning("RLX603", f"`{name}` is not set; using the default {default}", anchor,
                        help=f"{rule.doc}; it is domain-specific, so set it explicitly")
    return Settings(**values)


def _check_value(s: ast.Setting, rule: _Rule, bag: DiagnosticBag) -> object | None:
    v = s.value
    if rule.kind == "choice":
        word = v.name if isinstance(v, ast.Ident) else v.value if isinstance(v, ast.Str) else None
        if word not in rule.choices:
            bag.error("RLX605", f"`{s.name}` must be one of {', '.join(rule.choices)}", v.pos)
            return None
        return word
    if not isinstance(v, ast.Num):
        bag.error("RLX605", f"`{s.name}` needs a number", v.pos, help=rule.doc)
        return None
    if rule.kind == "int" and v.is_float:
        bag.error("RLX605", f"`{s.name}` needs an integer, not {v.value}", v.pos, help=rule.doc)
        return None
    if rule.kind == "open_prob":
        # A level of 0 never reports and 1 always does: both defeat the test.
        if not (rule.lo < v.value < rule.hi):
            bag.error("RLX601", f"`{s.name}` = {v.value} is out of range "
                      f"({rule.lo:g}, {rule.hi:g})", v.pos, help=rule.doc)
            return None
        return float(v.value)
    if not (rule.lo <= v.value <= rule.hi):
        hi = "∞" if rule.hi == float("inf") else f"{rule.hi:g}"
        bag.error("RLX601", f"`{s.name}` = {v.value} is out of range [{rule.lo:g}, {hi}]",
                  v.pos, help=rule.doc)
        return None
    return int(v.value) if rule.kind == "int" else float(v.value)


def _nearest(name: str) -> str | None:
    import difflib

    match = difflib.get_close_matches(name, list(RULES), n=1)
    return match[0] if match else None


class SettingsError(ValueError):
    """A settings table from outside the compiler (an IR, a campaign record) holds a value
    its rule refuses; ``str(err)`` names the field, the value and the allowed range."""

    def __init__(self, name: str, message: str) -> None:
        super().__init__(message)
        self.name = name


def settings_from_values(values: object) -> Settings:
    """Check a settings table read from JSON with the same rules as a spec's `fuzz` block.

    The compiler checks a spec's settings as it reads them (``check_settings``); an IR is
    a JSON file anyone can edit (and re-hash), so its table is checked again here before
    any value reaches the fuzzer: types (a JSON ``true`` is not an integer, ``2.5`` is not
    one either), ranges, choices and unknown names, each refused with its field named."""
    if not isinstance(values, dict):
        raise SettingsError("settings", "`settings` must be a JSON object of named values")
    checked: dict[str, object] = {}
    for name, value in values.items():
        rule = RULES.get(str(name))
        if rule is None:
            near = _nearest(str(name))
            hint = f" (did you mean `{near}`?)" if near else f"; settings are: {', '.join(RULES)}"
            raise SettingsError(str(name), f"unknown setting `{name}`{hint}")
        checked[name] = _checked_json_value(name, value, rule)
    return Settings(**checked)


def _checked_json_value(name: str, value: object, rule: _Rule) -> object:
    if name == "max_steps" and value is None:
        return None  # the adapter's horizon
    if rule.kind == "choice":
        if value not in rule.choices:
            raise SettingsError(name, f"`{name}` = {value!r} must be one of "
                                f"{', '.join(rule.choices)} ({rule.doc})")
        return value
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise SettingsError(name, f"`{name}` = {value!r} is not a number ({rule.doc})")
    if rule.kind == "int" and not isinstance(value, int):
        raise SettingsError(name, f"`{name}` = {value!r} must be an integer ({rule.doc})")
    if value != value or value in (float("inf"), float("-inf")):
        raise SettingsError(name, f"`{name}` = {value!r} is not a finite number ({rule.doc})")
    if rule.kind == "open_prob":
        if not rule.lo < value < rule.hi:
            raise SettingsError(name, f"`{name}` = {value!r} is out of range "
                                f"({rule.lo:g}, {rule.hi:g}) ({rule.doc})")
        return float(value)
    if not rule.lo <= value <= rule.hi:
        raise SettingsError(name, f"`{name}` = {value!r} is out of range "
                            f"[{_bound(rule.lo)}, {_bound(rule.hi)}] ({rule.doc})")
    return int(value) if rule.kind == "int" else float(value)


def _bound(x: float) -> str:
    """``10,000,000`` rather than ``1e+07``: a stated maximum should read as one."""
    if x == float("inf"):
        return "∞"
    return f"{int(x):,}" if float(x).is_integer() else f"{x:g}"


def parse_setting_overrides(pairs: list[str]) -> dict[str, object]:
    """``NAME=VALUE`` strings from the command line (``pifuzz fuzz --set``), checked with
    the rules a spec's `fuzz` block is checked with, so an override can never hold a value
    the spec itself could not. A value is read as an integer, else a number, else a word
    (``truncation=failure``); a ``ValueError`` names the pair and the rule it breaks."""
    values: dict[str, object] = {}
    for pair in pairs:
        name, sep, text = pair.partition("=")
        name, text = name.strip(), text.strip()
        if not sep or not name or not text:
            raise ValueError(f"--set {pair!r}: write NAME=VALUE, e.g. --set pol_prob=0")
        if name in values:
            raise ValueError(f"--set {name}: given twice")
        value: object
        try:
            value = int(text)
        except ValueError:
            try:
                value = float(text)
            except ValueError:
                value = text
        rule = RULES.get(name)
        if rule is not None and rule.kind != "int" and isinstance(value, int):
            value = float(value)  # `--set pol_prob=0` means 0.0
        try:
            settings_from_values({name: value})
        except SettingsError as err:
            raise ValueError(f"--set {pair}: {err}") from None
        values[name] = value
    return values
