"""Dependency-free C99 of qlog's dynamic notch, for embedding in firmware.

:func:`export_notch_c` fills the templates in ``qlog/export/c/`` and writes ``PREFIX.h`` and
``PREFIX.c`` (and, with ``replay=True``, ``PREFIX_replay.c``, a command-line tool that filters a
binary float32 file). The C is the
Python kernel ``notch_cascade(x, rpm_to_notch_freqs(rpm, fs, H, tau), fs, q, form, trig="fast",
dtype=np.float32)`` sample by sample:

- the RPM of every motor is smoothed, s += a (rpm - s), a = 1 - exp(-1 / (fs tau)), s starting
  at the first sample (tau = 0: no smoothing);
- one Direct Form I biquad (thesis A.1) per motor per harmonic, motor-major
  (m1h1, m1h2, ..., m1hH, m2h1, ...), applied in sequence to each of the 6 axes, never
  multiplied out; coefficients recomputed every sample from f0 = s / 60 * k with the fast
  trigonometric approximations of :mod:`qlog.signal.fasttrig` (the same constants, printed
  exactly), in the PX4 form (A.2-A.3, beta = tan_approx(w / 2Q)) or the Betaflight form
  (A.4-A.5, beta = sin_approx(w) / 2Q);
- a notch with f0 <= 0, NaN, or f0 >= fs/2 passes its input through for that sample and keeps
  its state.

The filter arithmetic is float32 in the operation order documented in
:mod:`qlog.signal.notch_kernel`, and by default (``PREFIX_RPM_DOUBLE 1``) the RPM smoothing and
f0 = s k / 60 are double as in the Python reference, so the output is bit-identical to the
kernel's float32 run; ``-DPREFIX_RPM_DOUBLE=0`` makes those float32 too (within 2e-4 of the
signal RMS in the tests). ``-ffp-contract=off`` (the default of ``-std=c99``; never use
``-ffast-math``) keeps the compiler from fusing operations into FMAs. ``<math.h>`` is used once,
for ``exp`` in ``init``. Coefficients of a notch whose f0 did not change since the previous
sample are reused, as in the kernel (bit-identical to recomputing them).
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from qlog._version import __version__
from qlog.export.notch import NotchSettings, as_settings, write_atomic
from qlog.signal.fasttrig import PI_F32, SIN_APPROX_COEFFS, SIN_APPROX_INPUT_LIMIT

NAME = "notch_c"
NUM_AXES = 6
TEMPLATES = {"h": "notch.h.in", "c": "notch.c.in", "replay": "notch_replay.c.in"}
"""The C templates in qlog/export/c/ (``@P@`` = prefix, ``@U@`` = its upper case)."""


def _template(key: str) -> str:
    return resources.files("qlog.export").joinpath("c", TEMPLATES[key]).read_text(encoding="utf-8")


def _c_float(v: float) -> str:
    """Exact float32 literal (C99 hexadecimal)."""
    mant, exp = float(np.float32(v)).hex().split("p")
    return f"{mant.rstrip('0')}p{exp}f"


def _c_decimal(v: float) -> str:
    s = format(float(np.float32(v)), ".9g")
    return s if ("." in s or "e" in s) else s + ".0"


def render_notch_c(settings: NotchSettings | Mapping[str, Any], prefix: str = "qlog_notch") -> dict[str, str]:
    """File name -> text of the header, the source and the replay tool."""
    s = as_settings(settings)
    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", prefix):
        raise ValueError(f"prefix must be a C identifier, got {prefix!r}")
    pi = float(PI_F32)
    c3, c5, c7, c9 = (repr(float(c)) for c in SIN_APPROX_COEFFS)
    subs = {
        "@P@": prefix, "@U@": prefix.upper(), "@VERSION@": __version__,
        "@NA@": str(NUM_AXES), "@NM@": str(s.n_motors), "@NH@": str(s.harmonics),
        "@FORM@": s.formula.upper(),
        "@FORM_DOC@": ("PX4 form, thesis A.2-A.3, beta = tan(w/2Q)" if s.formula == "px4"
                       else "Betaflight form, thesis A.4-A.5, beta = sin(w)/2Q"),
        "@FS@": f"{s.fs_hz:g}", "@Q@": f"{s.q:g}", "@TAU@": f"{s.rpm_smoothing_tau_s:g}",
        "@FS_F@": _c_decimal(s.fs_hz) + "f", "@Q_F@": _c_decimal(s.q) + "f",
        "@TAU_F@": _c_decimal(s.rpm_smoothing_tau_s) + "f",
        "@PI@": _c_float(pi), "@TWO_PI@": _c_float(2.0 * pi), "@HALF_PI@": _c_float(0.5 * pi),
        "@C3@": c3, "@C5@": c5, "@C7@": c7, "@C9@": c9, "@LIMIT1@": str(SIN_APPROX_INPUT_LIMIT + 1),
    }

    def fill(text: str) -> str:
        for key, val in subs.items():
            text = text.replace(key, val)
        return text

    return {f"{prefix}.h": fill(_template("h")), f"{prefix}.c": fill(_template("c")),
            f"{prefix}_replay.c": fill(_template("replay"))}


def export_notch_c(settings: NotchSettings | Mapping[str, Any], out_dir: str | Path, prefix: str = "qlog_notch",
                   *, replay: bool = False) -> list[Path]:
    """Write the C99 dynamic notch for ``settings``.

    Parameters
    ----------
    settings : NotchSettings or mapping
        ``n_motors``, ``harmonics`` and ``formula`` fix the code; ``fs_hz``, ``q`` and
        ``rpm_smoothing_tau_s`` become the ``PREFIX_DEFAULT_*`` macros (``init`` takes them at run time).
    out_dir : path
        Directory to write into (created).
    prefix : str
        C identifier prefixing every symbol and file name.
    replay : bool
        Also write ``PREFIX_replay.c``, a file-to-file filter tool (used by the tests and the benchmark).

    Returns
    -------
    list of Path
        ``PREFIX.h``, ``PREFIX.c`` (and ``PREFIX_replay.c``), each written atomically.
    """
    files = render_notch_c(settings, prefix)
    if not replay:
        files.pop(f"{prefix}_replay.c")
    out = Path(out_dir)
    return [write_atomic(out / name, text) for name, text in files.items()]


def export(settings: NotchSettings | Mapping[str, Any], path: str | Path, **options: Any) -> list[Path]:
    """Registry entry point (:data:`qlog.export.EXPORTERS`): :func:`export_notch_c` into directory ``path``."""
    options.pop("target", None)
    return export_notch_c(settings, path, **options)


__all__ = ["NUM_AXES", "export_notch_c", "render_notch_c"]
