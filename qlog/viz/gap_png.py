"""PNG figures of a gap run (matplotlib Agg canvas, no pyplot state, atomic writes).

gap_residuals.png  per channel: held-out residual norm of the nominal and the fitted model
gap_openloop.png   open-loop drift per held-out window, nominal vs fitted
gap_ladder.png     held-out gap of each rung of the ladder, per channel
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from qlog.atomic import save_figure
from qlog.gap.workflow import GapAnalysis

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["write_gap_pngs"]

_UNITS = {"translational": "m/s²", "specific_force": "m/s²", "rotational": "rad/s²"}


def _save(fig: Figure, path: Path, dpi: int = 100) -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    return save_figure(fig, path, dpi=dpi)


def write_gap_pngs(out_dir: str | Path, analysis: GapAnalysis) -> list[Path]:
    """Write the three figures of a gap run into ``out_dir`` (created); returns their paths."""
    from matplotlib.figure import Figure

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    prob, sel = analysis.problem, analysis.selection
    ol_before, ol_after = analysis.open_loop_before, analysis.open_loop_after
    ladder = analysis.report.ladder
    out = []
    t = prob.model.prep.t_a
    test = prob.split.test
    chans = prob.channels
    fig = Figure(figsize=(10, 2.6 * len(chans)))
    for i, c in enumerate(chans):
        ax = fig.add_subplot(len(chans), 1, i + 1)
        for fit, label, colour in ((sel.rungs[0], "nominal", "#c0392b"), (sel.final, "fitted", "#2471a3")):
            e = np.linalg.norm(fit.errors[:, 3 * i:3 * i + 3], axis=1)
            ax.plot(t, np.where(test, e, np.nan), lw=0.8, color=colour, label=f"{label} (held out)")
            ax.plot(t, np.where(prob.split.train, e, np.nan), lw=0.5, color=colour, alpha=0.25)
        floor = prob.model.prep.noise_floor.get(c)
        if floor is not None:
            ax.axhline(float(np.linalg.norm(floor)), color="k", ls=":", lw=0.8, label="noise floor")
        ax.set_ylabel(f"|residual| {_UNITS[c]}")
        ax.set_title(c, fontsize=9, loc="left")
        ax.legend(fontsize=7, loc="upper right")
    fig.axes[-1].set_xlabel("t (s)")
    fig.tight_layout()
    out.append(_save(fig, out_dir / "gap_residuals.png"))

    if ol_before is not None and ol_after is not None:
        has_pos = ol_before.get("pos_m") is not None
        fig = Figure(figsize=(10, 5 if has_pos else 2.8))
        rows = 2 if has_pos else 1
        for r, (key, label) in enumerate((("pos_m", "position drift (m)"), ("att_deg", "attitude drift (deg)"))[-rows:]):
            ax = fig.add_subplot(rows, 1, r + 1)
            ax.plot(ol_before["t_start_s"], ol_before[key], "o", ms=3, color="#c0392b", label="nominal")
            ax.plot(ol_after["t_start_s"], ol_after[key], "o", ms=3, color="#2471a3", label="fitted")
            ax.set_ylabel(label)
            ax.legend(fontsize=7)
        fig.axes[-1].set_xlabel(f"window start (s), {ol_before['window_s']:.2g} s open-loop windows, held out")
        fig.tight_layout()
        out.append(_save(fig, out_dir / "gap_openloop.png"))

    fig = Figure(figsize=(8, 3.2))
    ax = fig.add_subplot(1, 1, 1)
    labels = [" + ".join(["nominal", *r.model[-1:]]) if r.model else "nominal" for r in ladder]
    width = 0.8 / max(len(chans), 1)
    x = np.arange(len(ladder))
    for i, c in enumerate(chans):
        g = np.array([r.gap.get(c, np.nan) for r in ladder]) / max(ladder[0].gap.get(c, 1.0), 1e-12)
        ax.bar(x + (i - (len(chans) - 1) / 2) * width, g, width, label=c)
    ax.set_xticks(x)
    ax.set_xticklabels(labels, fontsize=8)
    ax.set_ylabel("held-out gap / nominal")
    ax.legend(fontsize=7)
    fig.tight_layout()
    out.append(_save(fig, out_dir / "gap_ladder.png"))
    return out
