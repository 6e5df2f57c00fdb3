"""head_bytes: the importers' detection reads a prefix of regular files only."""

from __future__ import annotations

import os

from qlog.io.sniff import head_bytes


def test_prefix_of_a_regular_file(tmp_path):
    p = tmp_path / "f"
    p.write_bytes(b"ULog\x01\x12\x35rest")
    assert head_bytes(p, 4) == b"ULog"
    assert head_bytes(p, 100) == b"ULog\x01\x12\x35rest"


def test_folders_missing_paths_and_fifos_give_nothing_without_opening(tmp_path):
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)  # opening it for reading would block: head_bytes must not
    assert head_bytes(fifo, 8) == b""
    assert head_bytes(tmp_path, 8) == b""
    assert head_bytes(tmp_path / "absent", 8) == b""
