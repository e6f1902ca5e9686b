"""The replay picture: the failing run (top row) beside its succeeding witness (bottom).

Each run is re-enacted through the adapter protocol alone — ``set_state``,
``set_seed(seed)``, then ``step`` with the run's recorded actions — and
``render(get_state())`` is taken before the first step and after every step, so the
picture shows exactly the run the verdict rests on, in any domain. Up to
``MAX_FRAMES`` evenly spaced frames per row (always the first and the last).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from pifuzz_dsl.engine.adapter import EnvAdapter, Outcome, Run, State

MAX_FRAMES = 8


@dataclass
class RunToRender:
    """One row of the picture: which run of the bug record it is, and how to re-enact it."""

    role: str
    """``bug`` (the failing run) or ``witness`` (the succeeding one)."""
    state: State
    seed: int
    run: Run


@dataclass
class Frame:
    step: int
    image: np.ndarray


@dataclass
class Reenactment:
    frames: list[Frame]
    outcome: Outcome | None
    """The outcome the step-by-step replay reached (``None``: the actions ran out first)."""


def action_from_json(space: gym.Space, action: Any) -> Any:
    """A recorded (JSON) action back in the form the adapter's ``step`` takes."""
    if isinstance(space, gym.spaces.Discrete):
        return int(action)
    if isinstance(space, gym.spaces.Box):
        return np.asarray(action, dtype=space.dtype)
    return np.asarray(action)


def reenact(adapter: EnvAdapter, state: State, seed: int, actions: Sequence[Any]) -> Reenactment:
    """Every frame of the run from ``state`` under ``seed`` with the given actions."""
    adapter.set_state(state)
    adapter.set_seed(seed)
    frames = [Frame(0, adapter.render(adapter.get_state()))]
    outcome = None
    for step, action in enumerate(actions, start=1):
        result = adapter.step(action_from_json(adapter.action_space, action))
        frames.append(Frame(step, adapter.render(adapter.get_state())))
        if result.outcome is not None:
            outcome = result.outcome
            break
    if outcome is None and len(actions) >= adapter.max_steps:
        outcome = Outcome.TRUNCATED
    return Reenactment(frames, outcome)


def pick_frames(frames: list[Frame], limit: int = MAX_FRAMES) -> list[Frame]:
    """``limit`` evenly spaced frames including the first and the last."""
    if len(frames) <= limit:
        return list(frames)
    positions = np.unique(np.rint(np.linspace(0, len(frames) - 1, limit)).astype(int))
    return [frames[p] for p in positions]


def render_replay(
    adapter: EnvAdapter, rows: list[RunToRender], path: Path, title: str
) -> list[Reenactment]:
    """Write the picture to ``path`` (PNG); returns each row's re-enactment so the caller
    can tell the user when a step-by-step replay ended differently from the record."""
    if not rows:
        raise ValueError("nothing to render")
    replays = [reenact(adapter, r.state, r.seed, r.run.actions) for r in rows]
    picked = [pick_frames(rep.frames) for rep in replays]
    cols = max(len(p) for p in picked)
    height, width = picked[0][0].image.shape[:2]
    cell_w = 2.2
    cell_h = max(0.8, cell_w * height / max(width, 1)) + 0.45
    fig = Figure(figsize=(cell_w * cols + 1.2, cell_h * len(rows) + 0.7), dpi=100)
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(rows), cols, squeeze=False)
    for r, (row, frames, rep) in enumerate(zip(rows, picked, replays, strict=True)):
        outcome = rep.outcome.value if rep.outcome is not None else "unfinished"
        for c in range(cols):
            ax = axes[r][c]
            ax.set_xticks([])
            ax.set_yticks([])
            if c >= len(frames):
                ax.axis("off")
                continue
            frame = frames[c]
            ax.imshow(frame.image, interpolation="nearest", aspect="equal")
            last = frame is frames[-1]
            ax.set_title(f"step {frame.step}" + (f" · {outcome}" if last else ""), fontsize=8)
            if c == 0:
                ax.set_ylabel(f"{row.role}\n{outcome}", fontsize=9)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format="png", metadata={"Software": None})
    return replays
