"""The cross-check's Markdown report and its figure (matplotlib, no display needed).

The figure shows a few disagreeing runs side by side: the own Highway's render
(``envs/highway/render.py``) on the left, the highway-env scene on the right, drawn from
its vehicles' own polygons (``RoadObject.polygon``, so a turned ego shows turned), at the
start of the step where the runs part and at its end (highway-env: the frame of the crash).
Both panels show the same window of cells around the agent.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from envs.highway.dynamics import HighwayState, step_scalar
from envs.highway.render import CELL_PX, MARGIN, render_state
from envs.highway.schema import N_LANES, ROAD_LENGTH
from envs.highway.serialize import state_from_json
from envs.highway_env.crosscheck import CLASSES, KINDS
from envs.highway_env.transcribe import (
    DEFAULT,
    OUTCOMES,
    HighwayEnvScene,
    Transcription,
)

FIGURE_FILE = "crosscheck.png"
WINDOW_BEHIND = 12
WINDOW_AHEAD = 24


def pick_cases(disagreements: Sequence[dict[str, Any]], k: int) -> list[dict[str, Any]]:
    """Up to ``k`` disagreements, one of each class first (most frequent class first)."""
    by_class: dict[str, list[dict[str, Any]]] = {}
    for d in disagreements:
        by_class.setdefault(d["class"], []).append(d)
    order = sorted(by_class, key=lambda c: -len(by_class[c]))
    picked: list[dict[str, Any]] = []
    depth = 0
    while len(picked) < k and any(depth < len(by_class[c]) for c in order):
        for c in order:
            if depth < len(by_class[c]) and len(picked) < k:
                picked.append(by_class[c][depth])
        depth += 1
    return picked


def _he_frames(d: dict[str, Any], tr: Transcription) -> tuple[list[dict[str, Any]], int]:
    """highway-env snapshots (with polygons) at the start and the end of the decisive step."""
    state = state_from_json(d["state"])
    actions = d["actions"]
    k = min(d["own"]["steps"], d["highway_env"]["steps"])
    scene = HighwayEnvScene(state, d["seed"], tr)
    frames = []
    for step in range(k):
        if step == k - 1:
            frames.append(_poly_snapshot(scene))
        a = actions[step] if step < len(actions) else 0
        scene.step(a)
    frames.append(_poly_snapshot(scene))
    return frames, k


def _poly_snapshot(scene: HighwayEnvScene) -> dict[str, Any]:
    tr = scene.tr
    width = scene.network.get_lane(("0", "1", 0)).width

    def poly(v: Any) -> np.ndarray:
        p = np.asarray(v.polygon(), dtype=float)
        # x in cell units where cell c is [c, c + 1), as the own render draws it
        return np.stack([p[:, 0] / tr.cell_m, p[:, 1] / width], axis=1)

    return {
        "ego": poly(scene.ego),
        "ego_cell": scene.ego_cell,
        "crashed": bool(scene.ego.crashed),
        "cars": [poly(v) for v in scene.cars.values()],
    }


def _own_frames(d: dict[str, Any], traffic: str) -> list[HighwayState]:
    """The own states before and after the decisive step."""
    s = state_from_json(d["state"])
    k = min(d["own"]["steps"], d["highway_env"]["steps"])
    states = [s]
    for a in d["actions"][:k]:
        s, _ = step_scalar(s, a, d["seed"], traffic)
        states.append(s)
    return [states[k - 1], states[k]]


def draw_cases(cases: Sequence[dict[str, Any]], path: Path, tr: Transcription = DEFAULT) -> None:
    """Write the side-by-side figure of ``cases`` (disagreement records) to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon

    rows = max(1, 2 * len(cases))
    fig, axes = plt.subplots(rows, 2, figsize=(13, 1.45 * rows), squeeze=False)
    if not cases:
        for ax in axes.ravel():
            ax.axis("off")
        axes[0, 0].text(0.5, 0.5, "no disagreements", ha="center", va="center")
    for i, d in enumerate(cases):
        own_states = _own_frames(d, tr.traffic)
        he_frames, k = _he_frames(d, tr)
        centre = float(own_states[0].ego_cell)
        lo = max(0.0, centre - WINDOW_BEHIND)
        hi = min(float(ROAD_LENGTH + 6), lo + WINDOW_BEHIND + WINDOW_AHEAD)
        for j, (own_state, he) in enumerate(zip(own_states, he_frames, strict=True)):
            when = f"before step {k}" if j == 0 else f"after step {k}"
            ax = axes[2 * i + j, 0]
            img = render_state(own_state)
            x0 = int(MARGIN + lo * CELL_PX)
            x1 = int(min(img.shape[1], MARGIN + hi * CELL_PX))
            rim = MARGIN / ((img.shape[0] - 2 * MARGIN) / N_LANES)  # grass, in lanes
            ax.imshow(img[:, x0:x1], interpolation="nearest", aspect="auto",
                      extent=((x0 - MARGIN) / CELL_PX, (x1 - MARGIN) / CELL_PX,
                              N_LANES - 0.5 + rim, -0.5 - rim))
            ax.set_xlim(lo, hi)
            ax.set_yticks(range(N_LANES))
            ax.tick_params(labelsize=6)
            own = d["own"]
            ax.set_title(
                f"case {d['case']} {d['kind']} [{d['class']}] own: {own['outcome']} at step "
                f"{own['steps']} — {when}", fontsize=7, loc="left")
            ax = axes[2 * i + j, 1]
            ax.add_patch(plt.Rectangle((lo, -0.5), hi - lo, N_LANES, color="#3c3c3c"))
            for ln in range(1, N_LANES):
                ax.plot([lo, hi], [ln - 0.5, ln - 0.5], ls="--", color="#e6e6e6", lw=0.8)
            xf = ROAD_LENGTH - tr.finish_margin + 0.5  # the ego's centre crosses it
            if lo <= xf <= hi:
                ax.plot([xf, xf], [-0.5, N_LANES - 0.5], color="white", lw=1.5)
            for poly in he["cars"]:
                ax.add_patch(Polygon(poly, closed=True, color="#aab4d2"))
            ax.add_patch(Polygon(he["ego"], closed=True,
                                 color="#ffb000" if he["crashed"] else "#dc1e1e"))
            ax.set_xlim(lo, hi)
            ax.set_ylim(N_LANES - 0.5, -0.5)  # lane 0 on top, as in the own render
            ax.set_yticks(range(N_LANES))
            ax.tick_params(labelsize=6)
            hev = d["highway_env"]
            ax.set_title(
                f"highway-env: {hev['outcome']} at step {hev['steps']} — {when}"
                + (" (crash frame)" if j == 1 and he["crashed"] else ""),
                fontsize=7, loc="left")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _pct(x: float | None) -> str:
    return "–" if x is None else f"{100 * x:.1f}%"


def markdown(data: dict[str, Any], figure: str | None) -> str:
    """The report text for a ``crosscheck.json`` document."""
    lines = [
        "# Cross-check: own Highway vs highway-env",
        "",
        f"{data['n']} states ({data['sources']}), {data['runs']} runs "
        f"(sequence kinds: {', '.join(data['per_kind'])}), seed {data['seed']}, "
        f"policy `{data['policy']['source']}`.",
        "",
        "Transcription: " + ", ".join(f"{k} = {v}" for k, v in data["transcription"].items()),
        "(see `envs/highway_env/transcribe.py` and `docs/crosscheck.md`).",
        "",
        f"**Agreement: {_pct(data['agreement'])}** ({data['agree']} of {data['runs']} runs "
        "end with the same outcome).",
        "",
        f"Crash step agreement: {_pct(data['crash_step']['agreement'])} of "
        f"{data['crash_step']['both_crash']} runs that crash in both; success step "
        f"agreement: {_pct(data['success_step']['agreement'])} of "
        f"{data['success_step']['both_success']}.",
        "",
        "## Confusion matrix (rows: own Highway, columns: highway-env)",
        "",
        "| own \\ highway-env | " + " | ".join(OUTCOMES) + " |",
        "|---|" + "---:|" * len(OUTCOMES),
    ]
    matrix = data["confusion"]["matrix"]
    for o in OUTCOMES:
        lines.append(f"| {o} | " + " | ".join(str(matrix[o][h]) for h in OUTCOMES) + " |")
    lines += ["", "## Per sequence kind", "", "| kind | runs | agreement |", "|---|---:|---:|"]
    for kind in KINDS:
        row = data["per_kind"].get(kind)
        if row:
            lines.append(f"| {kind} | {row['runs']} | {_pct(row['agreement'])} |")
    lines += ["", "| state source | runs | agreement |", "|---|---:|---:|"]
    for src, row in data["per_source"].items():
        lines.append(f"| {src} | {row['runs']} | {_pct(row['agreement'])} |")
    lines += ["", "## Disagreement classes", "", "| class | runs | meaning |", "|---|---:|---|"]
    for name, count in data["disagreement_classes"].items():
        lines.append(f"| {name} | {count} | {CLASSES.get(name, '')} |")
    if not data["disagreement_classes"]:
        lines.append("| – | 0 | no disagreements |")
    cons = data["consistency"]
    lines += [
        "",
        "## Metamorphic consistency (remove_car_ahead)",
        "",
        f"{cons['pairs']} pairs (s, t = s minus one car ahead; {cons['not_applicable']} states "
        "without a car ahead). A sequence that succeeds on s must succeed on t under the "
        "same seed.",
        "",
        "| simulator | successes on s checked on t | violations |",
        "|---|---:|---:|",
    ]
    for sim in ("own", "highway_env"):
        lines.append(f"| {sim} | {cons['premises'][sim]} | {cons['violation_counts'][sim]} |")
    for sim in ("own", "highway_env"):
        for v in cons["violations"][sim][:10]:
            lines.append(
                f"- {sim}: case {v['case']} {v['kind']}, seed {v['seed']}: on s "
                f"{v['on_s']['outcome']} at step {v['on_s']['steps']}, on t "
                f"{v['on_t']['outcome']} at step {v['on_t']['steps']}")
    if figure:
        lines += ["", "## Some disagreeing runs", "",
                  "Left the own Highway (agent red), right highway-env (ego red, orange once "
                  "crashed), before and after the step where the runs part. x in cells "
                  "(cell c spans c..c+1), y in lanes; the axes are not to scale, so a "
                  "turned car looks sheared.", "",
                  f"![disagreeing cases]({figure})"]
    dis = data["disagreements"]
    lines += ["", f"## Disagreements ({len(dis)})", ""]
    if dis:
        lines += ["| case | kind | class | own | highway-env | seed |",
                  "|---:|---|---|---|---|---:|"]
        for d in dis[:30]:
            lines.append(
                f"| {d['case']} | {d['kind']} | {d['class']} | {d['own']['outcome']} @ "
                f"{d['own']['steps']} | {d['highway_env']['outcome']} @ "
                f"{d['highway_env']['steps']} | {d['seed']} |")
        if len(dis) > 30:
            lines.append(f"\n… and {len(dis) - 30} more in crosscheck.json.")
    lines += [
        "",
        "Each disagreement in `crosscheck.json` holds the state, seed and actions; "
        "`run_own(state_from_json(d['state']), d['seed'], d['actions'], "
        "traffic=...)` and `run_highway_env(...)` (with the `transcription` above) of "
        "`envs.highway_env.transcribe` reproduce it.",
        "",
    ]
    return "\n".join(lines)
