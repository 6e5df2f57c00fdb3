"""Compiled read plans for ROS messages: a message type's field definitions as primitive reads.

A plan is a tuple of :class:`Op` built once per (typestore, message type, wanted paths) from the
rosbags ``Typestore`` definitions; :mod:`qlog.io.ros.cdr` runs it over a whole batch of messages.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

from rosbags.interfaces import Nodetype

_DTYPE = {"bool": "?", "byte": "u1", "char": "u1", "int8": "i1", "uint8": "u1", "int16": "i2",
          "uint16": "u2", "int32": "i4", "uint32": "u4", "int64": "i8", "uint64": "u8",
          "float32": "f4", "float64": "f8"}


@dataclass(frozen=True)
class Op:
    """One step of a plan: read primitives, a string or a sequence (or stop), for the given output paths."""

    kind: str                         # "prim" | "str" | "seq" | "seqstruct" | "stop"
    paths: tuple[str | None, ...]     # prim: one output path (or None = skip) per value read
    slot: int | None = None           # element index inside an array of structs
    dtype: str = ""
    count: int = 1                    # prim: values per path (fixed-size array)
    sub: tuple[Op, ...] = ()


def _walk(typestore: Any, msgtype: str, prefix: str, want: frozenset[str], slot: int | None,
          ops: list[Op]) -> None:
    for name, desc in typestore.fielddefs[msgtype][1]:
        path = prefix + name
        out = path if path in want else None
        node, arg = desc
        if node == Nodetype.BASE:
            if arg[0] == "string":
                ops.append(Op("str", (out,), slot))
            elif arg[0] in _DTYPE:
                _add_prim(ops, Op("prim", (out,), slot, _DTYPE[arg[0]]))
            else:
                ops.append(Op("stop", (path,)))
        elif node == Nodetype.NAME:
            _walk(typestore, arg, path + ".", want, slot, ops)
        elif node == Nodetype.ARRAY:
            (snode, sarg), n = arg
            if snode == Nodetype.BASE and sarg[0] in _DTYPE:
                ops.append(Op("prim", (out,), slot, _DTYPE[sarg[0]], n))
            elif snode == Nodetype.BASE and sarg[0] == "string":
                ops.extend(Op("str", (None,), slot) for _ in range(n))
            elif snode == Nodetype.NAME and slot is None:
                for k in range(n):
                    _walk(typestore, sarg, path + ".", want, k, ops)
            else:
                ops.append(Op("stop", (path,)))
        else:
            snode, sarg = arg[0]
            if snode == Nodetype.BASE and sarg[0] in _DTYPE:
                ops.append(Op("seq", (out,), slot, _DTYPE[sarg[0]]))
            elif snode == Nodetype.NAME and slot is None:
                sub: list[Op] = []
                _walk(typestore, sarg, path + ".", want, 0, sub)
                ops.append(Op("seqstruct", (path,), None, sub=tuple(sub)))
            else:
                ops.append(Op("stop", (path,)))


def _add_prim(ops: list[Op], op: Op) -> None:
    """Merge runs of scalars of one dtype into a single read (x, y, z of a Vector3)."""
    last = ops[-1] if ops else None
    if last is not None and last.kind == "prim" and last.count == 1 and last.dtype == op.dtype \
            and last.slot == op.slot:
        ops[-1] = Op("prim", last.paths + op.paths, op.slot, op.dtype)
    else:
        ops.append(op)


def outputs(ops: Iterable[Op]) -> tuple[set[str], bool]:
    """Paths the ops produce before any stop, and whether a stop was met."""
    out: set[str] = set()
    for op in ops:
        if op.kind == "stop":
            return out, True
        if op.kind == "seqstruct":
            sub, stopped = outputs(op.sub)
            out |= sub
            if stopped:
                return out, True
        else:
            out |= {p for p in op.paths if p is not None}
    return out, False


_PLANS: dict[tuple[Any, str, frozenset[str]], tuple[Op, ...] | None] = {}
"""Compiled plans, keyed by the typestore object itself (held, so its id is never reused)."""


def compile_plan(typestore: Any, msgtype: str, paths: Iterable[str]) -> tuple[Op, ...] | None:
    """The vectorised plan for ``paths`` of ``msgtype``.

    None if a requested path lies beyond a construct the plan cannot walk.
    """
    want = frozenset(paths)
    key = (typestore, msgtype, want)
    if key not in _PLANS:
        if len(_PLANS) > 512:
            _PLANS.clear()
        ops: list[Op] = []
        try:
            _walk(typestore, msgtype, "", want, None, ops)
        except (KeyError, RecursionError):           # a definition that refers to an undefined type
            _PLANS[key] = None
        else:
            _PLANS[key] = tuple(ops) if want <= outputs(ops)[0] else None
    return _PLANS[key]
