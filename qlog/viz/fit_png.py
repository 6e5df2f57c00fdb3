"""PNG report of a disturbance fit (matplotlib Agg canvas, no pyplot state, atomic write).

Left: per axis, the measured disturbance on the hold-out part of one flight with the model's
prediction and its +-2 sigma band, and the replayed observer estimate (thesis Fig. 4.9).
Right: RMS disturbance per axis before and after the model on train and hold-out (Fig. 6.20).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from qlog.atomic import save_figure
from qlog.fit.pipeline import FitResult

if TYPE_CHECKING:
    from matplotlib.figure import Figure


def _save(fig: Figure, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    return save_figure(fig, path)


def write_fit_png(result: FitResult, path: str | os.PathLike, dpi: int = 100) -> Path:
    """Write the report of a :class:`qlog.fit.pipeline.FitResult` to ``path`` (PNG). Returns the path."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    r = result.report
    unit = r.unit
    i = int(np.argmax([m.sum() for m in result.holdout]))
    show = result.holdout[i] if result.holdout[i].any() else result.train[i]
    label = "hold-out" if result.holdout[i].any() else "train (nothing held out)"
    T = result.targets[i]
    t = T.t_s[show]
    fig = Figure(figsize=(13.0, 8.0), dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(3, 2, width_ratios=(3.2, 1.0))
    axes_t = [fig.add_subplot(grid[k, 0]) for k in range(3)]
    obs = result.observer[i]
    for k, ax in enumerate(axes_t):
        mu, sd = result.mean[i][show, k], result.std[i][show, k]
        ax.plot(t, T.y[show, k], color="0.15", lw=0.6, label="measured disturbance")
        ax.fill_between(t, mu - 2 * sd, mu + 2 * sd, color="tab:orange", alpha=0.25, lw=0,
                        label="model ±2σ")
        ax.plot(t, mu, color="tab:orange", lw=1.4, label=f"{r.model} prediction")
        if obs is not None:
            ax.plot(t, obs[show, k], color="tab:green", lw=1.1, label="observer estimate")
        ax.set_ylabel(f"{'xyz'[k]} ({unit}, {T.frame})")
        ax.grid(alpha=0.3)
    axes_t[0].set_title(f"{T.name or 'flight'}: {label}, {r.target} disturbance", fontsize=10, loc="left")
    axes_t[0].legend(loc="upper right", fontsize=8, ncol=4, frameon=False)
    axes_t[-1].set_xlabel("time (s)")
    ax = fig.add_subplot(grid[:, 1])
    x = np.arange(3)
    bars = [("train, no model", r.train.rms_before, "#9ecae1"),
            ("train, model", r.train.rms_after, "#fdae6b"),
            ("hold-out, no model", r.holdout.rms_before, "#3182bd"),
            ("hold-out, model", r.holdout.rms_after, "#e6550d")]
    w = 0.2
    for j, (name, vals, colour) in enumerate(bars):
        v = [np.nan if a is None else a for a in vals]
        ax.bar(x + (j - 1.5) * w, v, w, color=colour, label=name)
    ax.set_xticks(x, ["x", "y", "z"])
    ax.set_ylabel(f"RMS disturbance ({unit})")
    ax.set_title("RMS before / after (cf. thesis Fig. 6.20)", fontsize=10)
    ax.legend(fontsize=8, frameon=False)
    ax.grid(alpha=0.3, axis="y")
    fig.suptitle(f"qlog fit: {r.model} on {', '.join(r.features)}; hold-out reduction "
                 f"{_pct(r.holdout.reduction_norm)} (3-D RMS)", fontsize=11, x=0.01, ha="left")
    return _save(fig, Path(path))


def _pct(x: float | None) -> str:
    return "n/a" if x is None else f"{100 * x:.0f}%"
