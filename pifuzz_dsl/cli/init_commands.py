"""`pifuzz init NAME --env ENV_ID`: a starting spec and adapter for a gymnasium env.

A new user's first hour went into the boilerplate around the two things only they know
(what a state's layout is, and what makes it harder). ``init`` writes that boilerplate
for the generic adapter (`pifuzz_dsl.domain.gym_adapter.GymAdapter`): ``NAME.relax``,
``adapter.py`` and a placeholder ``policy.py`` in ``--out`` (default ``./NAME``). It
reads what it can from the env itself -- the spaces, the registered time limit, the
state a toy-text env keeps in ``s`` or a classic-control env in ``state`` (declared
read-only: a result of the episode) -- checks that the env replays (the generic adapter
restores a state by replaying ``reset(seed)`` and the actions), and leaves TODO comments
where the user must say what "harder" means. The files it writes pass ``pifuzz lint``
and ``pifuzz check-adapter`` as they are.

Exit status 0, or 2 on a user's mistake (a name that is no identifier, an env id
gymnasium does not know, an env that cannot be built, files that exist already): one
line on stderr, no traceback.
"""

from __future__ import annotations

import importlib.resources
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from string import Template
from typing import Annotated, Any

import typer

NAME_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
MAX_FIELDS = 32
"""A ``state`` vector longer than this is not spelled out field by field."""
WIDE = 1e6
"""Bound used for a state number whose observation bound is infinite or unknown."""
REPLAY_STEPS = 30
"""Random steps of the replay check."""
DEFAULT_MAX_STEPS = 200
"""Horizon written for an env that registers no time limit."""

KNOWN_TERMINATED: dict[str, str] = {
    "CartPole": "failure",
    "Acrobot": "success",
    "MountainCar": "success",
    "MountainCarContinuous": "success",
    "CliffWalking": "success",
    "Taxi": "success",
}
"""What ``terminated`` means for a few well-known envs (by name without version); every
other env gets ``"success if reward > 0"`` and the TODO says to check it."""


class InitError(Exception):
    """A user's mistake: the message is printed as it is, with exit status 2."""


@dataclass
class EnvFacts:
    """What ``init`` learned from the env, in the form the templates need."""

    env_id: str
    state_lines: list[str] = field(default_factory=list)
    """The spec's ``state`` block entries."""
    schema_lines: list[str] = field(default_factory=list)
    """The adapter's schema entries (Python source)."""
    read_lines: list[str] = field(default_factory=list)
    """The entries of the dict ``read`` returns (Python source)."""
    schema_types: set[str] = field(default_factory=set)
    terminated: str = "success if reward > 0"
    max_steps: int | None = None
    action: str = "0"
    div_thresh: str = "1.0"
    notes: list[str] = field(default_factory=list)
    """Warnings to print (e.g. the env did not replay)."""


def _bound(x: float, up: bool) -> str:
    """A short float literal at or beyond ``x`` (outward: up for an upper bound), so that
    a float32 space bound such as 4.800000190734863 reads 4.8001; ``WIDE`` for an
    infinite or huge one."""
    if not math.isfinite(x) or abs(x) > WIDE:
        x = math.copysign(WIDE, x)
    rounded = round((math.ceil if up else math.floor)(x * 1e4) / 1e4, 4)
    return repr(float(rounded))


def _class_name(name: str) -> str:
    """``frozen_lake`` -> ``FrozenLakeAdapter``; a name whose words start with a digit
    (``_0``) gets a ``Domain`` prefix, so the result is always a Python identifier."""
    camel = "".join(p[:1].upper() + p[1:] for p in name.split("_") if p)
    if not camel[:1].isalpha():
        camel = "Domain" + camel
    return camel + "Adapter"


def _replays(env: Any, action_space: Any) -> bool:
    """Do ``reset(seed)`` and the same actions give the same observations twice? The
    generic adapter restores every state this way."""
    import numpy as np

    def run() -> list[bytes]:
        rng = np.random.default_rng(0)
        obs, _ = env.reset(seed=12345)
        seen = [np.asarray(obs, dtype=object if isinstance(obs, tuple) else None).tobytes()]
        for _ in range(REPLAY_STEPS):
            action = _sample(action_space, rng)
            obs, _, terminated, truncated, _ = env.step(action)
            seen.append(np.asarray(obs, dtype=object if isinstance(obs, tuple) else None)
                        .tobytes())
            if terminated or truncated:
                break
        return seen

    return run() == run()


def _sample(space: Any, rng: Any) -> Any:
    import gymnasium as gym

    if isinstance(space, gym.spaces.Discrete):
        return int(space.start + rng.integers(space.n))
    return rng.uniform(space.low, space.high).astype(space.dtype)


def inspect_env(env_id: str) -> EnvFacts:
    """Build ``env_id`` once and read what the templates need (``InitError`` if it
    cannot be built or its spaces are ones pifuzz cannot drive)."""
    import gymnasium as gym
    import numpy as np

    try:
        spec = gym.spec(env_id)
    except gym.error.Error as err:
        raise InitError(f"--env {env_id}: {err}") from None
    try:
        env = gym.make(env_id)
    except Exception as err:  # a missing optional dependency, a bad registration
        raise InitError(f"--env {env_id}: gymnasium cannot build it: "
                        f"{type(err).__name__}: {err}") from None
    try:
        facts = EnvFacts(env_id=env_id, max_steps=spec.max_episode_steps)
        facts.terminated = KNOWN_TERMINATED.get(spec.name, facts.terminated)
        act = env.action_space
        if isinstance(act, gym.spaces.Discrete):
            facts.action = str(int(act.start))
        elif isinstance(act, gym.spaces.Box):
            middle = (np.clip(act.low, -WIDE, WIDE) + np.clip(act.high, -WIDE, WIDE)) / 2
            facts.action = repr([float(x) for x in middle.ravel()])
        else:
            raise InitError(f"--env {env_id}: its action space {act} is neither Discrete "
                            "nor Box, the spaces pifuzz can sample actions from")
        env.reset(seed=0)
        _state_entries(facts, env.unwrapped, env.observation_space)
        if not _replays(env, act):
            facts.notes.append(
                f"{env_id} does not replay: reset(seed) and the same actions gave different "
                "observations; the generic adapter restores states by replay, so "
                "check-adapter will fail (docs/adapters.md: write a NarrowAdapter)")
        return facts
    finally:
        env.close()


def _state_entries(facts: EnvFacts, raw: Any, obs_space: Any) -> None:
    """The read-only ``agent`` record from the env's own state: ``s`` (toy-text) or
    ``state`` (classic control); none found leaves a TODO."""
    import gymnasium as gym
    import numpy as np

    s = getattr(raw, "s", None)
    if isinstance(s, (int, np.integer)) and not isinstance(s, bool) \
            and isinstance(obs_space, gym.spaces.Discrete):
        lo, hi = int(obs_space.start), int(obs_space.start + obs_space.n - 1)
        facts.state_lines.append(f"  agent: {{ s: int in {lo}..{hi} }}  # read-only: env.s")
        facts.schema_lines += [
            '        "agent": RecordType(readonly=True, fields={',
            f'            "s": IntType(lo={lo}, hi={hi})}}),  # the env\'s state index',
        ]
        facts.read_lines.append('            "agent": {"s": int(env.s)},')
        facts.schema_types |= {"IntType", "RecordType"}
        return
    state = getattr(raw, "state", None)
    try:
        vector = np.asarray(state, dtype=np.float64).ravel() if state is not None else None
    except (TypeError, ValueError):
        vector = None
    if vector is not None and 0 < vector.size <= MAX_FIELDS:
        box = isinstance(obs_space, gym.spaces.Box) and obs_space.shape == vector.shape
        entries, schema = [], []
        for i in range(vector.size):
            lo = _bound(float(obs_space.low[i]) if box else -WIDE, up=False)
            hi = _bound(float(obs_space.high[i]) if box else WIDE, up=True)
            entries.append(f"x{i}: float in {lo}..{hi}")
            schema.append(f'"x{i}": FloatType(lo={lo}, hi={hi})')
        facts.state_lines.append("  agent: {  # read-only in adapter.py: env.state")
        facts.state_lines += [f"    {e}," for e in entries[:-1]] + [f"    {entries[-1]}", "  }"]
        facts.schema_lines.append('        "agent": RecordType(readonly=True, fields={')
        facts.schema_lines += [f"            {e}," for e in schema]
        facts.schema_lines.append("        }),  # env.state, the env's own state vector")
        facts.read_lines.append(
            '            "agent": {f"x{i}": float(v) for i, v in enumerate(env.state)},')
        facts.schema_types |= {"FloatType", "RecordType"}
        facts.div_thresh = "0.1"
        return
    facts.state_lines.append(
        "  # TODO: the env keeps no `s` or `state` pifuzz could read: declare what a state "
        "is here")
    facts.schema_lines.append("        # TODO: the env's own state, read-only, e.g.")
    facts.schema_lines.append('        # "agent": RecordType(readonly=True, fields={"x": '
                              "FloatType(lo=0.0, hi=1.0)}),")
    facts.read_lines.append("            # TODO: the env's own state, e.g. "
                            '"agent": {"x": float(env.x)},')


def _template(name: str) -> Template:
    text = importlib.resources.files("pifuzz_dsl.templates").joinpath("gym", name).read_text(
        encoding="utf-8")
    return Template(text)


def render_files(name: str, facts: EnvFacts) -> dict[str, str]:
    """The files ``init`` writes, by name, for a domain ``name`` and what the env showed."""
    class_name = _class_name(name)
    max_steps_line = "" if facts.max_steps is not None else (
        f"    max_steps = {DEFAULT_MAX_STEPS}  # TODO: the env registers no time limit\n")
    values = {
        "name": name,
        "env_id": facts.env_id,
        "class_name": class_name,
        "state_lines": "\n".join(facts.state_lines),
        "schema_lines": "\n".join(facts.schema_lines),
        "schema_imports": ", ".join(sorted(facts.schema_types | {"StateSchema"})),
        "read_lines": "\n".join(facts.read_lines),
        "terminated": facts.terminated,
        "max_steps_line": max_steps_line,
        "max_steps": str(facts.max_steps or DEFAULT_MAX_STEPS),
        "div_thresh": facts.div_thresh,
        "action": facts.action,
    }
    return {
        f"{name}.relax": _template("spec.relax.tmpl").substitute(values),
        "adapter.py": _template("adapter.py.tmpl").substitute(values),
        "policy.py": _template("policy.py.tmpl").substitute(values),
    }


def write_domain(name: str, env_id: str, out: Path, force: bool = False) -> list[Path]:
    """Check the arguments, inspect the env and write the files (``InitError`` for a
    user's mistake). Nothing is written unless every file can be."""
    if not NAME_RE.fullmatch(name):
        raise InitError(f"NAME {name!r}: a domain name is a letter or _ followed by letters, "
                        "digits and _ (it becomes the spec's `domain`)")
    if out.exists() and not out.is_dir():
        raise InitError(f"--out {out}: is a file, not a folder")
    facts = inspect_env(env_id)
    files = render_files(name, facts)
    paths = [out / f for f in files]
    existing = [str(p) for p in paths if p.exists()]
    if existing and not force:
        raise InitError(f"{', '.join(existing)} exist(s) already; pass --force to overwrite")
    try:
        out.mkdir(parents=True, exist_ok=True)
        for path, text in zip(paths, files.values(), strict=True):
            path.write_text(text, encoding="utf-8")
    except OSError as err:
        raise InitError(f"--out {out}: cannot write: {err.strerror or err}") from None
    for note in facts.notes:
        typer.echo(f"warning: {note}", err=True)
    return paths


def init(
    name: Annotated[str, typer.Argument(help="The domain's name (the spec's `domain`).")],
    env: Annotated[str, typer.Option("--env", help="A registered gymnasium env id, e.g. "
                                     "FrozenLake-v1.")],
    out: Annotated[Path | None, typer.Option("--out", help="The folder to write to "
                                             "(default: ./NAME).")] = None,
    force: Annotated[bool, typer.Option("--force", help="Overwrite files that exist.")] = False,
) -> None:
    """Write a starting spec, adapter.py and a placeholder policy for a gymnasium env.

    The adapter uses pifuzz's generic gymnasium adapter (restore by replay); the spec
    lints and the adapter passes `pifuzz check-adapter` as written. TODO comments mark
    what you must add: the layout your operations change, what makes a state harder,
    and the operations themselves (docs/adapters.md).
    """
    folder = out if out is not None else Path(name)
    try:
        paths = write_domain(name, env, folder, force)
    except InitError as err:
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(2) from None
    spec = paths[0]
    typer.echo(f"wrote {', '.join(str(p) for p in paths)}")
    typer.echo(f"next: fill in the TODOs, then  pifuzz lint --strict {spec};  "
               f"pifuzz check-adapter {spec};  pifuzz fuzz {spec} --out runs/{name} "
               "--time-limit 60")


def register(app: typer.Typer) -> None:
    """Add this module's command to ``app``."""
    app.command("init")(init)
