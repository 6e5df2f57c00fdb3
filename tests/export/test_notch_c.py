"""qlog.export.notch_c: the exported C99 dynamic notch, compiled with the system C compiler, against qlog's kernel.

Reference: ``notch_cascade(x, rpm_to_notch_freqs(rpm, fs, H, tau), fs, q, form, trig="fast",
dtype=np.float32)`` on a simulated figure-8 flight (5 s: the scenario needs more than 4 s).
Tolerance: max |y_C - y_qlog| <= 2e-4 RMS(x) per axis -- the float32 kernel itself sits up to
~1.5e-4 RMS from the float64 exact-trig cascade on these data, so two float32 orderings of the same
math may differ that much. The default build (RPM in double) mirrors the kernel's operation order
and is also checked bit for bit.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from qlog.export import exporter
from qlog.export.notch import NotchSettings
from qlog.export.notch_c import export_notch_c
from qlog.signal.fasttrig import SIN_APPROX_COEFFS, cos_approx_f32, sin_approx_f32, tan_approx_f32
from qlog.signal.notch import design_notch
from qlog.signal.notch_kernel import notch_cascade, rpm_to_notch_freqs

CC = shutil.which("cc") or shutil.which("gcc")
pytestmark = pytest.mark.skipif(CC is None, reason="no system C compiler (cc / gcc) on PATH")
CFLAGS = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic"]
FS, Q, H = 2000.0, 5.0, 6
RTOL_RMS = 2e-4


@pytest.fixture(scope="module")
def flight_data():
    from qlog.sim import simulate
    f = simulate("figure8", duration_s=5, seed=0).flight
    imu, mot = f.streams["imu"], f.streams["motors"]
    assert np.array_equal(imu.t_s, mot.t_s)
    x = np.hstack([imu.gyro_b_rad_s, imu.accel_b_m_s2]).astype(np.float32)
    return x, mot.rpm.astype(np.float32)


def _build(tmp: Path, formula: str, n_motors: int = 4, defines: tuple[str, ...] = ()) -> Path:
    s = NotchSettings(fs_hz=FS, q=Q, harmonics=H, n_motors=n_motors, formula=formula)
    paths = export_notch_c(s, tmp, replay=True)
    assert [p.name for p in paths] == ["qlog_notch.h", "qlog_notch.c", "qlog_notch_replay.c"]
    exe = tmp / "replay"
    subprocess.run([CC, *CFLAGS, *defines, "-o", str(exe), str(tmp / "qlog_notch.c"), str(tmp / "qlog_notch_replay.c"),
                    "-lm"], check=True, capture_output=True, text=True)
    return exe


def _run(exe: Path, x: np.ndarray, rpm: np.ndarray, tau: float) -> np.ndarray:
    d = exe.parent
    np.hstack([x, rpm]).astype(np.float32).tofile(d / "in.f32")
    subprocess.run([str(exe), str(d / "in.f32"), str(d / "out.f32"), repr(FS), repr(Q), repr(tau)], check=True,
                   capture_output=True)
    return np.fromfile(d / "out.f32", dtype=np.float32).reshape(len(x), x.shape[1])


def _reference(x, rpm, tau, formula):
    f0 = rpm_to_notch_freqs(rpm.astype(np.float64), FS, H, tau)
    return notch_cascade(x, f0, FS, Q, form=formula, trig="fast", dtype=np.float32)


@pytest.mark.parametrize("formula", ["px4", "betaflight"])
@pytest.mark.parametrize("tau", [0.0, float(np.float32(0.01))])  # the C takes tau as float32
def test_c_matches_qlog_kernel(tmp_path, flight_data, formula, tau):
    x, rpm = flight_data
    y_c = _run(_build(tmp_path, formula), x, rpm, tau)
    y_q = _reference(x, rpm, tau, formula)
    rms = np.sqrt(np.mean(x.astype(np.float64) ** 2, axis=0))
    err = np.max(np.abs(y_c.astype(np.float64) - y_q), axis=0) / rms
    assert np.all(err <= RTOL_RMS), err
    assert np.array_equal(y_c, y_q), "the default build mirrors notch_kernel's operation order bit for bit"
    # and the notches did something: the output is not the input
    assert np.max(np.abs(y_c - x), axis=0).min() > 0.05 * rms.min()


def test_float32_rpm_build_within_tolerance(tmp_path, flight_data):
    x, rpm = flight_data
    tau = float(np.float32(0.01))
    y_c = _run(_build(tmp_path, "px4", defines=("-DQLOG_NOTCH_RPM_DOUBLE=0",)), x, rpm, tau)
    y_q = _reference(x, rpm, tau, "px4")
    rms = np.sqrt(np.mean(x.astype(np.float64) ** 2, axis=0))
    assert np.all(np.max(np.abs(y_c.astype(np.float64) - y_q), axis=0) / rms <= RTOL_RMS)


def test_pass_through_keeps_state(tmp_path):
    # rpm 0, NaN and above Nyquist (harmonic k passes once k rpm / 60 >= fs / 2) in runs, two motors
    rng = np.random.default_rng(3)
    n = 3000
    x = rng.standard_normal((n, 6)).astype(np.float32)
    rpm = np.full((n, 2), 6000.0, np.float32)
    rpm[500:900] = 0.0
    rpm[1200:1300, 0] = np.nan
    rpm[1800:2400, 1] = 25000.0  # harmonics 3..6 of motor 2 at or above 1000 Hz
    rpm[2600:] = 0.0
    y_c = _run(_build(tmp_path, "px4", n_motors=2), x, rpm, 0.0)
    y_q = _reference(x, rpm, 0.0, "px4")
    assert np.array_equal(y_c, y_q)
    assert np.array_equal(y_c[500:900], x[500:900]) and np.array_equal(y_c[2600:], x[2600:])
    assert not np.array_equal(y_c[900:1200], x[900:1200])


def test_trig_and_coefficients_match_python(tmp_path):
    s = NotchSettings(fs_hz=FS, q=Q, formula="px4")
    export_notch_c(s, tmp_path)
    (tmp_path / "probe.c").write_text(
        '#include <stdio.h>\n#include <stdlib.h>\n#include "qlog_notch.h"\n'
        "int main(int argc, char **argv) {\n    int i; float c[5];\n"
        "    for (i = 1; i < argc; i++) {\n        float v = (float)atof(argv[i]);\n"
        '        int ok = qlog_notch_coefficients(v * 30.0f, 2000.0f, 5.0f, c);\n'
        '        printf("%.9g %.9g %.9g %d %.9g %.9g %.9g\\n", qlog_notch_sin_approx(v), qlog_notch_cos_approx(v),\n'
        "               qlog_notch_tan_approx(v / 4.0f), ok, c[0], c[1], c[4]);\n    }\n    return 0;\n}\n")
    exe = tmp_path / "probe"
    subprocess.run([CC, *CFLAGS, "-I", str(tmp_path), "-o", str(exe), str(tmp_path / "probe.c"),
                    str(tmp_path / "qlog_notch.c"), "-lm"], check=True, capture_output=True)
    vals = [float(np.float32(v)) for v in np.linspace(-40.0, 40.0, 161)] + [1.0, 2.5, 3.1, 33.5]
    out = subprocess.run([str(exe), *map(repr, vals)], check=True, capture_output=True, text=True).stdout
    for v, line in zip(vals, out.splitlines()):
        sin_c, cos_c, tan_c, ok, b0, b1, a2 = line.split()
        v32 = np.float32(v)
        assert np.float32(sin_c) == np.float32(sin_approx_f32(v32)), v
        assert np.float32(cos_c) == np.float32(cos_approx_f32(v32)), v
        assert np.float32(tan_c) == np.float32(tan_approx_f32(np.float32(v32 / np.float32(4)))), v
        f0 = float(v32 * np.float32(30))
        assert int(ok) == (0 < f0 < FS / 2), v
        if int(ok):
            ref = design_notch(f0, FS, Q, form="px4_fast")
            assert np.allclose([float(b0), float(b1), float(a2)], ref[[0, 1, 5]], rtol=0, atol=3e-6), v


def test_header_documents_api_and_registry(tmp_path):
    s = NotchSettings(fs_hz=1000.0, q=4.0, harmonics=3, n_motors=6, formula="betaflight",
                      rpm_smoothing_tau_s=0.02)
    (h, c) = exporter("notch_c").export(s, tmp_path, target="notch_c")
    text = h.read_text()
    for needle in ("#define QLOG_NOTCH_NUM_AXES 6", "#define QLOG_NOTCH_NUM_MOTORS 6",
                   "#define QLOG_NOTCH_NUM_HARMONICS 3", "QLOG_NOTCH_FORMULA_BETAFLIGHT",
                   "void qlog_notch_init(qlog_notch_t *s, float fs_hz, float q, float smoothing_tau_s);",
                   "void qlog_notch_set_rpm(qlog_notch_t *s, const float rpm[QLOG_NOTCH_NUM_MOTORS]);",
                   ("void qlog_notch_apply(qlog_notch_t *s, const float x[QLOG_NOTCH_NUM_AXES], "
                    "float y[QLOG_NOTCH_NUM_AXES]);")):
        assert needle in text, needle
    src = c.read_text()
    assert "malloc" not in src and "#include <math.h>" in src
    for coef in SIN_APPROX_COEFFS:  # the very constants of qlog.signal.fasttrig
        assert f"= {float(coef)!r}f;" in src
    subprocess.run([CC, *CFLAGS, "-c", "-o", str(tmp_path / "n.o"), str(c)], check=True, capture_output=True)
    with pytest.raises(ValueError, match="identifier"):
        export_notch_c(s, tmp_path, prefix="9bad")
