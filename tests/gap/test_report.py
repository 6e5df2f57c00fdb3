"""GapReport is a typed, frozen record: built once, its JSON derived from its fields, its figures and
residual series beside it (GapAnalysis), and one text renderer."""

import dataclasses
import json
from functools import cache

import numpy as np
import pytest

from qlog.app.render import gap_text
from qlog.gap import ChannelGap, EffectResult, GapReport, analyse_gap
from qlog.gap.report import SCHEMA_VERSION
from qlog.gap.select import CandidateScore, Round
from qlog.sim import simulate

DRAG = {"linear_drag": {"d": [0.4, 0.4, 0.1]}}


@cache
def analysis():
    res = simulate("figure8", effects=DRAG, duration_s=12.0, imu_rate_hz=500, seed=3)
    return analyse_gap(res.flight, res.vehicle, max_effects=1)


def test_report_is_frozen_and_typed():
    rep = analysis().report
    assert isinstance(rep, GapReport) and not hasattr(rep, "extra") and not hasattr(rep, "series")
    with pytest.raises(dataclasses.FrozenInstanceError):
        rep.vehicle_fitted = "x"
    (e,) = rep.effects
    assert isinstance(e, EffectResult) and e.name == "linear_drag"
    assert isinstance(rep.gap["translational"], ChannelGap)
    assert all(isinstance(g, ChannelGap) for g in e.gaps.values())
    assert rep.ladder[0].model == () and rep.ladder[-1].model == ("linear_drag",)
    rounds = rep.selection.rounds
    assert all(isinstance(r, Round) for r in rounds)
    assert all(isinstance(c, CandidateScore) for r in rounds for c in r.candidates.values())
    assert rep.model_evaluations > 0 and rep.runtime_s > 0 and rep.png is None


def test_to_dict_is_strict_json_from_the_fields():
    rep = analysis().report
    d = json.loads(json.dumps(rep.to_dict(), allow_nan=False))
    assert list(d)[:5] == ["effects", "gap", "unexplained", "not_identifiable", "vehicle_fitted"]
    assert list(d)[-3:] == ["runtime_s", "model_evaluations", "schema_version"]
    assert d["schema_version"] == SCHEMA_VERSION == 1
    assert d["gap"]["translational"] == {"before": rep.gap["translational"].before,
                                         "after": rep.gap["translational"].after}
    assert d["effects"][0]["parameters"]["d"] == pytest.approx(list(rep.effects[0].parameters["d"]))
    assert [r["model"] for r in d["ladder"]] == [list(r.model) for r in rep.ladder]
    assert d["selection"]["rounds"][0]["model"] == []
    assert d["model_evaluations"] == rep.model_evaluations
    assert "png" not in d
    with_png = dataclasses.replace(rep, png=("a.png",)).to_dict()
    assert list(with_png)[-4:] == ["runtime_s", "png", "model_evaluations", "schema_version"]


def test_residual_series_and_evidence_sit_beside_the_report():
    an = analysis()
    s = an.series
    assert s.channel == an.problem.channels[0]
    assert s.before.shape == s.after.shape == (s.t_s.size, 3)
    assert np.sqrt(np.mean(s.after[an.problem.split.test] ** 2)) < np.sqrt(np.mean(s.before[an.problem.split.test] ** 2))
    assert an.selection.final.names == ["linear_drag"]


def test_one_text_renderer():
    text = gap_text(analysis().report.to_dict())
    assert text.startswith("sim-vs-real gap")
    assert "+ linear_drag (translational)" in text
    assert not hasattr(GapReport, "summary_lines")
