"""Text rendering of ``qlog info``: columns stay aligned whatever the stream names."""

from __future__ import annotations

from qlog.app.render import info_text


def test_stream_columns_fit_the_longest_name():
    row = {"rows": 10, "rate_hz": 125.0, "duration_s": 1.0, "fields": ["q_wb"]}
    d = {"path": "x.ulg", "format": "ulog", "status": "complete", "duration_s": 1.0, "clock": "boot",
         "streams": {"imu": dict(row, rows=2028), "odometry_groundtruth_att": row}}
    lines = [ln for ln in info_text(d).splitlines() if " rows " in ln]
    assert len(lines) == 2
    assert len({ln.index(" rows ") for ln in lines}) == 1, lines  # the row counts line up
    assert "odometry_groundtruth_att " in lines[1]
