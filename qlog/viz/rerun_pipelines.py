"""The pipelines' parts of the Rerun view: spectrogram, notch responses, model prediction, gap.

Each takes plain arrays (what the pipeline computed) and a :class:`Recording`; the lead
command decides which parts go into one recording.

Entity layout::

    spectrogram/{axis}/image            PSD in dB as an RGB image (static): x = frame, y = frequency (top = fs/2)
    spectrogram/{axis}/lines            rotor-harmonic lines in image pixels (static LineStrips2D, one colour per motor)
    spectrogram/{axis}/lines_aliased    the parts of lines folded from above Nyquist (dimmer)
    spectrogram/{axis}/cursor           the current frame (LineStrips2D over time)
    spectrogram/{axis}/harmonics/motor_{m}  each motor's line frequencies in Hz over time (Scalars)
    notch/{filter}/magnitude_db         |H(f)| in dB against frequency (static BarChart)
    notch/{filter}/phase_deg            phase in degrees against frequency (static BarChart)
    model/{name}/{axis}                 measured, predicted, predicted +- n_sigma std (Scalars (N, 4))
    gap/{axis}                          residual before and after (Scalars (N, 2))
    gap/effects                         named effects (static TextDocument, markdown table)
    gap/log                             one TextLog line per effect, at the effect's time
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from qlog.viz.rerun_recording import MAGMA, SERIES_COLOURS, Recording, colormap, path_part, require_rows, rr

DYNAMIC_RANGE_DB = 60.0
MIN_ASPECT = 1.5
"""Columns are repeated until the spectrogram image is at least this much wider than tall."""
XYZ = ("x", "y", "z")


def log_spectrogram(rec: Recording, f_hz: np.ndarray, t_s: np.ndarray, psd_db: np.ndarray,
                    lines: Mapping[Any, np.ndarray] | None = None, aliased: Mapping[Any, np.ndarray] | None = None,
                    axis: str = "gyro_x", prefix: str = "spectrogram",
                    dynamic_range_db: float = DYNAMIC_RANGE_DB) -> Recording:
    """Log one axis' spectrogram as an image with each motor's harmonic lines drawn on it.

    Parameters
    ----------
    rec : recording to log into
    f_hz : (F,) uniformly spaced bin frequencies, ascending
    t_s : (T,) frame centre times, s (the flight's clock)
    psd_db : (T, F) PSD in dB; shown over ``dynamic_range_db`` below its 99.5th percentile (magma colours)
    lines : motor -> (T, H) line frequencies in Hz where they appear (folded into [0, fs/2]; NaN = none)
    aliased : motor -> (T, H) bool, the line is folded from above Nyquist
    axis : axis name, the entity below ``prefix``
    """
    f_hz, t_s = np.asarray(f_hz, dtype=np.float64), np.asarray(t_s, dtype=np.float64)
    psd_db = np.asarray(psd_db, dtype=np.float64)
    if psd_db.shape != (t_s.size, f_hz.size):
        raise ValueError(f"psd_db has shape {psd_db.shape}; expected (T, F) = ({t_s.size}, {f_hz.size})")
    if f_hz.size < 2 or not np.all(np.diff(f_hz) > 0):
        raise ValueError("f_hz must hold at least two ascending frequencies")
    root = f"{prefix}/{path_part(axis)}"
    rec.add_part("spectrogram", root)
    # The 99.5th percentile, not the maximum, so a DC or spin-up peak does not darken the rest.
    top = float(np.nanpercentile(psd_db, 99.5)) if np.isfinite(psd_db).any() else 0.0
    level = (np.nan_to_num(psd_db, nan=top - dynamic_range_db) - (top - dynamic_range_db)) / dynamic_range_db
    n_f = f_hz.size
    sx = int(min(32, max(1, np.ceil(MIN_ASPECT * n_f / max(t_s.size, 1)))))
    image = np.repeat(colormap(level.T[::-1], MAGMA), sx, axis=1)
    rec.log_static(f"{root}/image", rr.Image(np.ascontiguousarray(image)))
    df = (f_hz[-1] - f_hz[0]) / (n_f - 1)
    rec.send(f"{root}/cursor", t_s, lambda i0, i1: rr.LineStrips2D.columns(
        strips=[[[(j + 0.5) * sx, 0.0], [(j + 0.5) * sx, float(n_f)]] for j in range(i0, i1)]))
    rec.log_static(f"{root}/cursor", rr.LineStrips2D.from_fields(colors=[[255, 255, 255]], radii=[0.4]))
    if not lines:
        return rec
    strips: dict[bool, list[np.ndarray]] = {False: [], True: []}
    colours: dict[bool, list[tuple[int, ...]]] = {False: [], True: []}
    labels: dict[bool, list[str]] = {False: [], True: []}
    for m, (motor, freqs) in enumerate(lines.items()):
        freqs = np.asarray(freqs, dtype=np.float64).reshape(t_s.size, -1)
        flags = np.zeros(freqs.shape, bool) if aliased is None or motor not in aliased else \
            np.asarray(aliased[motor], bool).reshape(freqs.shape)
        colour = SERIES_COLOURS[m % len(SERIES_COLOURS)]
        rec.send_scalars(f"{root}/harmonics/{_motor_part(motor)}", t_s, freqs,
                         [f"motor {motor} h{k + 1} Hz" for k in range(freqs.shape[1])], [colour] * freqs.shape[1])
        y = (n_f - 1) - (freqs - f_hz[0]) / df + 0.5
        x = (np.arange(t_s.size) + 0.5) * sx
        inside = np.isfinite(freqs) & (freqs >= f_hz[0]) & (freqs <= f_hz[-1])
        for k in range(freqs.shape[1]):
            for j0, j1, folded in _runs(inside[:, k], flags[:, k]):
                strips[folded].append(np.stack([x[j0:j1], y[j0:j1, k]], axis=1))
                colours[folded].append(colour if not folded else tuple(c // 2 for c in colour))
                labels[folded].append(f"motor {motor} h{k + 1}" + (" alias" if folded else ""))
    for folded, name in ((False, "lines"), (True, "lines_aliased")):
        if strips[folded]:
            rec.log_static(f"{root}/{name}", rr.LineStrips2D(strips[folded], colors=colours[folded],
                                                               labels=labels[folded], radii=[0.6 if not folded else 0.4],
                                                               show_labels=False))
    return rec


def log_spectrogram_result(rec: Recording, result: Any, axes: Sequence[str] | None = None,
                           prefix: str = "spectrogram") -> Recording:
    """Log every axis (or ``axes``) of a :class:`qlog.vibration.spectrogram.SpectrogramResult`, lines included."""
    from qlog.signal.spectrum import to_db
    spec, lines = result.spectrogram, result.lines
    for a, axis in enumerate(result.axes):
        if axes is not None and axis not in axes:
            continue
        freqs = aliased = None
        if lines is not None:
            freqs = {m + 1: lines.f_hz[:, m, :] for m in range(lines.n_motors)}
            aliased = {m + 1: lines.aliased[:, m, :] for m in range(lines.n_motors)}
        log_spectrogram(rec, spec.f_hz, spec.t_s, to_db(spec.psd[a]), freqs, aliased, axis=axis, prefix=prefix)
    return rec


def _motor_part(motor: Any) -> str:
    return f"motor_{motor}" if isinstance(motor, (int, np.integer)) else path_part(motor)


def _runs(valid: np.ndarray, folded: np.ndarray) -> list[tuple[int, int, bool]]:
    """Maximal runs [j0, j1) of valid frames with a constant folded flag (at least 2 frames)."""
    out, j0 = [], None
    for j in range(valid.size + 1):
        end = j == valid.size or not valid[j] or (j0 is not None and folded[j] != folded[j0])
        if j0 is not None and end:
            if j - j0 >= 2:
                out.append((j0, j, bool(folded[j0])))
            j0 = None
        if j < valid.size and valid[j] and j0 is None:
            j0 = j
    return out


def log_notch_responses(rec: Recording, freqs_hz: np.ndarray, mag_db: Mapping[str, np.ndarray],
                        phase_deg: Mapping[str, np.ndarray] | None = None, prefix: str = "notch") -> Recording:
    """Log filter responses against frequency (bar charts with a Hz abscissa, static).

    Parameters
    ----------
    rec : recording to log into
    freqs_hz : (F,) frequencies, ascending
    mag_db : filter name -> (F,) magnitude in dB
    phase_deg : filter name -> (F,) phase in degrees
    """
    f = np.asarray(freqs_hz, dtype=np.float64)
    if f.ndim != 1 or f.size < 2 or not np.all(np.diff(f) > 0):
        raise ValueError("freqs_hz must be 1-D with at least two ascending frequencies")
    widths = np.gradient(f)
    rec.add_part("notch", prefix)
    for i, name in enumerate(mag_db):
        colour = SERIES_COLOURS[i % len(SERIES_COLOURS)]
        for quantity, values in (("magnitude_db", mag_db[name]), ("phase_deg", (phase_deg or {}).get(name))):
            if values is None:
                continue
            v = np.asarray(values, dtype=np.float64)
            if v.shape != f.shape:
                raise ValueError(f"{name} {quantity} has shape {v.shape}; expected {f.shape}")
            rec.log_static(f"{prefix}/{path_part(name)}/{quantity}", rr.BarChart(v, abscissa=f, widths=widths, color=colour))
    return rec


def log_model_prediction(rec: Recording, t_s: np.ndarray, measured: np.ndarray, predicted: np.ndarray,
                         std: np.ndarray | None = None, name: str = "", axes: Sequence[str] = XYZ,
                         n_sigma: float = 2.0, prefix: str = "model") -> Recording:
    """Log a model's prediction against the measured disturbance, with its predictive band.

    Parameters
    ----------
    rec : recording to log into
    t_s : (N,) sample times, s
    measured, predicted : (N, k) the disturbance measured and the model's mean (k = len(axes))
    std : (N, k) predictive standard deviation; the band is predicted +- n_sigma * std
    name : model name (entity ``model/{name}/{axis}``; empty: ``model/{axis}``)
    """
    t_s = np.asarray(t_s, dtype=np.float64)
    k = len(axes)
    require_rows("model", t_s, [("measured", measured), ("predicted", predicted), ("std", std)], k)
    root = f"{prefix}/{path_part(name)}" if name else prefix
    rec.add_part("model", root)
    measured, predicted = np.asarray(measured, np.float64), np.asarray(predicted, np.float64)
    for j, ax in enumerate(axes):
        cols, names = [measured[:, j], predicted[:, j]], [f"measured {ax}", f"predicted {ax}"]
        colours, widths = [(170, 170, 170), (0, 229, 255)], [1.0, 2.0]
        if std is not None:
            s = n_sigma * np.asarray(std, np.float64)[:, j]
            cols += [predicted[:, j] + s, predicted[:, j] - s]
            names += [f"+{n_sigma:g} sigma {ax}", f"-{n_sigma:g} sigma {ax}"]
            colours += [(0, 120, 140)] * 2
            widths += [1.0, 1.0]
        rec.send_scalars(f"{root}/{path_part(ax)}", t_s, np.stack(cols, axis=1), names, colours, widths)
    return rec


def log_gap(rec: Recording, t_s: np.ndarray, residual_before: np.ndarray, residual_after: np.ndarray,
            effects: Sequence[Mapping[str, Any]] = (), axes: Sequence[str] = XYZ, prefix: str = "gap") -> Recording:
    """Log the gap workflow: residuals before and after the selected effects, and the effects.

    Parameters
    ----------
    rec : recording to log into
    t_s : (N,) sample times, s
    residual_before, residual_after : (N, k) residual accelerations (k = len(axes))
    effects : one dict per named effect: ``name`` plus any JSON-able fields (parameters,
        scores); a ``t_s`` or ``t_start_s`` field places its annotation in time (default t_s[0])
    """
    t_s = np.asarray(t_s, dtype=np.float64)
    require_rows("gap", t_s, [("residual_before", residual_before), ("residual_after", residual_after)], len(axes))
    rec.add_part("gap", prefix)
    before, after = np.asarray(residual_before, np.float64), np.asarray(residual_after, np.float64)
    for j, ax in enumerate(axes):
        rec.send_scalars(f"{prefix}/{path_part(ax)}", t_s, np.stack([before[:, j], after[:, j]], axis=1),
                         [f"before {ax}", f"after {ax}"], [(255, 79, 216), (182, 255, 59)], [1.0, 1.5])
    rb, ra = _rms(before), _rms(after)
    doc = ["# Gap", "", "| axis | RMS before | RMS after |", "|---|---|---|"]
    doc += [f"| {ax} | {rb[j]:.4g} | {ra[j]:.4g} |" for j, ax in enumerate(axes)]
    effects = [dict(e) for e in effects]
    if effects:
        keys = sorted({k for e in effects for k in e if k != "name"})
        doc += ["", "## Named effects", "", "| effect | " + " | ".join(keys) + " |", "|---" * (len(keys) + 1) + "|"]
        doc += ["| " + " | ".join([str(e.get("name", "?"))] + [_cell(e.get(k)) for k in keys]) + " |" for e in effects]
        times = [float(e.get("t_s", e.get("t_start_s", t_s[0] if t_s.size else 0.0))) for e in effects]
        text = [f"{e.get('name', '?')}: " + ", ".join(f"{k}={_cell(v)}" for k, v in e.items() if k != "name")
                for e in effects]
        order = np.argsort(times, kind="stable")
        rec.send(f"{prefix}/log", np.asarray(times)[order], lambda i0, i1: rr.TextLog.columns(
            text=[text[i] for i in order[i0:i1]], level=["INFO"] * (i1 - i0)))
    rec.log_static(f"{prefix}/effects", rr.TextDocument("\n".join(doc), media_type=rr.MediaType.MARKDOWN))
    return rec


def _rms(a: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean(a * a, axis=0)) if len(a) else np.zeros(a.shape[1])


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, Mapping):
        return ", ".join(f"{k}={_cell(x)}" for k, x in v.items())
    if isinstance(v, (list, tuple, np.ndarray)):
        return "[" + ", ".join(_cell(float(x) if isinstance(x, (np.floating, float)) else x) for x in v) + "]"
    return str(v)
