"""Dependency-free C99 of a fitted model for the onboard controller, with golden vectors.

:func:`export_c` writes ``PREFIX.h``, ``PREFIX.c`` (float32, fixed-size arrays,
no allocation, ``<math.h>`` only), ``PREFIX_golden.h`` (inputs and float64
expected outputs with a per-value error budget) and ``PREFIX_test.c`` (checks
them; exits 1 on a violation). The C evaluates ``f_e`` (thesis (4.65)), its
Jacobian (4.66), Hessian-vector products (4.67), the predictive std, and runs
the onboard learner: rank-one Cholesky updates / downdates and the weight solve.

Float32 error budget (``u = 2^-24``, first order, every sum accumulated in
order, ``cosf``/``sinf`` within ``2u`` absolute; inputs are the float32 values,
so the golden outputs are evaluated at exactly those). For SSGPR with
``U_r = sum_j |omega_rj| (|x_j - mu_j| + |mu_j|)`` the phase error is
``|du_r| <= (d + 3) u U_r``; with ``e_r = |du_r| + 2u`` and weights ``w``,
scale ``s = sigma_f / sqrt(m)``::

    |df_k|   <= s sum_r (|w_kr| + |w_k,m+r|) e_r + (2m + 3) u sum_i |w_ki phi_i|
    |dJ_kj|  <= s sum_r |omega_rj| [(|w_kr| + |w_k,m+r|) e_r + (m + 8) u (|w_k,m+r| |c_r| + |w_kr| |s_r|)]
    |dHv_ki| <= s sum_r |omega_ri| P_r [(|w_kr| + |w_k,m+r|) e_r
                                        + (m + d + 9) u (|w_kr| |c_r| + |w_k,m+r| |s_r|)]

with ``P_r = sum_j |omega_rj v_j|``. For the linear model ``|df_k| <= (d + 3) u sum_i |w_ki phi_i|``,
``|dJ| <= u |w|`` and ``Hv = 0``. The std uses the triangular-solve backward error
``(NB + 2) u |L|``: ``|dq| <= 2 (NB + 2) u |z|^T |L^-1| |L| |z|`` plus the ``phi`` error, with
``q = |L^-1 phi|^2``. The learner moves the weights by innovations (``w += A^-1 phi e``), so
float32 keeps the offline weights' digits; its first-order budget after ``T`` updates is
derived in :meth:`_Model.after_updates` (``F_AFTER_BUDGET``). All are worst-case bounds; the
observed errors are 10-10^4 times smaller (printed by the generated test as error / budget).
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from qlog._version import __version__
from qlog.atomic import write_files_atomic
from qlog.export import _c_source as src
from qlog.models import BayesianLinearRegression, FeatureSpec, SparseSpectrumGP
from qlog.models._base import check_is_fitted
from qlog.models.incremental import IncrementalLeastSquares

NAME = "c"
U32 = 2.0 ** -24
"""Unit roundoff of float32."""


def _c_float(v: float, double: bool = False) -> str:
    v = float(v)
    if not np.isfinite(v):
        raise ValueError(f"cannot emit the non-finite value {v} to C")
    s = format(v if double else float(np.float32(v)), ".17g" if double else ".9g")
    if "." not in s and "e" not in s and "inf" not in s:
        s += ".0"
    return s if double else s + "f"


def _c_array(a: np.ndarray, double: bool = False, per_line: int = 6, indent: str = "    ") -> str:
    a = np.asarray(a, dtype=float)
    if a.ndim == 1:
        items = [_c_float(v, double) for v in a]
        lines = [", ".join(items[i:i + per_line]) for i in range(0, len(items), per_line)]
        if len(lines) <= 1:
            return "{" + (lines[0] if lines else "") + "}"
        return "{\n" + ",\n".join(indent + ln for ln in lines) + "\n" + indent[:-4] + "}"
    inner = [_c_array(row, double, per_line, indent + "    ") for row in a]
    return "{\n" + ",\n".join(indent + r for r in inner) + "\n" + indent[:-4] + "}"


class _Model:
    """The fitted attributes the C needs, in float64, plus the Python reference."""

    def __init__(self, model: Any) -> None:
        check_is_fitted(model, "coef_", "export_c")
        self.model = model
        self.kind = "ssgpr" if isinstance(model, SparseSpectrumGP) else "linear"
        if not isinstance(model, (SparseSpectrumGP, BayesianLinearRegression)):
            raise TypeError(f"cannot export a {type(model).__name__} to C")
        self.d, self.k = int(model.n_features_in_), int(model.n_outputs_)
        self.L = np.asarray(model.L_, dtype=float)
        self.nb = self.L.shape[0]
        self.b = np.asarray(model.phi_t_y_, dtype=float).reshape(self.nb, -1)
        if isinstance(model, SparseSpectrumGP):
            self.omega, self.mu = model.omega_, model.x_mean_
            self.m = self.omega.shape[0]
            self.scale = model.sigma_f_ / np.sqrt(self.m)
            self.w = np.atleast_2d(model.coef_)
            self.sigma_n = np.full(self.k, model.sigma_n_)
        else:
            c = np.atleast_2d(model.coef_)
            icpt = np.atleast_1d(model.intercept_)
            self.w = np.column_stack([c, icpt]) if model.fit_intercept else c
            self.sigma_n = np.atleast_1d(model.sigma_n_).astype(float)

    def features(self, X: np.ndarray) -> np.ndarray:
        if self.kind == "ssgpr":
            u = (X - self.mu) @ self.omega.T
            return self.scale * np.hstack([np.cos(u), np.sin(u)])
        return np.column_stack([X, np.ones(len(X))]) if self.model.fit_intercept else X

    def phase_error(self, X: np.ndarray) -> np.ndarray:
        """``e_r = |du_r| + 2u``, the float32 error of each ``cos u_r`` / ``sin u_r``: (n, m)."""
        U = (np.abs(X - self.mu) + np.abs(self.mu)) @ np.abs(self.omega).T
        return (self.d + 3) * U32 * U + 2 * U32

    def feature_error(self, X: np.ndarray) -> np.ndarray:
        """Bound on ``|phi_C(x) - phi(x)|``: (n, nb)."""
        phi = self.features(X)
        if self.kind == "linear":
            return np.zeros_like(phi)
        e = self.phase_error(X)
        return self.scale * np.hstack([e, e]) + 2 * U32 * np.abs(phi)

    def eval_budget(self, X: np.ndarray, w: np.ndarray) -> np.ndarray:
        """Budget of ``f = w phi(x)`` in float32 with weights ``w`` (k, nb): (n, k)."""
        phi = self.features(X)
        wphi = np.abs(phi) @ np.abs(w).T
        if self.kind == "linear":
            return (self.d + 3) * U32 * wphi
        m = self.m
        wsum = np.abs(w[:, :m]) + np.abs(w[:, m:])
        return self.scale * self.phase_error(X) @ wsum.T + (2 * m + 3) * U32 * wphi

    def budgets(self, X: np.ndarray, V: np.ndarray) -> dict[str, np.ndarray]:
        """Expected outputs (float64) and their float32 budgets at float32 inputs ``X``, ``V``."""
        n, d, k = X.shape[0], self.d, self.k
        phi = self.features(X)
        out = {"F": phi @ self.w.T, "F_BUDGET": self.eval_budget(X, self.w)}
        if self.kind == "ssgpr":
            m, om, s = self.m, np.abs(self.omega), self.scale
            out["J"] = self.model.predict_jacobian(X).reshape(n, k, d)
            out["HV"] = self.model.predict_hvp(X, V).reshape(n, k, d)
            e = self.phase_error(X)
            c, sn = np.abs(phi[:, :m]) / s, np.abs(phi[:, m:]) / s
            wc, ws = np.abs(self.w[:, :m]), np.abs(self.w[:, m:])  # (k, m)
            tj = (wc + ws)[None] * e[:, None, :]  # (n, k, m)
            gj = ws[None] * c[:, None, :] + wc[None] * sn[:, None, :]
            out["J_BUDGET"] = s * np.einsum("nkm,mj->nkj", tj + (m + 8) * U32 * gj, om)
            P = np.abs(V) @ om.T  # (n, m)
            gh = wc[None] * c[:, None, :] + ws[None] * sn[:, None, :]
            out["HV_BUDGET"] = s * np.einsum("nkm,mj->nkj", (tj + (m + d + 9) * U32 * gh) * P[:, None, :], om)
        else:
            out["J"] = np.broadcast_to(self.w[:, :d], (n, k, d)).copy()
            out["HV"] = np.zeros((n, k, d))
            out["J_BUDGET"] = np.broadcast_to(U32 * np.abs(self.w[:, :d]), (n, k, d)).copy()
            out["HV_BUDGET"] = np.zeros((n, k, d))
        Linv = np.linalg.inv(self.L)
        Z = phi @ Linv.T  # rows z = L^-1 phi
        q = np.sum(Z * Z, axis=1)
        skeel = np.abs(Z) @ (np.abs(Linv) @ np.abs(self.L)).T  # |L^-1| |L| |z|
        dq = 2 * (self.nb + 2) * U32 * np.sum(np.abs(Z) * skeel, axis=1)
        dq += 2 * np.sum(np.abs(Z) * (self.feature_error(X) @ np.abs(Linv).T), axis=1)
        dq += (self.nb + 1) * U32 * q
        sd = np.sqrt(1.0 + q)
        out["STD"] = sd[:, None] * self.sigma_n[None]
        out["STD_BUDGET"] = self.sigma_n[None] * (dq / (2 * sd) + 3 * U32 * sd)[:, None]
        return out

    def after_updates(self, X: np.ndarray, UX: np.ndarray, UY: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Predictions at ``X`` after the exact replay of updates ``(UX, UY)``, and their float32 budget.

        The C moves the weights by ``w_t = w_(t-1) + g_t e_t`` with ``g_t = A_t^-1 phi_t`` and the
        innovation ``e_t = y_t - phi_t^T w_(t-1)``. A first-order error ``eps_t`` made at step t
        reaches the end as ``A_T^-1 A_t eps_t`` (the steps telescope), so with
        ``G = phi(x)^T A_T^-1`` the budget sums, per step: ``|G A_t| u (|g_t e_t| + |w_t|)`` (rounding
        of the weight update), ``(|G| |dL| |L^T g| + |G L| |dL^T| |g|) |e_t|`` (the factor's
        accumulated error, modelled as ``|dL_t| <= (NB + 2)(t + 2) u |L_t|``: rotations and the
        two substitutions perturb L entrywise), ``|G phi_t| |de_t|`` (the innovation) and the float32
        feature error as a data perturbation; plus ``|G A_0| u |w_0|`` and the evaluation.
        """
        inc = IncrementalLeastSquares(self.L, self.b)
        phi_x = self.features(X)
        Phi_u, dPhi_u = self.features(UX), self.feature_error(UX)
        w_prev = self.w
        steps = []
        for t, (phi, y) in enumerate(zip(Phi_u, UY)):
            e = y - w_prev @ phi
            inc.update_features(phi, y)
            w = inc.coef_[None] if inc.coef_.ndim == 1 else inc.coef_
            A = inc.L_ @ inc.L_.T
            g = np.linalg.solve(A, phi)
            de = (self.nb + 1) * U32 * (np.abs(y) + np.abs(w_prev) @ np.abs(phi))
            steps.append((t, phi, A, inc.L_.copy(), g, e, de, w))
            w_prev = w
        A_T = steps[-1][2] if steps else self.L @ self.L.T
        w_T = w_prev
        G = np.linalg.solve(A_T, phi_x.T).T  # (n, nb)
        aG = np.abs(G)
        budget = np.abs(G @ (self.L @ self.L.T)) @ (U32 * np.abs(self.w)).T
        for (t, phi, A, L, g, e, de, w), dphi in zip(steps, dPhi_u):
            dL = (self.nb + 2) * (t + 2) * U32 * np.abs(L)
            ae = np.abs(e)
            budget += np.abs(G @ A) @ (U32 * (np.outer(np.abs(g), ae) + np.abs(w).T))
            budget += np.outer(aG @ dL @ np.abs(L.T @ g) + np.abs(G @ L) @ dL.T @ np.abs(g), ae)
            Gphi = np.abs(G @ phi)
            r = np.abs(UY[t] - w_T @ phi)
            budget += np.outer(Gphi, de) + np.outer(aG @ dphi, r) + np.outer(Gphi, np.abs(w_T) @ dphi)
        return phi_x @ w_T.T, budget + self.eval_budget(X, w_T)


def export_c(model: Any, out_dir: str | Path, prefix: str = "qlog_model", *, spec: FeatureSpec | None = None,
             target: Mapping[str, Any] | None = None, n_golden: int = 32, n_updates: int = 100,
             seed: int = 0) -> list[Path]:
    """Write the C99 evaluation and learner of a fitted model, with golden vectors.

    Parameters
    ----------
    model : SparseSpectrumGP, BayesianLinearRegression or LoadedModel
        Fitted; a :class:`~qlog.export.model_json.LoadedModel` also supplies ``spec`` and ``target``.
    out_dir : path
        Directory to write into (created).
    prefix : str
        C identifier prefixing every symbol and file name.
    spec : FeatureSpec, optional
        Input names for the generated documentation.
    target : mapping, optional
        ``name``, ``unit``, ``components`` of the output.
    n_golden, n_updates : int
        Golden evaluation points and golden learner updates.
    seed : int
        Seed of the golden inputs.

    Returns
    -------
    list of Path
        ``PREFIX.h``, ``PREFIX.c``, ``PREFIX_golden.h``, ``PREFIX_test.c``.
    """
    if hasattr(model, "model") and hasattr(model, "spec"):
        spec = spec if spec is not None else model.spec
        target = target if target is not None else model.target
        model = model.model
    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", prefix):
        raise ValueError(f"prefix must be a C identifier, got {prefix!r}")
    mdl = _Model(model)
    if spec is not None and spec.n_inputs != mdl.d:
        raise ValueError(f"the spec has {spec.n_inputs} columns; the model has {mdl.d} inputs")
    tgt = dict(target or {})
    in_names = spec.names if spec is not None else [f"x{j + 1}" for j in range(mdl.d)]
    in_units = [c.unit for c in spec.columns] if spec is not None else [""] * mdl.d
    out_names = list(tgt.get("components") or [f"y{i + 1}" for i in range(mdl.k)])
    if len(out_names) != mdl.k:
        raise ValueError(f"target has {len(out_names)} components; the model has {mdl.k} outputs")
    subs = {
        "@P@": prefix, "@U@": prefix.upper(), "@VERSION@": __version__, "@KIND@": mdl.kind,
        "@NI@": str(mdl.d), "@NO@": str(mdl.k), "@NB@": str(mdl.nb),
        "@TARGET@": f"{tgt.get('name', 'y')} [{tgt.get('unit', '')}] {tgt.get('frame', '')}".strip(),
        "@INPUT_DOC@": "".join(f" *   {j}: {n} [{u}]\n" for j, (n, u) in enumerate(zip(in_names, in_units))),
        "@OUTPUT_DOC@": "".join(f" *   {i}: {n}\n" for i, n in enumerate(out_names)),
        "@INPUT_NAMES@": ", ".join(f'"{n}"' for n in in_names),
        "@OUTPUT_NAMES@": ", ".join(f'"{n}"' for n in out_names),
        "@SIGMA_N@": _c_array(mdl.sigma_n), "@W0@": _c_array(mdl.w), "@B0@": _c_array(mdl.b),
        "@L0@": _c_array(np.tril(mdl.L)), "@N_SAMPLES@": str(int(model.n_samples_)),
        "@DOWNDATE_MARGIN@": _c_float(min(0.25, 64 * mdl.nb * U32))[:-1],
    }
    if mdl.kind == "ssgpr":
        subs["@EXTRA_DEFINES@"] = f"#define {prefix.upper()}_N_FREQUENCIES {mdl.m}\n"
        body = src.SSGPR.replace("@OMEGA@", _c_array(mdl.omega)).replace("@X_MEAN@", _c_array(mdl.mu)) \
            .replace("@SCALE@", _c_float(mdl.scale))
    else:
        subs["@EXTRA_DEFINES@"] = ""
        icpt = "    phi[NI] = 1.0f;\n" if model.fit_intercept else ""
        body = src.LINEAR.replace("@INTERCEPT_FEATURE@", icpt)

    def fill(text: str) -> str:
        for key, val in subs.items():
            text = text.replace(key, val)
        return text

    c_text = fill(src.COMMON.replace("@MODEL_DATA@", body))
    golden = _golden(mdl, prefix.upper(), n_golden, n_updates, seed)
    files: dict[str, str | bytes] = {f"{prefix}.h": fill(src.HEADER), f"{prefix}.c": c_text,
                                     f"{prefix}_golden.h": golden, f"{prefix}_test.c": fill(src.TEST)}
    # all four staged before any is renamed in: a failed export leaves an existing folder's files as they were
    return write_files_atomic(out_dir, files)


def golden_inputs(model: Any, n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Float32-representable inputs ``X`` (n, d) around the training data and directions ``V`` (n, d)."""
    rng = np.random.default_rng(seed)
    d = int(model.n_features_in_)
    mu = getattr(model, "x_mean_", np.zeros(d))
    sd = getattr(model, "x_scale_", np.ones(d))
    X = (mu + 1.5 * sd * rng.standard_normal((n, d))).astype(np.float32).astype(float)
    V = rng.standard_normal((n, d)).astype(np.float32).astype(float)
    return X, V


def _golden(mdl: _Model, U: str, n: int, n_updates: int, seed: int) -> str:
    X, V = golden_inputs(mdl.model, n, seed)
    ref = mdl.budgets(X, V)
    UX, _ = golden_inputs(mdl.model, n_updates, seed + 1)
    UY = (mdl.features(UX) @ mdl.w.T + mdl.sigma_n * np.random.default_rng(seed + 2).standard_normal(
        (n_updates, mdl.k))).astype(np.float32).astype(float)
    F_after, B_after = mdl.after_updates(X, UX, UY)
    lines = [f"/* Golden vectors generated by qlog {__version__}: float32 inputs, float64 expected outputs,",
             " * per-value float32 error budgets (derivation in qlog/export/model_c.py). */",
             f"#ifndef {U}_GOLDEN_H", f"#define {U}_GOLDEN_H", "",
             f"#define {U}_GOLDEN_N {n}", f"#define {U}_GOLDEN_N_UPDATES {n_updates}", ""]

    def arr(ctype: str, name: str, a: np.ndarray, dims: str) -> None:
        lines.append(f"static const {ctype} {U}_GOLDEN_{name}{dims} = {_c_array(a, ctype == 'double')};")

    NI, NO = f"[{U}_N_INPUTS]", f"[{U}_N_OUTPUTS]"
    arr("float", "X", X, f"[{U}_GOLDEN_N]{NI}")
    arr("float", "V", V, f"[{U}_GOLDEN_N]{NI}")
    for key in ("F", "F_BUDGET", "STD", "STD_BUDGET"):
        arr("double", key, ref[key], f"[{U}_GOLDEN_N]{NO}")
    for key in ("J", "J_BUDGET", "HV", "HV_BUDGET"):
        arr("double", key, ref[key], f"[{U}_GOLDEN_N]{NO}{NI}")
    arr("float", "UPD_X", UX, f"[{U}_GOLDEN_N_UPDATES]{NI}")
    arr("float", "UPD_Y", UY, f"[{U}_GOLDEN_N_UPDATES]{NO}")
    arr("double", "F_AFTER", F_after, f"[{U}_GOLDEN_N]{NO}")
    arr("double", "F_AFTER_BUDGET", B_after, f"[{U}_GOLDEN_N]{NO}")
    lines += ["", f"#endif /* {U}_GOLDEN_H */", ""]
    return "\n".join(lines)


def export(model: Any, path: str | Path, **options: Any) -> list[Path]:
    """Registry entry point (:data:`qlog.export.EXPORTERS`): :func:`export_c` into directory ``path``."""
    return export_c(model, path, **options)
