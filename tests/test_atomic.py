"""save_figure: one atomic PNG writer for every figure, with the permissions an ordinary new file gets."""

from __future__ import annotations

import os
import stat

import pytest
from matplotlib.figure import Figure

from qlog.atomic import save_figure


def test_png_is_written_with_the_umask_permissions(tmp_path):
    old = os.umask(0o022)
    try:
        fig = Figure(figsize=(2, 1))
        fig.add_subplot().plot([0, 1], [1, 0])
        p = save_figure(fig, tmp_path / "f.png", dpi=50)
    finally:
        os.umask(old)
    assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert stat.S_IMODE(p.stat().st_mode) == 0o644
    assert [q.name for q in tmp_path.iterdir()] == ["f.png"]


def test_failed_render_keeps_the_previous_png(tmp_path):
    target = tmp_path / "f.png"
    target.write_bytes(b"previous")

    class Broken:
        def savefig(self, *args, **kwargs):
            raise RuntimeError("render failed")

    with pytest.raises(RuntimeError):
        save_figure(Broken(), target)
    assert target.read_bytes() == b"previous"
    assert [q.name for q in tmp_path.iterdir()] == ["f.png"]
