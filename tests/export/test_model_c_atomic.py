"""A failed C export leaves an existing output folder's files as they were (no compiler needed)."""

from __future__ import annotations

import errno
import os

import numpy as np
import pytest
from click.testing import CliRunner

import qlog.atomic
from qlog.cli import main
from qlog.export import save_model
from qlog.models import SparseSpectrumGP

TARGET = {"name": "accel_disturbance_w", "unit": "m/s^2", "components": ["x", "y", "z"], "frame": "world ENU"}


@pytest.fixture(scope="module")
def model_json(tmp_path_factory):
    rng = np.random.default_rng(0)
    V = rng.uniform(-6, 6, (300, 3))
    y = -0.04 * np.abs(V) * V + 0.1 * rng.standard_normal((300, 3))
    gp = SparseSpectrumGP(n_features=8, length_scales=4.0, sigma_f=2.0, sigma_n=0.1, optimize=False).fit(V, y)
    return save_model(gp, tmp_path_factory.mktemp("m") / "model.json", target=TARGET)


@pytest.mark.parametrize("fail_at", [1, 3, 4])
def test_a_failed_export_leaves_the_old_files_intact(tmp_path, model_json, monkeypatch, fail_at):
    out = tmp_path / "c"
    r = CliRunner().invoke(main, ["export", str(model_json), "--c", str(out)])
    assert r.exit_code == 0, r.output
    (out / "notes.txt").write_text("mine\n")
    for p in out.iterdir():
        p.write_text(f"old {p.name}\n")
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert len(before) == 5

    calls = {"n": 0}
    real_fsync = os.fsync

    def failing_fsync(fd):
        calls["n"] += 1
        if calls["n"] == fail_at:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real_fsync(fd)

    monkeypatch.setattr(qlog.atomic.os, "fsync", failing_fsync)
    r = CliRunner().invoke(main, ["export", str(model_json), "--c", str(out)])
    assert r.exit_code == 2, r.output
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("qlog: error: ") and "No space left" in lines[0], r.stderr
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # nothing replaced, no temporaries


def test_export_writes_the_four_files(tmp_path, model_json):
    out = tmp_path / "c"
    r = CliRunner().invoke(main, ["export", str(model_json), "--c", str(out), "--prefix", "m"])
    assert r.exit_code == 0, r.output
    assert sorted(p.name for p in out.iterdir()) == ["m.c", "m.h", "m_golden.h", "m_test.c"]
    assert (out / "m.h").stat().st_mode & 0o777 == 0o666 & ~_umask()


def _umask() -> int:
    m = os.umask(0)
    os.umask(m)
    return m
