"""From decoded SD-log records to a Flight: streams in SI units, and the import report."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from qlog._version import __version__
from qlog.errors import FormatError, SchemaError
from qlog.flight import STREAM_TYPES, Flight, FlightMeta, Source, kind_of
from qlog.io import ImportOptions
from qlog.io.report import ImportReport, StreamReport, finish_report, sanitize_time
from qlog.io.sdlog.decode import Decoded
from qlog.io.sdlog.layout import TYPE_NAMES, Layout, RecordSpec
from qlog.schema import field_columns, stream_fields


def time_order(t: np.ndarray, keep: str) -> tuple[np.ndarray | None, int, int]:
    """Index making stamps strictly increasing (None if they already are), duplicates, out-of-order.

    ``keep="first"`` is :func:`qlog.io.report.sanitize_time`; ``"last"`` keeps the last of equal stamps.
    """
    if t.size < 2 or np.all(t[1:] > t[:-1]):
        return None, 0, 0
    return sanitize_time(t) if keep == "first" else keep_last(t)


def keep_last(t: np.ndarray) -> tuple[np.ndarray, int, int]:
    """Like :func:`qlog.io.report.sanitize_time`, but of equal stamps the last sample is kept."""
    out_of_order = int(np.count_nonzero(np.diff(t) < 0))
    order = np.argsort(t, kind="stable") if out_of_order else np.arange(t.size)
    ts = t[order]
    keep = np.ones(ts.size, dtype=bool)
    keep[:-1] = ts[1:] != ts[:-1]
    return order[keep], int(np.count_nonzero(~keep)), out_of_order


def assemble_flight(path: Path, dec: Decoded, layout: Layout, scales: dict[str, float],
                    options: ImportOptions) -> Flight:
    """Build the streams and the import report from the decoded records."""
    schema = layout.schema
    if dec.t_first is None or dec.records_read == 0:
        raise FormatError(path, f"no consistent {layout.name} records", offset=0)
    unit = {1: "ns", 1000: "us", 1_000_000: "ms"}[schema.time_unit_ns]
    per_s = float(1_000_000_000 // schema.time_unit_ns)  # divide, so that t_s = (t_us - t0_us) / 1e6 exactly
    timed = [r for r in schema.records if r.time_field]
    inherit = [(r, r.time_from) for r in schema.records if r.time_from]
    rep = ImportReport(format="sdlog", layout=layout.name, notes=list(dec.notes))
    rep.time_source = ("record timestamps (" + ", ".join(f"type {r.type_id} {r.name}" for r in timed) + ")"
                       + "".join(f"; type {r.type_id} takes the preceding type "
                                 f"{schema.record(parent).type_id}'s time" for r, parent in inherit))
    rep.conversions.append(f"time {unit} since boot -> s since the first record "
                           f"(t0_ns = first stamp x {schema.time_unit_ns})")
    streams = {}
    for r in schema.records:
        if r.stream is None:
            if dec.counts[r.name]:
                rep.skip(f"type {r.type_id} ({r.name}) records are not mapped to a stream", dec.counts[r.name])
            continue
        if dec.orphans[r.name]:
            rep.skip(f"{r.name}: its {r.time_from} record was lost, so it has no time", dec.orphans[r.name])
        t_raw = dec.take(r.name, r.time_field or "#t")
        if r.time_field:
            index, dup, ooo = time_order(t_raw, keep="first")
            handling = "record stamps; out-of-order samples sorted, of duplicated stamps the first kept"
            why = f"{r.name}: duplicated stamp (first kept)"
        else:
            index, dup, ooo = time_order(t_raw, keep="last")
            handling = (f"time of the preceding {r.time_from} record; of {r.name} records sharing one "
                        f"{r.time_from} time the last is kept (the command then in force)")
            why = f"{r.name}: shares its {r.time_from} time with a later {r.name} record (last kept)"
        rep.skip(why, dup)
        if not t_raw.size:
            continue
        sr = StreamReport(0, 0.0, 0.0, duplicates=dup, out_of_order=ooo, time_handling=handling)
        fields = {}
        for fm in r.mapping:
            scale = scales[fm.scale] if fm.scale else None
            value = dec.take(r.name, fm.record_field)
            fields[fm.stream_field] = value if index is None else value[index]
            del value
            hits = dec.saturation[r.name].get(fm.record_field)
            if fm.saturation and hits is not None:
                cols = field_columns(kind_of(r.stream), fm.stream_field, int(np.size(hits)))
                sr.saturation.update(zip(cols, (int(h) for h in np.atleast_1d(hits))))
            rep.conversions.append(_conversion(r, r.stream, fm.record_field, fm.stream_field, scale))
        if index is not None:
            t_raw = t_raw[index]
        np.subtract(t_raw, dec.t_first, out=t_raw)
        t_s = t_raw / per_s
        del t_raw
        try:
            streams[r.stream] = STREAM_TYPES[kind_of(r.stream)](t_s, attrs=dict(r.attrs), **fields)
        except ValueError as e:
            raise SchemaError(f"{schema.source}: record {r.name!r} does not fit stream {r.stream!r}: {e}") from e
        rep.streams[r.stream] = sr
        rep.records_kept += t_s.size
    for a, b, why in dec.lost:
        rep.lose(a, b, why)
    rep.truncated_tail_bytes = dec.tail
    rep.records_read = dec.records_read
    counts = {f"{r.name} (type {r.type_id})": c for r, c in ((r, dec.counts[r.name]) for r in schema.records)}
    rep.notes.append("records parsed: " + ", ".join(f"{k}: {v}" for k, v in counts.items()))
    meta = FlightMeta(
        t0_ns=int(dec.t_first) * schema.time_unit_ns, clock="firmware time since boot", name=path.stem,
        sources=(Source(str(path), dec.sha256, "sdlog", "qlog.io.sdlog.reader", __version__),),
        vehicle=(options.vehicle.source or None) if options.vehicle is not None else None,
        params={"sdlog": {"layout": layout.name, "record_schema": schema.source, "record_counts": counts}})
    flight = Flight(meta, streams)
    nominal = {name: _nominal_hz(s.t_s) for name, s in streams.items() if name == "imu" and len(s) > 1}
    return finish_report(flight, rep, nominal_hz=nominal)


def _conversion(r: RecordSpec, stream: str, field: str, stream_field: str, scale: float | None) -> str:
    kind = kind_of(stream)
    unit = next((f["unit"] for f in stream_fields(kind) if f["name"] == stream_field), "")
    code = TYPE_NAMES[next(c for n, c, _ in r.fields if n == field)]
    frame = "; firmware IMU axes taken as body FLU" if kind == "imu" else ""
    src = f"{r.name}.{field}"
    if scale:
        return f"{src} LSB x {scale:.6g} -> {unit} ({stream}.{stream_field}{frame})"
    attrs = "".join(f", {v}" for v in r.attrs.values())
    return f"{src} {code} -> float {unit} ({stream}.{stream_field}{attrs})"


def _nominal_hz(t_s: np.ndarray) -> float:
    """Nominal rate from the median period of the first 100 000 samples."""
    return float(1.0 / np.median(np.diff(t_s[:100_001])))
