"""The container-independent half of every ROS importer: decode topics in batches, choose, time, report.

A container module (ROS 1 bag, ROS 2 bag, MCAP) reads its records and feeds
:class:`TopicLog` with the topics it finds (:meth:`TopicLog.declare`) and with
batches of raw messages (:meth:`TopicLog.add`); :meth:`TopicLog.flight` then
picks one topic per stream (the mapping's, else the highest-rate candidate),
chooses each stream's time base, sanitizes stamps and finishes the report.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from qlog._version import __version__
from qlog.errors import Issue, MissingDataError, QlogError
from qlog.flight import STREAM_TYPES, Flight, FlightMeta, Source, kind_of
from qlog.io import ImportOptions, sha256_of
from qlog.io.report import ImportReport, StreamReport, finish_report, sanitize_time
from qlog.io.ros.cdr import RawBatch, Strings, decode
from qlog.io.ros.convert import (
    Converter,
    Extracted,
    converter_for,
    field_paths,
    is_reference_topic,
)
from qlog.io.ros.derive import derive_motion
from qlog.io.ros.gather import Background, TopicSeries
from qlog.io.ros.tf import TF_TYPES, TfTree, is_static_topic

CLOCK_JUMP_S = 1.0
"""A message-clock step this large that log time does not share is a clock jump."""

STREAMS = ("imu", "odometry", "motors")


@dataclass
class _Topic:
    name: str
    msgtype: str
    stream: str | None = None          # mapped stream name, if the mapping names this topic
    mode: str = ""                     # mapping unit suffix (std arrays)
    converter: Converter | None = None
    paths: tuple[str, ...] | None = None
    series: TopicSeries = field(default_factory=lambda: TopicSeries(None))
    count: int = 0
    bad: int = 0
    fast: int = 0


def parse_mapping(mapping: dict[str, str]) -> dict[str, tuple[str, str]]:
    """``{"motors": "/esc:rad_s"}`` -> ``{"motors": ("/esc", "rad_s")}`` (checked stream names)."""
    out = {}
    for stream, spec in mapping.items():
        try:
            kind_of(stream)
        except ValueError:
            raise QlogError(f"--map {stream}={spec}: {stream!r} is not a stream name (expected one of "
                            f"{', '.join(STREAM_TYPES)}, optionally suffixed like imu_2)") from None
        topic, _, mode = str(spec).partition(":")
        out[stream] = (topic, mode)
    return out


class TopicLog:
    """Topics of one ROS log being read; see the module docstring."""

    def __init__(self, path: Path, fmt: str, importer: str, options: ImportOptions,
                 report: ImportReport) -> None:
        self.path = Path(path)
        self.fmt = fmt
        self.importer = importer
        self.options = options
        self.report = report
        self.mapping = parse_mapping(dict(options.mapping))
        self.fast = bool(options.extra.get("fast_decode", True))
        self.topics: dict[str, str] = {}
        self._data: dict[str, _Topic] = {}
        self._mapped_kinds = {kind_of(s) for s in self.mapping}
        self._sha = Background(sha256_of, self.path)
        self._size: int | None = None
        self._tf = TfTree()
        self._tf_used: set[str] = set()

    def declare(self, topic: str, msgtype: str, count: int | None = None) -> bool:
        """Record a topic; True if its messages are to be decoded.

        ``count`` is the topic's message count when the container knows it (used to preallocate).
        """
        if topic in self._data:
            t = self._data[topic]
            if count and not t.series.n:
                t.series = TopicSeries(self._hint((t.series.expected or 0) + count))
            return t.converter is not None
        self.topics.setdefault(topic, msgtype)
        mapped = next((s for s, (t, _) in self.mapping.items() if t == topic), None)
        conv = converter_for(msgtype, mapped=mapped is not None)
        if mapped is not None and conv is None:
            raise QlogError(f"{self.path}: --map {mapped}={topic}: message type {msgtype} has no converter "
                            f"(known: {', '.join(sorted(_known_types()))})")
        if mapped is not None and conv is not None and conv.kind != kind_of(mapped):
            raise QlogError(f"{self.path}: --map {mapped}={topic}: {msgtype} gives a {conv.kind} stream, "
                            f"not {kind_of(mapped)}")
        static_tf = msgtype in TF_TYPES and is_static_topic(topic)    # a mapped /tf needs /tf_static
        if mapped is None and conv is not None and conv.kind in self._mapped_kinds and not static_tf:
            conv = None
        t = _Topic(topic, msgtype, mapped, self.mapping[mapped][1] if mapped else "", conv,
                   series=TopicSeries(self._hint(count)))
        self._data[topic] = t
        return conv is not None

    def _hint(self, count: int | None) -> int | None:
        """A container's message count, if plausible (a damaged summary can claim anything)."""
        if not count or count <= 0:
            return None
        if self._size is None:
            p = self.path
            self._size = sum(f.stat().st_size for f in p.rglob("*") if f.is_file()) if p.is_dir() else (
                p.stat().st_size)
        return int(count) if count <= self._size else None

    def add(self, topic: str, batch: RawBatch, typestore: Any, cdr: bool = True) -> None:
        """Decode one batch of a declared topic's messages."""
        t = self._data.get(topic)
        if t is None or t.converter is None or not len(batch):
            return
        if t.paths is None:
            t.paths = t.converter.paths(field_paths(typestore, t.msgtype))
            if t.paths is None:
                self.report.notes.append(f"{topic} ({t.msgtype}): the file's definition lacks the fields "
                                         f"qlog reads; topic ignored")
                t.converter = None
                return
        if t.msgtype in TF_TYPES:
            t.count += len(batch)
            bad, n_fast = self._tf.add(topic, batch, typestore, t.msgtype, cdr, fast=self.fast)
            t.fast += n_fast
            if bad:
                t.bad += bad
                self.report.skip(f"undecodable {t.msgtype} message", bad)
            return
        d = decode(batch, typestore, t.msgtype, t.paths, cdr=cdr, fast=self.fast)
        t.count += len(batch)
        t.fast += d.fast
        cols, log_ns = d.columns, batch.log_time_ns
        n_bad = int(np.count_nonzero(~d.valid))
        if n_bad:
            t.bad += n_bad
            self.report.skip(f"undecodable {t.msgtype} message", n_bad)
            keep = np.flatnonzero(d.valid)
            cols = {p: (c.take(keep) if isinstance(c, Strings) else c[keep]) for p, c in cols.items()}
            log_ns = log_ns[keep]
        if log_ns.size:
            t.series.append(log_ns, t.converter.extract(cols, t.name, t.mode))

    # ------------------------------------------------------------------------------------------

    @staticmethod
    def _rate(t: _Topic) -> float:
        n, lo, hi = t.series.n, t.series.lo, t.series.hi
        return (n - 1) / ((hi - lo) * 1e-9) if n > 1 and hi > lo else 0.0

    def _choose(self) -> dict[str, _Topic]:
        chosen: dict[str, _Topic] = {}
        for stream, (topic, _) in self.mapping.items():
            if topic not in self._data:
                raise MissingDataError(f"{self.path}: --map {stream}={topic}: no such topic; "
                                       f"{topics_text(self.topics)}")
            chosen[stream] = self._data[topic]
            if chosen[stream].msgtype in TF_TYPES:
                self._tf_pose(stream, chosen[stream], self.mapping[stream][1])
        for kind in STREAMS:
            if kind in self._mapped_kinds:
                continue
            cands = [t for t in self._data.values() if t.converter is not None and t.converter.kind == kind
                     and t.stream is None and t.series.n]
            if kind == "odometry":
                tf = [t for t in self._data.values() if t.msgtype in TF_TYPES and t.converter is not None
                      and t.stream is None and not is_static_topic(t.name)]
                if tf and not cands:
                    for t in tf:
                        self._tf_pose(kind, t, "")
                    cands = [t for t in tf if t.series.n]
                elif tf:
                    names = ", ".join(t.name for t in tf)
                    self.report.notes.append(f"odometry: tf topic(s) {names} not used "
                                             f"(odometry topics present); --map odometry=TOPIC:FRAME imports "
                                             f"a frame's pose from the transforms")
                refs = [t for t in cands if is_reference_topic(t.name)]
                for t in refs:
                    self.report.notes.append(f"{t.name} ({t.msgtype}) not taken as odometry: its name marks "
                                             f"a command/setpoint")
                cands = [t for t in cands if t not in refs]
            if not cands:
                continue
            rates = {t.name: self._rate(t) for t in cands}
            best = max(cands, key=lambda t: (rates[t.name], t.series.n))
            if len(cands) > 1:
                listed = ", ".join(f"{t.name} {rates[t.name]:.1f} Hz" for t in cands)
                self.report.notes.append(f"{kind}: {len(cands)} candidate topics ({listed}); took "
                                         f"{best.name} (highest rate); override with --map {kind}=TOPIC")
            chosen[kind] = best
        return chosen

    def _tf_pose(self, stream: str, t: _Topic, child: str) -> None:
        """Fill a tf topic's series with the pose of ``child`` (chosen by rate and motion if empty)."""
        if t.series.n or not self._tf.has_edges(t.name):
            return
        reason = f"chosen with --map {stream}={t.name}:{child}"
        if not child:
            choice = self._tf.choose(t.name)
            if choice is None:
                return
            child, reason = choice.child, f"chosen because {choice.reason}"
        try:
            log_ns, ext, notes = self._tf.pose(t.name, child)
        except KeyError:
            frames = self._tf.frame_list(t.name)
            listed = ", ".join(frames[:TOPICS_LISTED]) + (" ..." if len(frames) > TOPICS_LISTED else "")
            raise MissingDataError(f"{self.path}: --map {stream}={t.name}:{child}: no transform to frame "
                                   f"{child!r} on {t.name}; its child frames: {listed or 'none'}") from None
        self.report.notes.extend(f"{stream}: {n}" for n in notes)
        why = (f"pose of {ext.attrs['child_frame_id']} from {t.name} along {ext.attrs['tf_chain']}: "
               f"{reason}; another frame: --map {stream}={t.name}:FRAME")
        ext.issues.append(("tf_child_frame", why))
        t.series.append(log_ns, ext)
        self._tf_used |= {n for n in self._data if is_static_topic(n) and self._tf.has_edges(n)}

    def flight(self, layout: str, clock: str = "", params: dict[str, Any] | None = None) -> Flight:
        """Build the flight from the decoded topics (call once, after the whole container was read)."""
        rep = self.report
        rep.format = self.fmt
        rep.layout = layout
        chosen = self._choose()
        series: dict[str, tuple[np.ndarray, Extracted, _Topic]] = {}
        handling: dict[str, str] = {}
        issues: list[Issue] = []
        for stream, t in chosen.items():
            got = self._extract(stream, t, issues)
            if got is not None:
                series[stream] = got[:2] + (t,)
                handling[stream] = got[2]
        prepared: dict[str, tuple[np.ndarray, dict[str, np.ndarray], int, int, Extracted, _Topic]] = {}
        for stream, (stamps, ext, t) in series.items():
            idx, dup, ooo = sanitize_time(stamps)
            if dup or ooo:
                stamps = stamps[idx]
                fields = {k: v[idx] for k, v in ext.fields.items()}
            else:
                fields = dict(ext.fields)
            ext.fields = {}
            if ext.derive and stamps.size:
                # differentiated on the stream's own clock, before t0, so a dropped wild pose cannot set t0
                stamps, fields = self._derive(stream, t, stamps, fields, ext, issues)
            if stamps.size:
                prepared[stream] = (stamps, fields, dup, ooo, ext, t)
        streams = {}
        t0 = min((int(p[0][0]) for p in prepared.values()), default=0)
        for stream, (stamps, fields, dup, ooo, ext, t) in prepared.items():
            t_s = (stamps - t0).astype(np.float64) * 1e-9
            if t_s.size > 1 and not np.all(np.diff(t_s) > 0):
                # distinct ns stamps closer than float64 resolves this far from t0 (a wild stamp moved t0)
                same = np.concatenate([[True], np.diff(t_s) > 0])
                dup += int(np.count_nonzero(~same))
                t_s = t_s[same]
                fields = {k: v[same] for k, v in fields.items()}
            issues.extend(Issue(kind, msg, stream) for kind, msg in ext.issues)
            attrs = dict(ext.attrs, topic=t.name, msgtype=t.msgtype)
            streams[stream] = STREAM_TYPES[kind_of(stream)](t_s, attrs=attrs, **fields)
            rep.streams[stream] = StreamReport(0, 0.0, 0.0, duplicates=dup, out_of_order=ooo,
                                               time_handling=handling[stream])
            rep.records_kept += int(t_s.size)
            rep.conversions.extend(f"{stream}: {c}" for c in dict.fromkeys(ext.conversions))
            if t.fast < t.count:
                rep.notes.append(f"{t.name}: {t.count - t.fast} of {t.count} messages decoded one by one "
                                 f"(generic path)")
        rep.time_source = "; ".join(f"{s}: {h}" for s, h in handling.items())
        for kind in STREAMS:
            if kind not in streams and not any(kind_of(s) == kind for s in streams):
                rep.unavailable.setdefault(kind, _why_missing(kind, self.topics))
        if not streams:
            raise MissingDataError(self._nothing_text())
        used = {t.name for t in chosen.values()}
        if any(t.msgtype in TF_TYPES for t in chosen.values()):
            used |= self._tf_used
        unused = [f"{n} ({m})" for n, m in self.topics.items() if n not in used]
        if unused:
            more = " ..." if len(unused) > 40 else ""
            rep.notes.append("topics not imported: " + ", ".join(unused[:40]) + more)
        meta = FlightMeta(
            t0_ns=t0, clock=clock or _clock_of(t0), name=self.path.stem or self.path.name,
            sources=(Source(str(self.path), self._sha.result(), self.fmt, self.importer, __version__),),
            vehicle=None, issues=tuple(issues),
            params={"topics": dict(self.topics), **(params or {})})
        return finish_report(Flight(meta, streams), rep)

    def _nothing_text(self) -> str:
        """Why a log gave no stream at all, with its topics (the one line a user gets)."""
        mappable = [t for t in self._data.values() if converter_for(t.msgtype, t.stream is not None)]
        if not self.topics:
            why = "no topic could be read"
        elif not mappable:
            why = "no topic has a message type qlog imports (imu, odometry, motors)"
        else:
            why = "; ".join(f"{k}: {v}" for k, v in self.report.unavailable.items()
                            if not v.startswith("no topic of type"))
            why = why or "no topic had a usable message"
            lost = self.report.records_skipped
            if lost:
                why += f" ({lost} message(s) skipped: {', '.join(self.report.skipped_reasons)})"
        ranges = self.report.lost_bytes
        if ranges:
            why += (f"; the file is damaged ({len(ranges)} lost byte range(s), first {ranges[0]['start']}.."
                    f"{ranges[0]['end']}: {ranges[0]['reason']})")
        elif self.report.truncated_tail_bytes:
            why += f"; the file is truncated ({self.report.truncated_tail_bytes} tail bytes unreadable)"
        gone = self.report.missing_bytes
        if gone:
            why += f"; the file is cut: bytes from {gone[0]['start']} declared but missing ({gone[0]['reason']})"
        return (f"{self.path}: nothing to import: {why}; {topics_text(self.topics)}; map a topic with "
                f"--map STREAM=TOPIC (types qlog reads: {', '.join(_known_short())})")

    def _derive(self, stream: str, t: _Topic, stamps: np.ndarray, fields: dict[str, np.ndarray],
                ext: Extracted, issues: list[Issue]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Velocity (and body rates, with an orientation) differentiated from the poses at ``stamps`` (ns).

        A pose with no neighbour near enough to differentiate (alone between two gaps, such as a
        wild stamp) has no velocity: it is dropped and counted; a stream of such poses keeps its
        poses and goes without velocity.
        """
        t_s = (stamps - stamps[0]).astype(np.float64) * 1e-9
        vel, rate = derive_motion(t_s, fields["pos_w_m"], fields.get("q_wb"))
        derived = {"vel_w_m_s": vel}
        if rate is not None and "rate_b_rad_s" not in fields:
            derived["rate_b_rad_s"] = rate
        ok = np.ones(t_s.size, bool)
        for a in derived.values():
            ok &= np.isfinite(a).all(axis=1)
        if not ok.any():
            self.report.notes.append(f"{stream}: {', '.join(derived)} from {t.name} unavailable: no two "
                                     f"poses close enough in time to differentiate")
            ext.attrs.pop("vel_derived", None)
            if "rate_b_rad_s" in derived:
                ext.attrs.pop("rate_derived", None)
            return stamps, fields
        fields.update(derived)
        if not ok.all():
            n = int(np.count_nonzero(~ok))
            self.report.skip(f"{stream}: isolated pose, velocity undefined", n)
            issues.append(Issue("isolated_samples", f"{n} pose(s) from {t.name} have no neighbour within the "
                                                    f"differentiation window (wild stamps or gaps); dropped",
                                stream))
            stamps = stamps[ok]
            fields = {k: v[ok] for k, v in fields.items()}
        return stamps, fields

    def _extract(self, stream: str, t: _Topic,
                 issues: list[Issue]) -> tuple[np.ndarray, Extracted, str] | None:
        rep = self.report
        if not t.series.n:
            rep.unavailable[stream] = f"{t.name} has no decodable messages"
            return None
        conv = t.converter
        if conv is None:  # set aside after its messages were gathered (a definition it cannot decode)
            rep.unavailable[stream] = f"{t.name}: {t.msgtype} has no converter"
            return None
        log_ns, ext, notes = t.series.result()
        rep.notes.extend(f"{stream}: {n}" for n in notes)
        ext = conv.finish(ext)
        ok = np.ones(log_ns.size, bool)
        for name, a in list(ext.fields.items()):
            finite = np.isfinite(a).reshape(a.shape[0], -1).all(axis=1)
            if a.ndim == 2 and a.shape[1] == 0 or not finite.any():
                del ext.fields[name]
                rep.notes.append(f"{stream}: {name} from {t.name} is empty or never finite; left out")
                continue
            if name == "q_wb":
                with np.errstate(over="ignore", invalid="ignore"):
                    norm = np.linalg.norm(np.nan_to_num(a), axis=1)
                    finite &= np.isfinite(norm) & (norm > 1e-9)
            ok &= finite
        if not ext.fields:
            rep.unavailable[stream] = f"{t.name} ({t.msgtype}) carries no usable values"
            return None
        if not ok.all():
            rep.skip(f"{stream}: non-finite or zero-quaternion sample", int(np.count_nonzero(~ok)))
            log_ns = log_ns[ok]
            ext.fields = {k: v[ok] for k, v in ext.fields.items()}
            if ext.stamp_ns is not None:
                ext.stamp_ns = ext.stamp_ns[ok]
        if not log_ns.size:
            rep.unavailable[stream] = f"{t.name} ({t.msgtype}) has no finite samples"
            return None
        stamps, how = self._time_base(stream, t, ext, log_ns, issues)
        return stamps, ext, how

    def _time_base(self, stream: str, t: _Topic, ext: Extracted, log_ns: np.ndarray,
                   issues: list[Issue]) -> tuple[np.ndarray, str]:
        """Message stamps when set (non-zero), log time otherwise; clock jumps fall back to log time."""
        jump_ns = CLOCK_JUMP_S * 1e9
        st = ext.stamp_ns
        if st is None:
            return self._jumps(stream, log_ns, "log time (message has no stamp)", issues)
        if ext.stamp_source == "px4 timestamp":
            offset = int(np.median(log_ns - st))
            st = st + offset
            how = f"px4 timestamp + median offset to log time ({offset * 1e-9:.6f} s)"
        else:
            unset = st == 0
            if unset.all():
                return self._jumps(stream, log_ns, "log time (header stamps not set)", issues)
            how = "header.stamp"
            if unset.any():
                st = np.where(unset, log_ns, st)
                how += f" ({int(unset.sum())} unset stamps took log time)"
        d_st = np.diff(st)
        # the message clock steps and log time does not (a recorder stall is the reverse)
        mismatch = (np.abs(d_st) > jump_ns) & (np.abs(d_st - np.diff(log_ns)) > jump_ns)
        if mismatch.any() and not np.any(np.diff(log_ns) < -jump_ns):
            n = int(np.count_nonzero(mismatch))
            issues.append(Issue("clock_jump", f"{n} jump(s) of the message clock against log time; "
                                              f"used log time", stream))
            return log_ns, f"log time ({n} clock jump(s) in message stamps)"
        return self._jumps(stream, st, how, issues)

    @staticmethod
    def _jumps(stream: str, st: np.ndarray, how: str, issues: list[Issue]) -> tuple[np.ndarray, str]:
        """Backward jumps left in the chosen stamps (both clocks jumped): kept, sorted, reported."""
        n = int(np.count_nonzero(np.diff(st) < -CLOCK_JUMP_S * 1e9))
        if n:
            issues.append(Issue("clock_jump", f"{n} backward clock jump(s) in message stamps and log time; "
                                              f"samples kept and sorted by stamp", stream))
            how += f" ({n} clock jump(s), log time jumps too)"
        return st, how


def _known_types() -> list[str]:
    from qlog.io.ros.convert import ARRAY_TYPES, CONVERTERS
    return list(CONVERTERS) + list(ARRAY_TYPES)


def _known_short() -> list[str]:
    from qlog.io.ros.convert import CONVERTERS
    return sorted(CONVERTERS) + ["std_msgs/msg/*MultiArray (motors, mapped only)"]


def one_line(e: object) -> str:
    """An exception's text on one line (library messages such as YAML errors span several)."""
    return " ".join(str(e).split())


TOPICS_LISTED = 30
"""Topics named in one error message; a bag with hundreds of topics gets a count for the rest."""


def topics_text(topics: dict[str, str]) -> str:
    """``topics present: /a (type), /b (type)`` for error messages (the first :data:`TOPICS_LISTED`)."""
    if not topics:
        return "the log holds no topics"
    items = sorted(topics.items())
    more = f", ... and {len(items) - TOPICS_LISTED} more" if len(items) > TOPICS_LISTED else ""
    return (f"{len(items)} topic(s) present: " + ", ".join(f"{n} ({m})" for n, m in items[:TOPICS_LISTED])
            + more)


def _why_missing(kind: str, topics: dict[str, str]) -> str:
    from qlog.io.ros.convert import CONVERTERS
    types = sorted(m for m, c in CONVERTERS.items() if c.kind == kind)
    return f"no topic of type {', '.join(types)}; map one with --map {kind}=TOPIC"


def _clock_of(t0_ns: int) -> str:
    return "ROS time, ns since the Unix epoch" if t0_ns > 10**17 else "ROS time (simulated or boot clock)"
