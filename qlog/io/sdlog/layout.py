"""SD-log record layouts compiled from ``schemas/sdlog.records.json``.

The schema names each record type (its type byte, fields, which field is its
time or which record it takes its time from, and the stream fields it maps
to) and the layout variants (packing, byte order). :func:`load_record_schema`
validates it; :meth:`RecordSchema.layout` compiles one variant into numpy
structured dtypes and the lookup tables the scanner runs on.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from qlog.errors import SchemaError
from qlog.flight import STREAM_TYPES, kind_of
from qlog.schema import load_schema

SCHEMA_NAME = "sdlog.records.json"

_CODES = {"u8": "u1", "i8": "i1", "u16": "u2", "i16": "i2", "u32": "u4", "i32": "i4",
          "u64": "u8", "i64": "i8", "f32": "f4", "f64": "f8"}
TYPE_NAMES = {v: k for k, v in _CODES.items()}
"""numpy code -> schema type name ("i2" -> "i16")."""
_TIME_UNIT_NS = {"ns": 1, "us": 1_000, "ms": 1_000_000}
_BYTEORDER = {"little": "<", "big": ">"}
_PACKING = ("packed", "natural")


@dataclass(frozen=True)
class FieldMap:
    """One stream field filled from one record field: ``stream_field = record_field * scale``."""

    stream_field: str
    record_field: str
    scale: str | None
    saturation: bool


@dataclass(frozen=True)
class RecordSpec:
    """One record type as declared in the schema.

    ``fields`` are ``(name, code, count)`` with numpy codes such as ``"i2"``.
    A record has either its own ``time_field`` or takes the time of the
    preceding record named ``time_from``.
    """

    name: str
    type_id: int
    fields: tuple[tuple[str, str, int], ...]
    time_field: str | None
    time_from: str | None
    stream: str | None
    mapping: tuple[FieldMap, ...]
    attrs: Mapping[str, Any]

    def dtype(self, packing: str, byteorder: str) -> np.dtype:
        """Structured dtype of the record; ``natural`` packing gives the C compiler's ``sizeof``."""
        bo = _BYTEORDER[byteorder]
        parts = [(n, bo + c) if k == 1 else (n, bo + c, (k,)) for n, c, k in self.fields]
        return np.dtype(parts, align=packing == "natural")


@dataclass(frozen=True)
class Checks:
    """Consistency limits, in time-field units (see the schema's ``checks``)."""

    time_max: int
    max_jump: int
    max_backstep: int
    max_unconfirmed_step: int
    run_records: int
    lookahead_records: int


@dataclass(frozen=True)
class Layout:
    """One compiled layout variant.

    Attributes
    ----------
    size_lut : (256,) int64, record size by type byte (0 = unknown type)
    timed_lut : (256,) bool, type byte has its own time field
    dtypes : type byte -> structured dtype
    time_fields : type byte -> (byte offset, dtype) of its time field
    pad_byte : a byte value that is not a record type (fills buffer padding)
    """

    name: str
    packing: str
    byteorder: str
    schema: RecordSchema
    dtypes: Mapping[int, np.dtype]
    size_lut: np.ndarray
    timed_lut: np.ndarray
    time_fields: Mapping[int, tuple[int, np.dtype]]
    pad_byte: int

    @property
    def min_size(self) -> int:
        return int(self.size_lut[self.size_lut > 0].min())

    @property
    def max_size(self) -> int:
        return int(self.size_lut.max())

    @property
    def checks(self) -> Checks:
        return self.schema.checks


@dataclass(frozen=True)
class RecordSchema:
    """The validated record schema: record specs, layout variants, time unit and checks."""

    records: tuple[RecordSpec, ...]
    layouts: tuple[tuple[str, str, str], ...]
    time_unit_ns: int
    checks: Checks
    source: str

    def record(self, name: str) -> RecordSpec:
        for r in self.records:
            if r.name == name:
                return r
        raise KeyError(name)

    def by_type(self) -> dict[int, RecordSpec]:
        return {r.type_id: r for r in self.records}

    def layout(self, name: str) -> Layout:
        """Compile the layout variant called ``name`` (e.g. ``"packed little-endian"``)."""
        for lname, packing, byteorder in self.layouts:
            if lname == name:
                return _compile(self, lname, packing, byteorder)
        raise KeyError(name)

    def all_layouts(self) -> list[Layout]:
        return [_compile(self, *spec) for spec in self.layouts]

    def find_layout(self, packing: str, byteorder: str) -> Layout:
        """The declared layout with this packing (``packed``/``natural``) and byte order."""
        for spec in self.layouts:
            if spec[1:] == (packing, byteorder):
                return _compile(self, *spec)
        raise KeyError(f"{packing} {byteorder}")


def _compile(schema: RecordSchema, name: str, packing: str, byteorder: str) -> Layout:
    size_lut = np.zeros(256, dtype=np.int64)
    timed_lut = np.zeros(256, dtype=bool)
    dtypes: dict[int, np.dtype] = {}
    time_fields: dict[int, tuple[int, np.dtype]] = {}
    for r in schema.records:
        dt = r.dtype(packing, byteorder)
        dtypes[r.type_id] = dt
        size_lut[r.type_id] = dt.itemsize
        if r.time_field is not None:
            timed_lut[r.type_id] = True
            fdt, off = field_dtype(dt, r.time_field)
            time_fields[r.type_id] = (off, fdt)
    pad = int(np.flatnonzero(size_lut == 0)[0])
    return Layout(name, packing, byteorder, schema, dtypes, size_lut, timed_lut, time_fields, pad)


def load_record_schema(path: str | Path | None = None) -> RecordSchema:
    """The built-in record schema, or the one at ``path`` (a user's copy with extra records).

    Raises
    ------
    SchemaError
        The file cannot be read, is not JSON, or does not describe valid records.
    """
    if path is None:
        return _builtin()
    p = Path(path)
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except OSError as e:
        raise SchemaError(f"{p}: cannot read record schema ({e.strerror or e})") from e
    except json.JSONDecodeError as e:
        raise SchemaError(f"{p}: record schema is not valid JSON ({e})") from e
    return parse_record_schema(data, str(p))


@lru_cache(maxsize=1)
def _builtin() -> RecordSchema:
    return parse_record_schema(load_schema(SCHEMA_NAME), f"schemas/{SCHEMA_NAME}")


def parse_record_schema(data: Mapping[str, Any], source: str = "<dict>") -> RecordSchema:
    """Validate a parsed record schema (the JSON structure) into a :class:`RecordSchema`."""
    def fail(msg: str) -> SchemaError:
        return SchemaError(f"{source}: {msg}")

    if not isinstance(data, Mapping) or not isinstance(data.get("records"), list) or not data["records"]:
        raise fail("expected an object with a non-empty 'records' list")
    type_field = data.get("type_field", "msg_type")
    records = [_parse_record(i, r, type_field, fail) for i, r in enumerate(data["records"])]
    names = [r.name for r in records]
    ids = [r.type_id for r in records]
    unique: tuple[tuple[str, Sequence[str | int]], ...] = (("name", names), ("type", ids))
    for what, values in unique:
        dup = sorted({v for v in values if values.count(v) > 1})
        if dup:
            raise fail(f"record {what} {dup[0]!r} is declared twice")
    for r in records:
        if r.time_from is not None:
            if r.time_from not in names:
                raise fail(f"record {r.name!r} takes its time from {r.time_from!r}, which is not a record")
            if records[names.index(r.time_from)].time_field is None:
                raise fail(f"record {r.name!r} takes its time from {r.time_from!r}, which has no time field")
    if not any(r.time_field for r in records):
        raise fail("no record has a time field")
    time = data.get("time", {})
    unit = time.get("unit", "us")
    if unit not in _TIME_UNIT_NS:
        raise fail(f"time unit {unit!r} is unknown; expected one of {', '.join(_TIME_UNIT_NS)}")
    unit_s = _TIME_UNIT_NS[unit] * 1e-9
    layouts = []
    for i, lay in enumerate(data.get("layouts") or [{"name": "packed little-endian", "packing": "packed",
                                                     "byteorder": "little"}]):
        if lay.get("packing") not in _PACKING or lay.get("byteorder") not in _BYTEORDER:
            raise fail(f"layouts[{i}] needs packing in {_PACKING} and byteorder in {tuple(_BYTEORDER)}, got {lay}")
        layouts.append((str(lay.get("name", f"{lay['packing']} {lay['byteorder']}-endian")),
                        lay["packing"], lay["byteorder"]))
    c = data.get("checks", {})
    try:
        checks = Checks(time_max=int(time.get("plausible_max", 2**48 - 1)),
                        max_jump=round(float(c.get("max_jump_s", 10.0)) / unit_s),
                        max_backstep=round(float(c.get("max_backstep_s", 0.05)) / unit_s),
                        max_unconfirmed_step=round(float(c.get("max_unconfirmed_step_s", 0.05)) / unit_s),
                        run_records=int(c.get("run_records", 8)),
                        lookahead_records=int(c.get("lookahead_records", 8)))
    except (TypeError, ValueError) as e:
        raise fail(f"checks/time limits must be numbers ({e})") from e
    if not (0 < checks.time_max < 2**62) or checks.max_jump <= 0 or checks.max_backstep < 0 \
            or checks.max_unconfirmed_step < 0 \
            or checks.run_records < 2 or checks.lookahead_records < 1:
        raise fail(f"checks out of range: {checks}")
    return RecordSchema(tuple(records), tuple(layouts), _TIME_UNIT_NS[unit], checks, source)


def field_dtype(dt: np.dtype, name: str) -> tuple[np.dtype, int]:
    """(dtype, byte offset) of the field ``name`` of the structured dtype ``dt``."""
    fields = dt.fields
    if fields is None:
        raise TypeError(f"{dt} is not a structured dtype")
    fdt, off = fields[name][:2]
    return fdt, int(off)


def _parse_record(i: int, r: Any, type_field: str, fail) -> RecordSpec:
    where = f"records[{i}]"
    if not isinstance(r, Mapping) or "name" not in r or "type" not in r or not isinstance(r.get("fields"), list):
        raise fail(f"{where} needs 'name', 'type' and a 'fields' list")
    name = str(r["name"])
    where = f"record {name!r}"
    tid = r["type"]
    if isinstance(tid, bool) or not isinstance(tid, int) or not 0 <= tid <= 255:
        raise fail(f"{where}: type must be an integer 0..255, got {tid!r}")
    fields = []
    for f in r["fields"]:
        code = _CODES.get(str(f.get("type"))) if isinstance(f, Mapping) else None
        count = f.get("count", 1) if isinstance(f, Mapping) else 0
        if code is None or "name" not in f or isinstance(count, bool) or not isinstance(count, int) or count < 1:
            raise fail(f"{where}: field {f!r} needs a name, a type in {', '.join(_CODES)} and a count >= 1")
        fields.append((str(f["name"]), code, count))
    if not fields or fields[0][0] != type_field or fields[0][1:] != ("u1", 1):
        raise fail(f"{where}: the first field must be the u8 type field {type_field!r}")
    fnames = {f[0]: f for f in fields}
    if len(fnames) != len(fields):
        raise fail(f"{where}: field names repeat")
    time = r.get("time") or {}
    time_field, time_from = time.get("field"), time.get("from_record")
    if (time_field is None) == (time_from is None):
        raise fail(f"{where}: 'time' needs exactly one of 'field' (its own stamp) or 'from_record'")
    if time_field is not None and (time_field not in fnames or fnames[time_field][1][0] not in "ui"
                                   or fnames[time_field][2] != 1):
        raise fail(f"{where}: time field {time_field!r} must be one of its scalar integer fields")
    stream = r.get("stream")
    mapping: list[FieldMap] = []
    attrs: Mapping[str, Any] = {}
    sname = None
    if stream is not None:
        sname = str(stream.get("name", ""))
        try:
            known = STREAM_TYPES[kind_of(sname)].field_names()
        except ValueError as e:
            raise fail(f"{where}: {e}") from e
        attrs = dict(stream.get("attrs", {}))
        for sf, spec in (stream.get("fields") or {}).items():
            if sf not in known:
                raise fail(f"{where}: stream {sname!r} has no field {sf!r}; expected one of {', '.join(known)}")
            if spec.get("field") not in fnames:
                raise fail(f"{where}: stream field {sf!r} maps to {spec.get('field')!r}, which is not a field")
            mapping.append(FieldMap(str(sf), spec["field"], spec.get("scale"), bool(spec.get("saturation", False))))
        if not mapping:
            raise fail(f"{where}: stream {sname!r} maps no fields")
    return RecordSpec(name, tid, tuple(fields), time_field, time_from, sname, tuple(mapping), attrs)
