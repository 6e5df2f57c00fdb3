"""model.json: exact round trip, schema conformance, versioning, atomic writes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from qlog.errors import FormatError, QlogError, SchemaError
from qlog.export import EXPORTERS, exporter
from qlog.export.model_json import VERSION, load_model, save_model
from qlog.models import BayesianLinearRegression, FeatureSpec, SparseSpectrumGP

SCHEMA = Path(__file__).resolve().parents[2] / "schemas" / "model.schema.json"
TARGET = {"name": "accel_disturbance_w", "unit": "m/s^2", "components": ["x", "y", "z"], "frame": "world ENU"}


def _data(n=400, seed=0):
    rng = np.random.default_rng(seed)
    V = rng.uniform(-6, 6, (n, 3))
    return V, -0.04 * np.abs(V) * V + 0.1 * rng.standard_normal((n, 3))


@pytest.fixture(scope="module")
def ssgpr():
    V, y = _data()
    gp = SparseSpectrumGP(n_features=12, length_scales=4.0, sigma_f=2.0, sigma_n=0.1, optimize=False)
    return gp.fit(V, y)


def _check(doc, schema, defs, where="$"):
    """Minimal JSON-schema check: required keys, const, enum, types, $ref, array items."""
    if "$ref" in schema:
        schema = {**defs[schema["$ref"].split("/")[-1]], **{k: v for k, v in schema.items() if k != "$ref"}}
    types = schema.get("type")
    if types is not None:
        py = {"object": dict, "array": list, "string": str, "boolean": bool, "null": type(None),
              "integer": int, "number": (int, float)}
        ok = any(isinstance(doc, py[t]) and not (t in ("integer", "number") and isinstance(doc, bool))
                 for t in ([types] if isinstance(types, str) else types))
        assert ok, f"{where}: {type(doc).__name__} is not {types}"
    if "const" in schema:
        assert doc == schema["const"], where
    if "enum" in schema:
        assert doc in schema["enum"], where
    if isinstance(doc, dict):
        for key in schema.get("required", []):
            assert key in doc, f"{where}: missing {key}"
        for key, sub in schema.get("properties", {}).items():
            if key in doc:
                _check(doc[key], sub, defs, f"{where}.{key}")
    if isinstance(doc, list) and "items" in schema:
        for i, item in enumerate(doc):
            _check(item, schema["items"], defs, f"{where}[{i}]")


@pytest.mark.parametrize("kind", ["ssgpr", "linear"])
def test_round_trip_is_exact_and_follows_the_schema(tmp_path, ssgpr, kind):
    V, y = _data()
    model = ssgpr if kind == "ssgpr" else BayesianLinearRegression(alpha=0.5).fit(V, y[:, 0])
    target = TARGET if kind == "ssgpr" else {"name": "accel_disturbance_x", "unit": "m/s^2"}
    path = save_model(model, tmp_path / "model.json", spec=FeatureSpec(("v",)), target=target,
                      meta={"flights": ["a.qlog"]})
    doc = json.loads(path.read_text())
    schema = json.loads(SCHEMA.read_text())
    _check(doc, schema, schema["$defs"])
    _check(doc[kind], schema["properties"][kind], schema["$defs"], kind)
    loaded = load_model(path)
    m = loaded.model
    assert type(m) is type(model)
    Vq = np.random.default_rng(1).uniform(-8, 8, (20, 3))
    np.testing.assert_array_equal(m.predict(Vq), model.predict(Vq))
    np.testing.assert_array_equal(m.predict(Vq, return_std=True)[1], model.predict(Vq, return_std=True)[1])
    assert loaded.spec.quantities == ("v",) and loaded.meta == {"flights": ["a.qlog"]}
    assert loaded.target["unit"] == "m/s^2"
    assert [c["name"] for c in doc["inputs"]] == ["vel_w_x_m_s", "vel_w_y_m_s", "vel_w_z_m_s"]
    if kind == "ssgpr":
        np.testing.assert_array_equal(m.omega_, model.omega_)
        np.testing.assert_array_equal(m.L_, model.L_)
        np.testing.assert_array_equal(m.predict_hessian(Vq), model.predict_hessian(Vq))
        assert doc["inputs"][0]["mean"] == model.x_mean_[0]  # the SSGPR normalisation is in the file
    else:
        assert doc["single_output"] and np.ndim(m.coef_) == 1
        np.testing.assert_array_equal(m.coef_stderr_, model.coef_stderr_)


def test_another_version_is_a_clear_error(tmp_path, ssgpr):
    path = save_model(ssgpr, tmp_path / "model.json")
    doc = json.loads(path.read_text())
    doc["version"] = VERSION + 1
    path.write_text(json.dumps(doc))
    with pytest.raises(SchemaError) as err:
        load_model(path)
    assert f"version {VERSION + 1}" in str(err.value) and f"reads version {VERSION}" in str(err.value)
    assert str(path) in str(err.value) and isinstance(err.value, QlogError)


@pytest.mark.parametrize("edit, error, match", [
    (lambda d: d.update(schema="qlog.flight"), SchemaError, "expected 'qlog.model'"),
    (lambda d: d["ssgpr"].update(omega=[[1.0]]), SchemaError, "omega has shape"),
    (lambda d: d["ssgpr"].pop("cholesky"), SchemaError, "missing key 'cholesky'"),
    (lambda d: d.update(kind="forest"), SchemaError, "kind 'forest'"),
])
def test_malformed_files_are_schema_errors(tmp_path, ssgpr, edit, error, match):
    path = save_model(ssgpr, tmp_path / "model.json")
    doc = json.loads(path.read_text())
    edit(doc)
    path.write_text(json.dumps(doc))
    with pytest.raises(error, match=match):
        load_model(path)


def test_unreadable_files_are_format_errors(tmp_path):
    with pytest.raises(FormatError, match="no such file"):
        load_model(tmp_path / "missing.json")
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(FormatError, match="not JSON"):
        load_model(tmp_path / "bad.json")


def test_write_is_atomic(tmp_path, ssgpr):
    path = save_model(ssgpr, tmp_path / "model.json")
    before = path.read_bytes()
    with pytest.raises(ValueError):
        save_model(ssgpr, path, meta={"bad": float("nan")})  # not JSON: nothing replaced
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.json"]
    with pytest.raises(ValueError, match="components"):
        save_model(ssgpr, path, target={"name": "a", "unit": "m", "components": ["x"]})


def test_registry_exports_lazily(tmp_path, ssgpr):
    assert {"json", "c"} <= set(EXPORTERS)
    files = exporter("json").export(ssgpr, tmp_path / "m.json", target=TARGET)
    assert files == [tmp_path / "m.json"] and load_model(files[0]).target["components"] == ["x", "y", "z"]
    with pytest.raises(ValueError, match="unknown exporter"):
        exporter("onnx")
    with pytest.raises(TypeError, match="cannot export"):
        save_model(object(), tmp_path / "x.json")


def test_a_spec_with_a_mean_but_no_std_exports_without_input_statistics():
    from qlog.export.model_json import model_to_dict
    V, y = _data()
    lin = BayesianLinearRegression(alpha=1.0).fit(V, y)
    doc = model_to_dict(lin, FeatureSpec(("v",), mean=(0.0, 0.0, 0.0)), TARGET)
    assert len(doc["inputs"]) == 3
    assert all("mean" not in c and "std" not in c for c in doc["inputs"])
