"""Library entry points behind ``qlog spectrogram`` and ``qlog notch``."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

from .flight import Flight
from .signal.spectrogram import compute_spectrogram, score_spectrogram


def pick_motors(flight: Flight, motors: str = "motors") -> str:
    """The motors stream to take rotor speeds from: ``motors`` if it has RPM, else a stream that does."""
    m = flight.get(motors)
    if m is not None and getattr(m, "rpm", None) is not None:
        return motors
    for name, s in flight.streams.items():
        if s.kind == "motors" and getattr(s, "rpm", None) is not None:
            return name
    return motors


def spectrogram(flight: Flight, axes: Sequence[str] | None = None, harmonics: int = 6,
                window_s: float | None = None, png: str | Path | None = None,
                stream: str = "imu") -> dict[str, Any]:
    """Spectrogram report of ``flight`` (JSON-able) and optionally its PNG.

    Rotor lines come from the first motors stream with RPM; the report says which.
    """
    motors = pick_motors(flight)
    res = compute_spectrogram(flight, tuple(axes) if axes else None, harmonics, window_s, stream=stream,
                              motors=motors)
    out = score_spectrogram(res)
    if png is not None:
        from .viz.spectrogram_png import write_spectrogram_png

        out["png"] = str(write_spectrogram_png(res, png))
    return out
