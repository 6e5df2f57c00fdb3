"""Python warnings (numpy, scipy, numba) never reach a user's terminal without --debug."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
from click.testing import CliRunner

import qlog.app.render
from qlog.cli import main
from qlog.fit.report import calibration

SAMPLE = Path(__file__).resolve().parents[1] / "sample_logs" / "figure8_drag" / "flight.qlog"


def _warning_info_text(*args, **kwargs):
    warnings.warn("overflow encountered in multiply", RuntimeWarning, stacklevel=1)
    return "rendered"


def test_a_warning_inside_a_command_is_silent_without_debug(monkeypatch):
    monkeypatch.setattr(qlog.app.render, "info_text", _warning_info_text)
    # record=True stands in for the terminal: anything recorded here would have been printed
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        r = CliRunner().invoke(main, ["info", str(SAMPLE)])
    assert r.exit_code == 0, r.output
    assert not caught, [str(w.message) for w in caught]
    assert "Warning" not in r.stderr and "overflow" not in r.stderr, r.stderr


def test_debug_shows_the_warning(monkeypatch):
    monkeypatch.setattr(qlog.app.render, "info_text", _warning_info_text)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        r = CliRunner().invoke(main, ["--debug", "info", str(SAMPLE)])
    assert r.exit_code == 0, r.output
    assert any("overflow" in str(w.message) for w in caught)


def test_calibration_of_a_certain_wrong_model_is_none_not_an_overflow():
    y = np.ones((50, 3))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = calibration(y, np.zeros_like(y), np.zeros_like(y))
    assert out.to_dict()["msse"] == [None, None, None]
    assert out.to_dict()["within_1sigma"] == [0.0, 0.0, 0.0]
