"""Model inputs from named physical quantities: column order, units, normalisation.

A :class:`FeatureSpec` names the quantities a model sees, in order (thesis
(4.63) uses ``p, v``; the outdoor flights of 6.4 use ``v`` alone, the
default). :func:`build_inputs` turns plain time-major arrays into the design
matrix ``X`` (N, d) in that order. The spec travels with an exported model so
the onboard side builds the same vector.

============ ======================================= ========= ============================
quantity     columns                                 unit      needs (keyword arrays)
============ ======================================= ========= ============================
``p``        pos_w_{x,y,z}_m                         m         pos_w_m (N, 3)
``v``        vel_w_{x,y,z}_m_s (world ENU)           m/s       vel_w_m_s (N, 3)
``v_b``      vel_b_{x,y,z}_m_s (body FLU)            m/s       vel_b_m_s, or vel_w_m_s + q_wb
``yaw``      yaw_sin, yaw_cos                        1         yaw_rad (N,), or q_wb (N, 4)
``uz``       uz_w_{x,y,z}_m_s2: u z, the commanded   m/s^2     uz_w_m_s2 (N, 3), or
             mass-normalised thrust along body z               thrust_accel_m_s2 (N,) + q_wb
``w``        rate_b_{x,y,z}_rad_s                    rad/s     rate_b_rad_s (N, 3)
``rpm``      rpm_1 ... rpm_n                         rpm       rpm (N, n)
``const``    const                                   1         (nothing)
============ ======================================= ========= ============================
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from qlog import rotations
from qlog.errors import MissingDataError


@dataclass(frozen=True)
class Column:
    """One input column: ``name`` (unit last), ``unit``, source ``quantity`` and ``frame``."""

    name: str
    unit: str
    quantity: str
    frame: str


@dataclass(frozen=True)
class Quantity:
    """A named input quantity: its column stems, unit, frame and one-line meaning."""

    name: str
    columns: tuple[str, ...]
    unit: str
    frame: str
    meaning: str


_XYZ = ("x", "y", "z")
QUANTITIES: dict[str, Quantity] = {
    q.name: q
    for q in (
        Quantity("p", tuple(f"pos_w_{a}_m" for a in _XYZ), "m", "world ENU", "position"),
        Quantity("v", tuple(f"vel_w_{a}_m_s" for a in _XYZ), "m/s", "world ENU", "velocity"),
        Quantity("v_b", tuple(f"vel_b_{a}_m_s" for a in _XYZ), "m/s", "body FLU",
                 "velocity in the body frame"),
        Quantity("yaw", ("yaw_sin", "yaw_cos"), "1", "world ENU", "sine and cosine of the ZYX yaw"),
        Quantity("uz", tuple(f"uz_w_{a}_m_s2" for a in _XYZ), "m/s^2", "world ENU",
                 "commanded acceleration u z: mass-normalised thrust along body z"),
        Quantity("w", tuple(f"rate_b_{a}_rad_s" for a in _XYZ), "rad/s", "body FLU", "body angular rate"),
        Quantity("rpm", (), "rpm", "rotor i", "rotor speeds, one column per rotor"),
        Quantity("const", ("const",), "1", "-", "a constant 1 (affine models)"),
    )
}
"""Input quantity name -> definition. ``rpm`` has ``n_rotors`` columns ``rpm_1..rpm_n``."""


@dataclass(frozen=True)
class FeatureSpec:
    """Which quantities a model takes as input, in order, and their training statistics.

    Parameters
    ----------
    quantities : tuple of str
        Keys of :data:`QUANTITIES`, in column order. Default ``("v",)``: world
        velocity, as flown in thesis 6.4.
    n_rotors : int
        Number of ``rpm`` columns.
    mean, std : tuple of float, optional
        Per-column mean and standard deviation of the training inputs
        (:meth:`with_normalization`); ``None`` until fitted.
    """

    quantities: tuple[str, ...] = ("v",)
    n_rotors: int = 4
    mean: tuple[float, ...] | None = None
    std: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        qs = tuple(self.quantities)
        object.__setattr__(self, "quantities", qs)
        if not qs:
            raise ValueError("a FeatureSpec needs at least one quantity")
        for q in qs:
            if q not in QUANTITIES:
                raise ValueError(f"unknown input quantity {q!r}; expected one of {', '.join(QUANTITIES)}")
        if len(set(qs)) != len(qs):
            raise ValueError(f"repeated input quantity in {qs}")
        if self.n_rotors < 1:
            raise ValueError(f"n_rotors must be >= 1, got {self.n_rotors}")
        for name in ("mean", "std"):
            v = getattr(self, name)
            if v is not None:
                v = tuple(float(a) for a in v)
                if len(v) != self.n_inputs:
                    raise ValueError(f"{name} has {len(v)} entries; the spec has {self.n_inputs} columns")
                object.__setattr__(self, name, v)

    @classmethod
    def parse(cls, text: str, n_rotors: int = 4) -> FeatureSpec:
        """Spec from a comma-separated list, e.g. ``"v,yaw"`` (the CLI's ``--features``)."""
        return cls(tuple(s.strip() for s in text.split(",") if s.strip()), n_rotors=n_rotors)

    @property
    def columns(self) -> tuple[Column, ...]:
        """The input columns in order."""
        out: list[Column] = []
        for q in self.quantities:
            spec = QUANTITIES[q]
            names = spec.columns or tuple(f"rpm_{i + 1}" for i in range(self.n_rotors))
            out.extend(Column(n, spec.unit, q, spec.frame) for n in names)
        return tuple(out)

    @property
    def names(self) -> list[str]:
        """Column names in order."""
        return [c.name for c in self.columns]

    @property
    def n_inputs(self) -> int:
        """Number of columns d."""
        return len(self.columns)

    def with_normalization(self, X: np.ndarray) -> FeatureSpec:
        """A copy holding the per-column mean and std of training inputs ``X`` (N, d).

        A constant column gets std 1, so :meth:`normalize` leaves it centred at 0.
        """
        X = np.asarray(X, dtype=float)
        if X.ndim != 2 or X.shape[1] != self.n_inputs or X.shape[0] == 0:
            raise ValueError(f"X must have shape (N >= 1, {self.n_inputs}), got {X.shape}")
        std = X.std(axis=0)
        std = np.where(std > 0, std, 1.0)
        return replace(self, mean=tuple(X.mean(axis=0)), std=tuple(std))

    def normalize(self, X: np.ndarray) -> np.ndarray:
        """``(X - mean) / std`` with the stored statistics. (N, d) -> (N, d), dimensionless."""
        if self.mean is None or self.std is None:
            raise ValueError("the spec has no normalisation; call with_normalization(X_train) first")
        return (np.asarray(X, dtype=float) - np.asarray(self.mean)) / np.asarray(self.std)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form (what ``model.json`` stores under ``features``)."""
        return {"quantities": list(self.quantities), "n_rotors": self.n_rotors,
                "mean": None if self.mean is None else list(self.mean),
                "std": None if self.std is None else list(self.std)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> FeatureSpec:
        """Inverse of :meth:`to_dict`."""
        return cls(tuple(d["quantities"]), n_rotors=int(d.get("n_rotors", 4)),
                   mean=d.get("mean"), std=d.get("std"))


def _vec(arrays: Mapping[str, Any], key: str, width: int | None) -> np.ndarray | None:
    a = arrays.get(key)
    if a is None:
        return None
    a = np.asarray(a, dtype=float)
    ok = a.ndim == 1 if width is None else (a.ndim == 2 and (width == 0 or a.shape[1] == width))
    if not ok:
        want = "(N,)" if width is None else f"(N, {width or 'n'})"
        raise ValueError(f"{key} must have shape {want}, got {a.shape}")
    return a


def _missing(quantity: str, needs: str) -> MissingDataError:
    return MissingDataError(f"input {quantity!r} needs {needs}, which the data does not have")


def build_inputs(spec: FeatureSpec, *, n_samples: int | None = None,
                 **arrays: Any) -> tuple[np.ndarray, list[str]]:
    """Design matrix of ``spec`` from plain time-major arrays.

    Parameters
    ----------
    spec : FeatureSpec
        Quantities in column order.
    n_samples : int, optional
        Number of rows; needed only when every quantity is ``const``.
    **arrays
        Any of ``pos_w_m`` (N, 3) m, ``vel_w_m_s`` (N, 3) m/s, ``vel_b_m_s`` (N, 3) m/s,
        ``q_wb`` (N, 4) Hamilton (w, x, y, z), ``yaw_rad`` (N,), ``uz_w_m_s2`` (N, 3),
        ``thrust_accel_m_s2`` (N,) mass-normalised collective thrust, ``rate_b_rad_s`` (N, 3),
        ``rpm`` (N, n_rotors). Only those the spec needs are used.

    Returns
    -------
    X : ndarray, shape (N, d)
        Columns in ``spec.names`` order, SI (RPM for rotor speeds).
    names : list of str
        ``spec.names``.

    Raises
    ------
    MissingDataError
        A quantity's source arrays are absent.
    ValueError
        Arrays of the wrong shape or of different lengths.
    """
    known = {"pos_w_m": 3, "vel_w_m_s": 3, "vel_b_m_s": 3, "q_wb": 4, "yaw_rad": None, "uz_w_m_s2": 3,
             "thrust_accel_m_s2": None, "rate_b_rad_s": 3, "rpm": 0}
    unknown = set(arrays) - set(known)
    if unknown:
        raise TypeError(f"build_inputs got unknown arrays {sorted(unknown)}; "
                        f"expected some of {sorted(known)}")
    a = {k: _vec(arrays, k, w) for k, w in known.items()}
    lengths = {k: v.shape[0] for k, v in a.items() if v is not None}
    if n_samples is not None:
        lengths["n_samples"] = int(n_samples)
    if len(set(lengths.values())) > 1:
        raise ValueError(f"arrays have different lengths: {lengths}")
    if not lengths:
        raise ValueError("no arrays given and no n_samples: cannot tell the number of rows")
    n = next(iter(lengths.values()))
    q = a["q_wb"]
    cols: list[np.ndarray] = []
    for name in spec.quantities:
        if name == "p":
            if a["pos_w_m"] is None:
                raise _missing("p", "pos_w_m")
            cols.append(a["pos_w_m"])
        elif name == "v":
            if a["vel_w_m_s"] is None:
                raise _missing("v", "vel_w_m_s")
            cols.append(a["vel_w_m_s"])
        elif name == "v_b":
            if a["vel_b_m_s"] is not None:
                cols.append(a["vel_b_m_s"])
            elif a["vel_w_m_s"] is not None and q is not None:
                cols.append(rotations.rotate_inverse(q, a["vel_w_m_s"]))
            else:
                raise _missing("v_b", "vel_b_m_s, or vel_w_m_s and q_wb")
        elif name == "yaw":
            if a["yaw_rad"] is not None:
                yaw = a["yaw_rad"]
            elif q is not None:
                yaw = rotations.to_euler_zyx(q)[:, 2]
            else:
                raise _missing("yaw", "yaw_rad or q_wb")
            cols.append(np.column_stack([np.sin(yaw), np.cos(yaw)]))
        elif name == "uz":
            if a["uz_w_m_s2"] is not None:
                cols.append(a["uz_w_m_s2"])
            elif a["thrust_accel_m_s2"] is not None and q is not None:
                z_w = rotations.rotate(q, np.array([0.0, 0.0, 1.0]))
                cols.append(a["thrust_accel_m_s2"][:, None] * z_w)
            else:
                raise _missing("uz", "uz_w_m_s2, or thrust_accel_m_s2 and q_wb")
        elif name == "w":
            if a["rate_b_rad_s"] is None:
                raise _missing("w", "rate_b_rad_s")
            cols.append(a["rate_b_rad_s"])
        elif name == "rpm":
            if a["rpm"] is None:
                raise _missing("rpm", "rpm")
            if a["rpm"].shape[1] != spec.n_rotors:
                raise ValueError(f"rpm has {a['rpm'].shape[1]} rotors; the spec has n_rotors={spec.n_rotors}")
            cols.append(a["rpm"])
        else:
            cols.append(np.ones((n, 1)))
    X = np.column_stack(cols)
    if not np.all(np.isfinite(X)):
        raise ValueError("the inputs have non-finite values")
    return X, spec.names
