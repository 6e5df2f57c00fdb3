"""Emitted C: compiles warning-free, matches Python at float32 tolerance, learns like the Python replay."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from qlog.export.model_c import export_c, golden_inputs
from qlog.models import (
    BayesianLinearRegression,
    FeatureSpec,
    IncrementalLeastSquares,
    IncrementalSSGPR,
    SparseSpectrumGP,
)

CC = shutil.which("cc") or shutil.which("gcc")
pytestmark = pytest.mark.skipif(CC is None, reason="no system C compiler (cc or gcc) on PATH")
FLAGS = ["-std=c99", "-O2", "-Wall", "-Wextra", "-pedantic", "-Werror"]

HARNESS = r"""
#include <stdio.h>
#include <string.h>
#include "qlog_model.h"
#define NI QLOG_MODEL_N_INPUTS
#define NO QLOG_MODEL_N_OUTPUTS
static void rd(float *a, int n) { int i; for (i = 0; i < n; ++i) if (scanf("%f", &a[i]) != 1) a[i] = 0.0f; }
int main(void)
{
    static qlog_model_state s;
    char cmd[8];
    float x[NI], v[NI], y[NO], f[NO], J[NO][NI];
    int k, j;
    qlog_model_init(&s);
    while (scanf("%7s", cmd) == 1) {
        if (!strcmp(cmd, "e") || !strcmp(cmd, "sd")) {
            rd(x, NI);
            if (cmd[0] == 'e') qlog_model_eval(&s, x, f); else qlog_model_std(&s, x, f);
            for (k = 0; k < NO; ++k) printf("%.9g ", f[k]);
        }
        else if (!strcmp(cmd, "j") || !strcmp(cmd, "h")) {
            rd(x, NI);
            if (cmd[0] == 'h') { rd(v, NI); qlog_model_hvp(&s, x, v, J); } else qlog_model_jacobian(&s, x, J);
            for (k = 0; k < NO; ++k) for (j = 0; j < NI; ++j) printf("%.9g ", J[k][j]);
        }
        else if (!strcmp(cmd, "u")) { rd(x, NI); rd(y, NO); printf("%d", qlog_model_update(&s, x, y)); }
        else if (!strcmp(cmd, "d")) { rd(x, NI); rd(y, NO); printf("%d", qlog_model_downdate(&s, x, y)); }
        printf("\n");
    }
    return 0;
}
"""


def _data(n=3000, seed=0):
    rng = np.random.default_rng(seed)
    V = rng.uniform(-8, 8, (n, 3))
    return V, -0.05 * np.abs(V) * V + 0.3 * rng.standard_normal((n, 3))  # quadratic drag, m/s^2


@pytest.fixture(scope="module")
def ssgpr():
    V, y = _data()
    gp = SparseSpectrumGP(n_features=50, length_scales=7.0, sigma_f=4.0, sigma_n=0.3, optimize=False)
    return gp.fit(V, y)


def _compile(tmp: Path, *sources: Path) -> Path:
    exe = tmp / "a.out"
    r = subprocess.run([CC, *FLAGS, "-I", str(tmp), "-o", str(exe), *map(str, sources), "-lm"],
                       capture_output=True, text=True, check=False)
    assert r.returncode == 0, r.stderr
    return exe


class _C:
    """The exported model driven through a stdin/stdout harness."""

    def __init__(self, tmp: Path, model) -> None:
        export_c(model, tmp)
        (tmp / "harness.c").write_text(HARNESS)
        self.exe = _compile(tmp, tmp / "harness.c", tmp / "qlog_model.c")

    def run(self, commands: list[str]) -> list[np.ndarray]:
        r = subprocess.run([str(self.exe)], input="\n".join(commands) + "\n", capture_output=True, text=True,
                           check=True)
        return [np.array(line.split(), dtype=float) for line in r.stdout.splitlines()]


def _fmt(*arrays) -> str:
    return " ".join(repr(float(v)) for a in arrays for v in np.ravel(a))


@pytest.mark.parametrize("kind", ["ssgpr", "linear"])
def test_generated_c_compiles_and_passes_its_golden_vectors(tmp_path, ssgpr, kind):
    V, y = _data()
    model = ssgpr if kind == "ssgpr" else BayesianLinearRegression().fit(V, y)
    files = export_c(model, tmp_path, spec=FeatureSpec(("v",)),
                     target={"name": "accel", "components": list("xyz")})
    assert [f.name for f in files] == ["qlog_model.h", "qlog_model.c", "qlog_model_golden.h",
                                       "qlog_model_test.c"]
    c_src = (tmp_path / "qlog_model.c").read_text()
    assert re.findall(r"#include\s+(\S+)", c_src) == ["<math.h>", '"qlog_model.h"']
    assert "malloc" not in c_src and "double" not in c_src
    assert '"vel_w_x_m_s"' in c_src
    exe = _compile(tmp_path, files[1], files[3])
    r = subprocess.run([str(exe)], capture_output=True, text=True, check=False)
    assert r.returncode == 0, r.stdout
    assert r.stdout.startswith("ok: 0 failures")


def test_eval_jacobian_and_hvp_match_python_at_float32(tmp_path, ssgpr):
    c = _C(tmp_path, ssgpr)
    X, V = golden_inputs(ssgpr, 300, seed=11)
    out = c.run([cmd for x, v in zip(X, V) for cmd in (f"e {_fmt(x)}", f"j {_fmt(x)}", f"h {_fmt(x, v)}",
                                                         f"sd {_fmt(x)}")])
    F, J, H, S = (np.array(out[i::4]) for i in range(4))
    Fp, (_, Sp) = ssgpr.predict(X), ssgpr.predict(X, return_std=True)
    Jp, Hp = ssgpr.predict_jacobian(X).reshape(300, 9), ssgpr.predict_hvp(X, V).reshape(300, 9)
    # relative to each output's magnitude over the inputs; measured ~3e-7 for all four
    for got, want in ((F, Fp), (J, Jp), (H, Hp), (S, Sp)):
        assert np.all(np.abs(got - want).max(axis=0) <= 1e-5 * np.abs(want).max(axis=0))


def test_incremental_c_update_follows_the_python_replay(tmp_path, ssgpr):
    c = _C(tmp_path, ssgpr)
    X, _ = golden_inputs(ssgpr, 100, seed=3)
    UX, _ = golden_inputs(ssgpr, 100, seed=4)
    UY = (ssgpr.predict(UX) + 1.0).astype(np.float32).astype(float)  # a new bias to learn
    out = c.run([f"u {_fmt(x, y)}" for x, y in zip(UX, UY)] + [f"e {_fmt(x)}" for x in X]
                + [f"d {_fmt(x, y)}" for x, y in zip(UX[:50], UY[:50])] + [f"e {_fmt(x)}" for x in X])
    assert all(r.tolist() == [0.0] for r in out[:100] + out[200:250])
    inc = IncrementalSSGPR.from_model(ssgpr)
    for x, y in zip(UX, UY):
        inc.update(x, y)
    F_after, F_py = np.array(out[100:200]), inc.predict(X)
    assert np.abs(F_after - ssgpr.predict(X)).max() > 0.1  # the updates moved the model
    # float32 tolerance 1e-4 of the output scale; measured ~1e-6 (weights move by innovations)
    assert np.all(np.abs(F_after - F_py).max(axis=0) <= 1e-4 * np.abs(F_py).max(axis=0))
    for x, y in zip(UX[:50], UY[:50]):
        inc.downdate(x, y)
    F_down = np.array(out[250:])
    assert np.all(np.abs(F_down - inc.predict(X)).max(axis=0) <= 1e-4 * np.abs(F_py).max(axis=0))
    big = c.run([f"d {_fmt(X[0], [1e3, 1e3, 1e3])}"] * 2 + [f"e {_fmt(X[0])}"])
    assert big[0].tolist() == [-1.0] or big[1].tolist() == [-1.0]  # a sample not in the state is refused


def test_linear_model_learner_matches_python(tmp_path):
    V, y = _data(n=500)
    lin = BayesianLinearRegression(alpha=1.0, sigma_n=0.3).fit(V, y)
    c = _C(tmp_path, lin)
    UX, _ = golden_inputs(lin, 60, seed=2)
    UY = np.random.default_rng(0).normal(size=(60, 3)).astype(np.float32).astype(float)
    out = c.run([f"j {_fmt(UX[0])}", f"h {_fmt(UX[0], UX[1])}"] + [f"u {_fmt(x, y)}" for x, y in zip(UX, UY)]
                + [f"e {_fmt(x)}" for x in UX])
    np.testing.assert_allclose(out[0].reshape(3, 3), lin.coef_, rtol=1e-7)
    assert not out[1].any()
    inc = IncrementalLeastSquares(lin.L_, lin.phi_t_y_)
    for x, yy in zip(UX, UY):
        inc.update_features(np.append(x, 1.0), yy)
    want = np.column_stack([UX, np.ones(60)]) @ inc.coef_.T
    assert np.abs(np.array(out[62:]) - want).max() <= 1e-5 * np.abs(want).max()


def test_bad_prefix_is_refused(tmp_path, ssgpr):
    with pytest.raises(ValueError, match="C identifier"):
        export_c(ssgpr, tmp_path, prefix="9lives")
    files = export_c(ssgpr, tmp_path, prefix="drag_v1", n_golden=4, n_updates=5)
    assert (tmp_path / "drag_v1.h").read_text().count("DRAG_V1_N_BASIS 100") == 1 and len(files) == 4
