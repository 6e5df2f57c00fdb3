"""tf transform trees (``/tf``, ``/tf_static``) -> the vehicle's pose: odometry from the frame chain.

Every ``tf2_msgs/TFMessage`` (and ROS 1 ``tf/tfMessage``) carries edges ``parent -> child``.
:class:`TfTree` gathers them from all tf topics; :meth:`TfTree.pose` composes, at the stamps of
one child frame's own edge, every edge from the tree's root down to that child: static edges
(topics named ``*tf_static``) at every time, the other dynamic edges interpolated (linear
translation, slerp rotation) and held at their first / last value outside their own span, as
reported. Without an explicit child (``--map odometry=/tf:base_link``) the child is the frame whose
own edge translates and is published most often (:meth:`TfTree.choose`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import pairwise
from typing import Any

import numpy as np

from qlog import rotations as rot
from qlog.io.ros.cdr import RawBatch, decode_vectorised
from qlog.io.ros.convert import Extracted, _attitude, _world_vectors

TF_TYPES = frozenset({"tf2_msgs/msg/TFMessage", "tf/msg/tfMessage"})
"""Message types holding ``geometry_msgs/TransformStamped[] transforms``."""

MOVE_M = 0.01
"""An edge whose translation spans less than this (m) on every axis does not move the vehicle."""

SAME_RATE = 0.95
"""Edges published at >= this fraction of the fastest candidate's rate count as equally fast."""

MAX_VECTORISED = 256
"""Messages with up to this many transforms are decoded by the vectorised path (grouped by count)."""

TF_PATHS = ("transforms.header.stamp.sec", "transforms.header.stamp.nanosec", "transforms.header.frame_id",
            "transforms.child_frame_id", *(f"transforms.transform.translation.{k}" for k in "xyz"),
            *(f"transforms.transform.rotation.{k}" for k in "xyzw"))

_DECODE_ERRORS = (AttributeError, KeyError, IndexError, ValueError, TypeError, OverflowError, MemoryError)


def is_static_topic(topic: str) -> bool:
    """``/tf_static`` (and namespaced ``/robot/tf_static``): edges valid at every time."""
    return topic.rstrip("/").endswith("tf_static")


def _counts(batch: RawBatch, cdr: bool) -> np.ndarray:
    """Each message's transform count, the little-endian uint32 it starts with (-1: too short).

    A big-endian message reads a wrong count here; the vectorised decoder rejects it anyway.
    """
    head = 4 if cdr else 0
    ok = batch.size >= head + 4
    if not batch.data.size:
        return np.full(len(batch), -1, np.int64)
    pos = np.where(ok, batch.start + head, 0)[:, None] + np.arange(4)
    b = batch.data[np.clip(pos, 0, batch.data.size - 1)].astype(np.int64)
    return np.where(ok, b[:, 0] | b[:, 1] << 8 | b[:, 2] << 16 | b[:, 3] << 24, -1)


def _frame_name(s: str) -> str:
    return s.strip().lstrip("/")           # ROS 1 tf allowed "/base_link"; tf2 names have no slash


@dataclass
class _Rows:
    """Edges read from one topic, one row per transform."""

    log_ns: list[np.ndarray] = field(default_factory=list)
    stamp_ns: list[np.ndarray] = field(default_factory=list)
    parent: list[np.ndarray] = field(default_factory=list)
    child: list[np.ndarray] = field(default_factory=list)
    xyz: list[np.ndarray] = field(default_factory=list)
    q_xyzw: list[np.ndarray] = field(default_factory=list)

    def arrays(self) -> dict[str, np.ndarray]:
        def cat(parts: list[np.ndarray], shape: tuple[int, ...], dtype: Any) -> np.ndarray:
            return np.concatenate(parts) if parts else np.zeros((0,) + shape, dtype)
        return {"log_ns": cat(self.log_ns, (), np.int64), "stamp_ns": cat(self.stamp_ns, (), np.int64),
                "parent": cat(self.parent, (), np.int64), "child": cat(self.child, (), np.int64),
                "xyz": cat(self.xyz, (3,), float), "q_xyzw": cat(self.q_xyzw, (4,), float)}


@dataclass(frozen=True)
class _Edge:
    """One parent -> child edge over time: rows sorted by time (stamp, log time when unset)."""

    parent: int
    child: int
    t_ns: np.ndarray
    log_ns: np.ndarray
    stamp_ns: np.ndarray
    xyz: np.ndarray
    q_wxyz: np.ndarray

    @property
    def rate_hz(self) -> float:
        span = (float(self.t_ns[-1]) - float(self.t_ns[0])) * 1e-9 if self.t_ns.size else 0.0
        return (self.t_ns.size - 1) / span if span > 0 else 0.0

    @property
    def travel_m(self) -> float:
        ok = np.isfinite(self.xyz).all(axis=1)
        return float(np.ptp(self.xyz[ok], axis=0).max()) if ok.sum() > 1 else 0.0


@dataclass
class Choice:
    """The child frame whose pose becomes odometry, and why."""

    child: str
    root: str
    path: list[str]
    reason: str


class TfTree:
    """tf edges of every tf topic of one log; see the module docstring."""

    def __init__(self) -> None:
        self.frames: list[str] = []
        self._index: dict[str, int] = {}
        self._rows: dict[str, _Rows] = {}
        self._cache: dict[str, dict[str, np.ndarray]] = {}

    def _id(self, name: str) -> int:
        name = _frame_name(name)
        if name not in self._index:
            self._index[name] = len(self.frames)
            self.frames.append(name)
        return self._index[name]

    def add(self, topic: str, batch: RawBatch, typestore: Any, msgtype: str, cdr: bool = True,
            fast: bool = True) -> tuple[int, int]:
        """Decode one batch of tf messages; returns how many did not decode and how many went vectorised.

        Messages are grouped by their transform count and each group is decoded by the vectorised
        path (:func:`qlog.io.ros.cdr.decode_vectorised`); the rest go through rosbags' deserializer.
        """
        rows = self._rows.setdefault(topic, _Rows())
        self._cache.pop(topic, None)
        parts: list[tuple[np.ndarray, dict[str, np.ndarray]]] = []
        done = np.zeros(len(batch), bool)
        if fast and len(batch):
            counts = _counts(batch, cdr)
            rest = batch.size - (8 if cdr else 4)
            done |= (counts == 0) & ((rest >= 0) & (rest <= 3) if cdr else rest == 0)   # no transforms
            for n in np.unique(counts[(counts > 0) & (counts <= MAX_VECTORISED)]).tolist():
                sel = np.flatnonzero(counts == n)
                sub = RawBatch(batch.data, batch.start[sel], batch.size[sel], batch.log_time_ns[sel])
                d = decode_vectorised(sub, typestore, msgtype, TF_PATHS, cdr)
                if d is None or not d.valid.any():
                    continue
                ok = np.flatnonzero(d.valid)
                parts.append((sel[ok], self._from_columns(d.columns, ok, sub.log_time_ns[ok])))
                done[sel[ok]] = True
        bad = 0
        for i in np.flatnonzero(~done).tolist():
            got = self._deserialize(batch.message(i), typestore, msgtype, cdr)
            if got is None:
                bad += 1
            elif got["child"].size:
                got["log_ns"] = np.full(got["child"].size, int(batch.log_time_ns[i]), np.int64)
                parts.append((np.array([i]), got))
        if parts:
            # message order within the batch, whichever path decoded a message
            key = np.concatenate([np.repeat(m, p["child"].size // m.size) for m, p in parts])
            order = np.argsort(key, kind="stable")
            for name in ("log_ns", "stamp_ns", "parent", "child", "xyz", "q_xyzw"):
                getattr(rows, name).append(np.concatenate([p[name] for _, p in parts])[order])
        return bad, int(np.count_nonzero(done))

    def _from_columns(self, c: dict[str, Any], ok: np.ndarray, log_ns: np.ndarray) -> dict[str, np.ndarray]:
        sec = np.asarray(c["transforms.header.stamp.sec"], np.int64)[ok]
        n = sec.shape[1]
        nsec = np.asarray(c["transforms.header.stamp.nanosec"], np.int64)[ok]

        def ids(col: Any) -> np.ndarray:
            table = np.array([self._id(v) for v in col.values], np.int64)
            return table[col.index[ok]].ravel()

        def stack(prefix: str, names: str) -> np.ndarray:
            return np.stack([np.asarray(c[f"{prefix}.{k}"], float)[ok].ravel() for k in names], axis=1)

        return {"log_ns": np.repeat(log_ns, n), "stamp_ns": (sec * 1_000_000_000 + nsec).ravel(),
                "parent": ids(c["transforms.header.frame_id"]), "child": ids(c["transforms.child_frame_id"]),
                "xyz": stack("transforms.transform.translation", "xyz"),
                "q_xyzw": stack("transforms.transform.rotation", "xyzw")}

    def _deserialize(self, raw: bytes, typestore: Any, msgtype: str,
                     cdr: bool) -> dict[str, np.ndarray] | None:
        from rosbags.serde import SerdeError

        deser = typestore.deserialize_cdr if cdr else typestore.deserialize_ros1
        try:
            trs = deser(raw, msgtype).transforms
            got = [(int(tr.header.stamp.sec) * 1_000_000_000 + int(tr.header.stamp.nanosec),
                    self._id(tr.header.frame_id), self._id(tr.child_frame_id),
                    (tr.transform.translation.x, tr.transform.translation.y, tr.transform.translation.z),
                    (tr.transform.rotation.x, tr.transform.rotation.y, tr.transform.rotation.z,
                     tr.transform.rotation.w)) for tr in trs]
        except (SerdeError, *_DECODE_ERRORS):
            return None
        return {"stamp_ns": np.array([g[0] for g in got], np.int64),
                "parent": np.array([g[1] for g in got], np.int64),
                "child": np.array([g[2] for g in got], np.int64),
                "xyz": np.array([g[3] for g in got], float).reshape(-1, 3),
                "q_xyzw": np.array([g[4] for g in got], float).reshape(-1, 4)}

    def _arrays(self, topic: str) -> dict[str, np.ndarray]:
        if topic not in self._cache:
            self._cache[topic] = (self._rows[topic] if topic in self._rows else _Rows()).arrays()
        return self._cache[topic]

    def has_edges(self, topic: str) -> bool:
        return self._arrays(topic)["child"].size > 0

    # ------------------------------------------------------------------------------------------

    def _edges(self, topic: str) -> tuple[dict[int, _Edge], dict[int, _Edge], list[str]]:
        """(sampled edges of ``topic``, static edges of every static topic, notes) keyed by child."""
        notes: list[str] = []
        dynamic = self._edges_of([topic], notes)
        static = self._edges_of([t for t in self._rows if is_static_topic(t)], notes, last_only=True)
        return dynamic, static, notes

    def _edges_of(self, topics: list[str], notes: list[str], last_only: bool = False) -> dict[int, _Edge]:
        parts = [self._arrays(t) for t in topics]
        if not parts or not any(p["child"].size for p in parts):
            return {}
        a = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
        out: dict[int, _Edge] = {}
        for c in np.unique(a["child"]).tolist():
            sel = np.flatnonzero(a["child"] == c)
            parents, counts = np.unique(a["parent"][sel], return_counts=True)
            p = int(parents[np.argmax(counts)])
            if parents.size > 1:
                others = ", ".join(self.frames[int(x)] for x in parents if x != p)
                note = (f"tf: frame {self.frames[c]} has {parents.size} parents; kept {self.frames[p]} "
                        f"(most transforms), ignored {others}")
                if note not in notes:
                    notes.append(note)
            sel = sel[a["parent"][sel] == p]
            if p == c:
                continue
            t = np.where(a["stamp_ns"][sel] != 0, a["stamp_ns"][sel], a["log_ns"][sel])
            order = np.argsort(t, kind="stable")
            sel, t = sel[order], t[order]
            if last_only:
                sel, t = sel[-1:], t[-1:]
            out[c] = _Edge(p, c, t, a["log_ns"][sel], a["stamp_ns"][sel], a["xyz"][sel],
                           rot.from_xyzw(a["q_xyzw"][sel]))
        return out

    def _path(self, child: int, dynamic: dict[int, _Edge], static: dict[int, _Edge]) -> list[int] | None:
        """Frames from the root down to ``child`` (None for a cycle)."""
        path = [child]
        while True:
            e = dynamic.get(path[-1]) or static.get(path[-1])
            if e is None:
                return path[::-1]
            if e.parent in path:
                return None
            path.append(e.parent)

    def choose(self, topic: str) -> Choice | None:
        """The child frame that moves and is published most often on ``topic`` (None: no edges)."""
        dynamic, static, _ = self._edges(topic)
        paths = {c: p for c in dynamic if (p := self._path(c, dynamic, static)) is not None}
        cands = [e for c, e in dynamic.items() if c in paths and e.t_ns.size > 1]
        if not cands:
            cands = [e for c, e in dynamic.items() if c in paths]
        if not cands:
            return None
        moving = [e for e in cands if e.travel_m >= MOVE_M]
        pool = moving or cands
        fastest = max(e.rate_hz for e in pool)
        fast = [e for e in pool if e.rate_hz >= SAME_RATE * fastest]
        best = max(fast, key=lambda e: (len(paths[e.child]), e.t_ns.size))
        name = self.frames
        listed = ", ".join(f"{name[e.child]} {e.rate_hz:.1f} Hz" + (" (fixed offset)" * (e.travel_m < MOVE_M))
                           for e in sorted(cands, key=lambda e: -e.rate_hz)[:8])
        if moving:
            why = (f"its transform from {name[best.parent]} moves ({best.travel_m:.2f} m) and is published "
                   f"most often ({best.rate_hz:.1f} Hz)")
            if len(fast) > 1:
                why += " and it is the deepest of the equally fast moving frames"
        else:
            why = (f"no frame's transform moves by {MOVE_M} m; the most often published one "
                   f"({best.rate_hz:.1f} Hz)")
        path = [name[i] for i in paths[best.child]]
        return Choice(name[best.child], path[0], path, f"{why}; candidates: {listed}")

    def pose(self, topic: str, child: str) -> tuple[np.ndarray, Extracted, list[str]]:
        """(log_ns, Extracted odometry pose of ``child`` in the root frame, notes).

        The poses are sampled at the stamps of the lowest edge on the path that ``topic`` publishes
        (``child``'s own edge, or the moving parent of a frame fixed to it by static transforms).

        Raises
        ------
        KeyError
            ``child`` is not a frame of the tree, or no edge above it is published on ``topic``.
        """
        dynamic, static, notes = self._edges(topic)
        c = self._index.get(_frame_name(child))
        path = None if c is None else self._path(c, dynamic, static)
        below = [k for k in path[1:] if k in dynamic] if path is not None else []
        if path is None or not below:
            raise KeyError(child)
        c = below[-1]
        own = dynamic[c]
        t = own.t_ns
        p = np.zeros((t.size, 3))
        q = np.tile([1.0, 0.0, 0.0, 0.0], (t.size, 1))
        kinds = []
        for parent, kid in pairwise(path):
            e = own if kid == c else (dynamic.get(kid) or static[kid])
            if kid == c:
                xyz, qe = e.xyz, e.q_wxyz
                kinds.append("sampled")
            elif kid in dynamic and e.t_ns.size > 1:
                xyz, qe, held = _interpolate(e, t)
                kinds.append("interpolated")
                if held:
                    notes.append(f"tf: {self.frames[parent]} -> {self.frames[kid]} held at its first/last "
                                 f"value for {held} of {t.size} poses outside its published span")
            else:
                xyz = np.broadcast_to(e.xyz[-1], (t.size, 3))
                qe = np.broadcast_to(_unit(e.q_wxyz[-1:]), (t.size, 4))
                kinds.append("static" if kid in static and kid not in dynamic else "constant")
            with np.errstate(all="ignore"):
                p = p + rot.rotate(q, xyz)
                q = rot.multiply(q, qe)
        names = [self.frames[i] for i in path]
        root = names[0]
        conv = [f"tf: pose of {names[-1]} in {root} composed along "
                + " -> ".join(names[:1] + [f"{n} ({k})" for n, k in zip(names[1:], kinds)])]
        q_wb = _attitude(rot.to_xyzw(q), root, names[-1], conv)
        pos = _world_vectors(p, root, "position", conv)
        conv.append("velocity and body rates: local quadratic fit over ±20 ms (noncausal) of the poses")
        ext = Extracted("odometry", {"pos_w_m": pos, "q_wb": q_wb}, own.stamp_ns,
                        attrs={"frame_id": root, "child_frame_id": names[-1], "tf_chain": " -> ".join(names),
                               "vel_derived": True, "rate_derived": True}, conversions=conv, derive=True)
        return own.log_ns, ext, notes

    def frame_list(self, topic: str) -> list[str]:
        """The frames ``--map odometry=TOPIC:FRAME`` accepts: children of ``topic``'s edges and below."""
        dynamic, static, _ = self._edges(topic)
        out = []
        for c in set(dynamic) | set(static):
            path = self._path(c, dynamic, static)
            if path and any(k in dynamic for k in path[1:]):
                out.append(self.frames[c])
        return sorted(out)


def _unit(q: np.ndarray) -> np.ndarray:
    """Unit quaternions; zero or non-finite rows become NaN (the composed pose is then dropped, counted)."""
    with np.errstate(all="ignore"):
        n = np.linalg.norm(q, axis=-1, keepdims=True)
        return np.where(np.isfinite(n) & (n > 1e-9), q / n, np.nan)


def _interpolate(e: _Edge, t_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Edge translation (lerp) and rotation (slerp) at ``t_ns``, held outside its span; held count."""
    q = _unit(e.q_wxyz)
    ok = np.flatnonzero(np.isfinite(q).all(axis=1) & np.isfinite(e.xyz).all(axis=1))
    if not ok.size:
        return np.full((t_ns.size, 3), np.nan), np.full((t_ns.size, 4), np.nan), 0
    base = float(e.t_ns[ok[0]])
    ts = (e.t_ns[ok].astype(float) - base) * 1e-9
    ok = ok[np.concatenate([[True], np.diff(ts) > 0])]     # strictly increasing, as slerp needs
    ts = (e.t_ns[ok].astype(float) - base) * 1e-9
    tn = (t_ns.astype(float) - base) * 1e-9
    xyz = np.stack([np.interp(tn, ts, e.xyz[ok][:, k]) for k in range(3)], axis=1)
    held = int(np.count_nonzero((tn < ts[0]) | (tn > ts[-1])))
    return xyz, rot.slerp(tn, ts, q[ok]), held
