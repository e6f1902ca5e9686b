"""Figure 3 of the paper: cumulative unique bugs per oracle against pool size.

Several campaigns (repeated runs) are put on a common x grid, 0 … the smallest final
pool size among them, so every point of a mean line averages the same runs; the shaded
band is ±1 sample standard deviation. Drawn with matplotlib's object API on an Agg
canvas (no pyplot global state, no display needed).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from pifuzz_dsl.engine.oracles import ORACLE_NAMES
from pifuzz_dsl.reports.runs import CampaignRun, cumulative_unique, oracle_order

# One fixed colour per oracle, so every report colours an oracle the same way.
_PALETTE = (
    "#1f77b4",
    "#ff7f0e",
    "#2ca02c",
    "#d62728",
    "#9467bd",
    "#8c564b",
    "#e377c2",
    "#7f7f7f",
    "#bcbd22",
    "#17becf",
)


@dataclass
class Curve:
    oracle: str
    x: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    runs: int


def common_grid_size(runs: list[CampaignRun]) -> int:
    return min(run.pool_size for run in runs) if runs else 0


def curves(runs: list[CampaignRun]) -> list[Curve]:
    """Mean and std of cumulative unique bugs per oracle over the runs that used it."""
    size = common_grid_size(runs)
    x = np.arange(size + 1)
    out = []
    for oracle in oracle_order({n for run in runs for n in run.oracles}):
        ys = np.array(
            [
                cumulative_unique(r.bugs, oracle, r.pool_size)[: size + 1]
                for r in runs
                if oracle in r.oracles
            ],
            dtype=float,
        )
        std = ys.std(axis=0, ddof=1) if len(ys) > 1 else np.zeros(size + 1)
        out.append(Curve(oracle, x, ys.mean(axis=0), std, len(ys)))
    return out


def _colour(oracle: str) -> str:
    index = ORACLE_NAMES.index(oracle) if oracle in ORACLE_NAMES else len(ORACLE_NAMES)
    return _PALETTE[index % len(_PALETTE)]


def plot_bugs_vs_pool(runs: list[CampaignRun], path: Path, title: str | None = None) -> Path:
    """Write the figure as a PNG at ``path`` and return the path."""
    fig = Figure(figsize=(7.5, 4.8), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    n_runs = len(runs)
    for curve in curves(runs):
        colour = _colour(curve.oracle)
        ax.plot(curve.x, curve.mean, color=colour, linewidth=1.8, label=curve.oracle)
        if curve.runs > 1:
            ax.fill_between(
                curve.x,
                curve.mean - curve.std,
                curve.mean + curve.std,
                color=colour,
                alpha=0.18,
                linewidth=0,
            )
    ax.set_xlabel("pool size (states)")
    ylabel = "unique bugs (cumulative)"
    ax.set_ylabel(ylabel if n_runs == 1 else f"{ylabel}, mean ± std over {n_runs} runs")
    ax.set_xlim(0, max(1, common_grid_size(runs)))
    ax.set_ylim(bottom=0)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left", fontsize=8, frameon=False)
    ax.set_title(title or "Bugs found against pool size")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format="png", metadata={"Software": None})
    return path
