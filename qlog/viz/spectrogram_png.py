"""PNG of IMU spectrograms with each rotor's harmonic lines (matplotlib, Agg canvas, no pyplot state)."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from qlog.atomic import save_figure
from qlog.signal.harmonics import HarmonicLines
from qlog.signal.spectrum import to_db
from qlog.vibration.spectrogram import SpectrogramResult

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure
    from matplotlib.patheffects import AbstractPathEffect

MOTOR_COLOURS = ("#00e5ff", "#ff4fd8", "#b6ff3b", "#ffb000", "#ff3b3b", "#8f7dff", "#ffffff", "#3bff9d")
DYNAMIC_RANGE_DB = 60.0


def _frame_edges(t_s: np.ndarray, span: np.ndarray, hop_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Cell edges (T'+1,) and the frame index per cell (T',), -1 for blank cells at gaps."""
    edges, cells = [t_s[0] - hop_s / 2], []
    for i in range(t_s.size):
        if i and t_s[i] - t_s[i - 1] > 1.5 * hop_s:
            edges[-1] = t_s[i - 1] + hop_s / 2
            edges.append(t_s[i] - hop_s / 2)
            cells.append(-1)
        cells.append(i)
        edges.append(t_s[i] + hop_s / 2)
    return np.asarray(edges), np.asarray(cells)


def write_spectrogram_png(result: SpectrogramResult, path: str | os.PathLike,
                          axes: tuple[str, ...] | None = None,
                          f_max_hz: float | None = None, title: str | None = None, dpi: int = 110) -> Path:
    """Write one panel per axis: PSD in dB over time and frequency, harmonic lines overlaid.

    Each motor's lines k * rpm / 60 have their own colour; a line above Nyquist is drawn
    dashed where it appears, folded into [0, fs/2], and labelled "alias". The file is
    written atomically (temporary file, then ``os.replace``).

    Parameters
    ----------
    result : from :func:`qlog.vibration.spectrogram.compute_spectrogram`
    path : output .png
    axes : subset of ``result.axes`` (default all)
    f_max_hz : top of the frequency axis (default fs/2)
    title : figure title (default describes the stream and window)
    """
    import matplotlib.patheffects as pe
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    axes = tuple(result.axes if axes is None else axes)
    missing = [a for a in axes if a not in result.axes]
    if missing:
        raise ValueError(f"axes {missing} are not in the result (has {list(result.axes)})")
    s, lines = result.spectrogram, result.lines
    nyq = s.fs_hz / 2
    f_top = nyq if f_max_hz is None else min(float(f_max_hz), nyq)
    hop_s = s.hop / s.fs_hz
    t_edges, cells = _frame_edges(s.t_s, s.t_span_s, hop_s)
    f_edges = np.concatenate([s.f_hz - s.df_hz / 2, [s.f_hz[-1] + s.df_hz / 2]]).clip(0, nyq)
    shown = lines if result.lines_unavailable is None else None

    fig = Figure(figsize=(11.0, 1.0 + 2.7 * len(axes)), dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    panels = fig.subplots(len(axes), 1, sharex=True, squeeze=False)[:, 0]
    outline = [pe.withStroke(linewidth=2.2, foreground="black")]
    for ax, name in zip(panels, axes):
        j = result.axes.index(name)
        unit = result.units[j]
        db = to_db(s.psd[j])
        img = np.where(cells[:, None] >= 0, db[np.maximum(cells, 0)], np.nan)
        band = db[:, (s.f_hz > s.df_hz) & (s.f_hz <= f_top)]
        hi = float(np.nanpercentile(band, 99.7)) if band.size else 0.0
        lo = max(float(np.nanpercentile(band, 2.0)), hi - DYNAMIC_RANGE_DB) if band.size else -1.0
        mesh = ax.pcolormesh(t_edges, f_edges, img.T, cmap="magma", vmin=lo, vmax=hi, shading="flat",
                             rasterized=True)
        fig.colorbar(mesh, ax=ax, pad=0.01, label=f"PSD, dB re ({_pretty(unit)})²/Hz")
        ax.set_ylim(0, f_top)
        ax.set_ylabel(f"{name}\nfrequency (Hz)")
        if shown is not None:
            _draw_lines(ax, shown, f_top, outline)
    panels[-1].set_xlabel("time (s)")
    panels[0].set_xlim(t_edges[0], t_edges[-1])
    if shown is not None:
        n = shown.n_motors
        handles = [Line2D([], [], color=MOTOR_COLOURS[m % len(MOTOR_COLOURS)], lw=1.6, label=f"motor {m + 1}")
                   for m in range(n)]
        handles += [Line2D([], [], color="0.3", lw=1.4, ls="-", label="k × rpm/60"),
                    Line2D([], [], color="0.3", lw=1.4, ls="--", label="aliased (folded)")]
        fig.legend(handles=handles, loc="outside lower center", ncol=len(handles), fontsize=8, frameon=False)
    else:
        panels[0].text(0.01, 0.97, f"harmonic lines {result.lines_unavailable}",
                       transform=panels[0].transAxes,
                       va="top", ha="left", fontsize=9, color="white", path_effects=outline)
    if title is None:
        src = f"; lines from {result.rpm_source}" if shown is not None else ""
        title = (f"IMU stream '{result.stream}' spectrogram: fs = {s.fs_hz:.0f} Hz, Hann {s.window_s:.3g} s "
                 f"({s.df_hz:.2g} Hz bins), {s.overlap:.0%} overlap{src}")
    fig.suptitle(title, fontsize=10, x=0.01, ha="left")
    return _save(fig, Path(path))


def _draw_lines(ax: Axes, lines: HarmonicLines, f_top: float, outline: Sequence[AbstractPathEffect]) -> None:
    t = lines.t_s
    m_n, k_n = lines.n_motors, lines.harmonics.size
    for m in range(m_n):
        colour = MOTOR_COLOURS[m % len(MOTOR_COLOURS)]
        lw = 0.6 + 0.3 * (m_n - 1 - m)  # wider first: coinciding motors show as nested stripes
        spin = lines.spinning[:, m]
        for k in range(k_n):
            f = np.where(spin, lines.f_hz[:, m, k], np.nan)
            al = lines.aliased[:, m, k]
            for mask, ls in ((~al, "-"), (al, "--")):
                # Extend each run by one frame so that solid and dashed pieces join at the fold.
                run = mask | np.concatenate([[False], mask[:-1]])
                y = np.where(run, f, np.nan)
                if np.isfinite(y).any():
                    ax.plot(t, y, color=colour, lw=lw, ls=ls, alpha=0.9)
    i = _label_frame(lines)
    if i is None:
        return
    for k in range(k_n):
        f_label = float(np.nanmean(np.where(lines.spinning[i], lines.f_hz[i, :, k], np.nan)))
        if np.isfinite(f_label) and f_label <= f_top:
            tag = f"{lines.harmonics[k]}×" + (" alias" if lines.aliased[i, :, k].any() else "")
            ax.annotate(tag, (t[i], f_label), xytext=(-2, 3), textcoords="offset points", fontsize=7, color="white",
                        ha="right", va="bottom", path_effects=outline)


def _label_frame(lines: HarmonicLines) -> int | None:
    """The last frame at a typical rotor speed (labels there do not bunch up as on spool-down)."""
    spin = lines.spinning.any(1)
    if not spin.any():
        return None
    mean = np.array([np.nanmean(np.where(r, f, np.nan)) if r.any() else np.nan
                     for r, f in zip(lines.spinning, lines.rotor_hz)])
    typical = spin & (np.abs(mean - np.nanmedian(mean[spin])) <= 0.05 * np.nanmedian(mean[spin]))
    return int(np.flatnonzero(typical if typical.any() else spin)[-1])


def _pretty(unit: str) -> str:
    return unit.replace("^2", "²")


def _save(fig: Figure, path: Path) -> Path:
    return save_figure(fig, path)
