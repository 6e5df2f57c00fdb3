import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from qlog.cli import main

ROOT = Path(__file__).resolve().parents[1]


def test_demo_runs_every_pipeline_on_the_sample_logs(tmp_path):
    r = CliRunner().invoke(main, ["demo", "-o", str(tmp_path / "out"), "--samples", str(ROOT / "sample_logs"),
                                  "--json"])
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    names = [s["name"] for s in d["steps"]]
    for prefix in ("import hover", "view", "spectrogram", "notch", "fit", "export", "gap"):
        assert any(n.startswith(prefix) for n in names), (prefix, names)
    assert names[-1].startswith("gap")
    for s in d["steps"]:
        for f in s["files"]:
            assert Path(f).exists(), f
    assert (tmp_path / "out" / "demo.rrd").stat().st_size > 10_000
    # the gap runs name the effect each sample hides, and nothing else
    for sample in ("figure8_drag", "yaw_sweep_torque_bias"):
        truth = json.loads((ROOT / "sample_logs" / sample / "truth.json").read_text())["effects"]
        gap = json.loads((tmp_path / "out" / f"{sample}.gap.json").read_text())
        assert [e["name"] for e in gap["effects"]] == list(truth)


@pytest.mark.parametrize("layout", ["empty", "no_logs", "one_sample"])
def test_samples_without_sample_logs_is_one_usage_line(tmp_path, layout):
    samples = tmp_path / "samples"
    samples.mkdir()
    if layout == "no_logs":
        (samples / "a").mkdir()
        (samples / "a" / "notes.txt").write_text("no log here\n")
    elif layout == "one_sample":
        (samples / "flight.bin").write_bytes(b"\0" * 16)
    r = CliRunner().invoke(main, ["demo", "-o", str(tmp_path / "out"), "--samples", str(samples)])
    assert r.exit_code == 2, r.output
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("qlog: error: --samples "), r.stderr
    assert "expected sample folders" in lines[0]
    assert not (tmp_path / "out").exists()  # refused before anything was made
