"""What an MCAP file declares about itself, checked against what its data section held.

The data end record's CRC, the summary (statistics, chunk indexes) and its CRC, the footer and the
closing magic; and the summary's message counts as a preallocation hint before reading.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Mapping
from io import BytesIO
from pathlib import Path
from typing import Any

from qlog.io.report import ImportReport
from qlog.io.ros.mcap_records import MAGIC, OP_CHUNK_INDEX, OP_FOOTER, OP_STATISTICS, SUMMARY_OPS


def check_declared(mm: Any, pos: int, data_end: tuple[int, int], rep: ImportReport, damaged: bool, *,
                   found: Mapping[int, int], chunks: int, chunk_at: Mapping[int, int]) -> None:
    """Check the file's end (summary, footer, magic) and what it declares against what was read.

    ``pos`` is where the summary starts (just after the data end record, or the footer when there is
    none); ``damaged``: bytes of the data section were already reported lost, so missing messages are
    explained and only noted. What the data section held: ``found`` messages per channel id, ``chunks``
    chunk records, ``chunk_at`` chunk record start -> end offset.
    """
    from mcap.data_stream import ReadDataStream
    from mcap.records import ChunkIndex, Footer, Statistics

    size = len(mm)
    end_at, data_crc = data_end
    summary_at = pos
    if data_crc and not damaged and zlib.crc32(mm[:end_at]) != data_crc:
        rep.lose(8, end_at, "data section CRC mismatch (the data end record's CRC)")
        damaged = True
    stats, indexes, footer, footer_at = None, [], None, size
    while pos < size:
        op = mm[pos]
        if pos + 9 > size or (op in SUMMARY_OPS or op == OP_FOOTER) and \
                pos + 9 + struct.unpack_from("<Q", mm, pos + 1)[0] > size:
            rep.truncated_tail_bytes = size - pos
            rep.miss(size, None, "the rest of the summary, the footer and the closing magic")
            return
        if op != OP_FOOTER and op not in SUMMARY_OPS:
            rep.lose(pos, size, f"record with opcode 0x{op:02x} after the data section; expected summary "
                                f"records and the footer")
            return
        end = pos + 9 + struct.unpack_from("<Q", mm, pos + 1)[0]
        try:
            stream = ReadDataStream(BytesIO(mm[pos + 9:end]))
            if op == OP_STATISTICS:
                stats = Statistics.read(stream)
            elif op == OP_CHUNK_INDEX:
                indexes.append(ChunkIndex.read(stream))
            elif op == OP_FOOTER:
                footer, footer_at = Footer.read(stream), pos
        except Exception as e:  # noqa: BLE001 - mcap's own errors, struct/unicode errors on garbled bytes
            rep.lose(pos, end, f"summary record with opcode 0x{op:02x} unreadable ({type(e).__name__})")
        pos = end
        if op == OP_FOOTER:
            break
    if footer is None:
        rep.miss(size, None, "the footer and the closing magic")
        return
    tail = bytes(mm[pos:size])
    if tail != MAGIC:
        if MAGIC.startswith(tail):
            rep.truncated_tail_bytes = len(tail)
            rep.miss(size, pos + len(MAGIC), "the closing magic")
        else:
            rep.lose(pos, size, "the closing magic expected after the footer")
    if footer.summary_start not in (0, summary_at):
        rep.lose(footer_at, pos, f"footer: summary_start {footer.summary_start}, the summary starts at byte "
                                 f"{summary_at}")
    elif footer.summary_start and footer.summary_crc and \
            zlib.crc32(mm[summary_at:footer_at + 9 + 16]) != footer.summary_crc:
        rep.lose(summary_at, pos, "summary CRC mismatch")
    held = {c: n for c, n in found.items() if n}
    problems = []
    if stats is not None:
        declared = {c: n for c, n in stats.channel_message_counts.items() if n}
        if stats.message_count != sum(held.values()) or declared != held:
            problems.append(f"the statistics declare {stats.message_count} message(s) "
                            f"{_per_channel(declared)}; the data section holds {sum(held.values())} "
                            f"{_per_channel(held)}")
        if stats.chunk_count != chunks:
            problems.append(f"the statistics declare {stats.chunk_count} chunk(s); the data section holds "
                            f"{chunks}")
    at = {ci.chunk_start_offset: ci.chunk_start_offset + ci.chunk_length for ci in indexes}
    if indexes and at != chunk_at:
        gone = sorted(set(at) - set(chunk_at))
        problems.append(f"the chunk indexes list {len(at)} chunk(s), {len(chunk_at)} found"
                        + (f"; none at byte(s) {', '.join(map(str, gone[:5]))}" if gone else ""))
    for what in problems:
        if damaged:
            rep.notes.append(f"{what} (explained by the damage reported)")
        else:
            rep.lose(8, end_at, what)


def _per_channel(counts: dict[int, int]) -> str:
    return "(" + ", ".join(f"channel {c}: {n}" for c, n in sorted(counts.items())[:8]) + ")"


def summary_counts(path: Path) -> dict[int, int]:
    """Messages per channel from the summary's statistics record, if the file has an intact summary.

    Only a preallocation hint: every message is still read from the data section.
    """
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
        return dict(summary.statistics.channel_message_counts) if summary and summary.statistics else {}
    except Exception:  # noqa: BLE001 - a missing or damaged summary just means no hint
        return {}
