"""vehicle.toml -> Vehicle: mass, inertia, rotor geometry, thrust curve, mixer, IMU scales, effects.

Format (all SI, body frame FLU)::

    [vehicle]
    name = "example"
    mass = 1.10                          # kg
    inertia = [0.0105, 0.0110, 0.0190]   # kg m^2, diagonal (a 3x3 list also accepted)
    [rotors]
    positions = [[0.12,-0.12,0],[-0.12,0.12,0],[0.12,0.12,0],[-0.12,-0.12,0]]   # m
    directions = [1, 1, -1, -1]          # +1 = spins CCW seen from above
    thrust_curve = [6.0e-8, 0.0, 0.0]    # f = a r^2 + b r + c, r in RPM, f in N  (thesis 2.7)
    torque_coefficient = 0.016           # m; yaw torque of rotor i = -direction_i c_tau f_i (2.8)
    time_constant = 0.0                  # s, first-order motor lag
    [imu]
    gyro_scale = 1.0652644e-3            # rad/s per LSB
    accel_scale = 4.7884e-3              # m/s^2 per LSB
    [effects.linear_drag]                # optional: effects known to act on this vehicle
    d = [0.4, 0.4, 0.1]

The effects and their parameters (sizes, units, signs) are plain data in ``schemas/effects.json``,
read here to validate ``[effects.*]`` and by :mod:`qlog.effects` to build its catalog, so the
vehicle needs nothing above the core.
"""

from __future__ import annotations

import math
import stat
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from qlog.errors import VehicleError
from qlog.schema import load_schema
from qlog.units import G0_M_S2

E3 = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class Vehicle:
    """Nominal multirotor model (thesis 2.6-2.9).

    Attributes
    ----------
    mass_kg : float
    inertia_kg_m2 : (3, 3) ndarray, body FLU
    rotor_pos_b_m : (n, 3) ndarray, body FLU
    rotor_dir : (n,) ndarray of +1 (CCW from above) / -1
    thrust_curve_rpm : (3,) ndarray, f = a r^2 + b r + c with r in RPM, f in N
    torque_coefficient_m : float, c_tau
    time_constant_s : float, first-order motor lag (0 = none)
    gyro_scale, accel_scale : float or None, raw LSB -> rad/s, m/s^2
    effects : mapping effect name -> parameters (see qlog.effects)
    """

    name: str
    mass_kg: float
    inertia_kg_m2: np.ndarray
    rotor_pos_b_m: np.ndarray
    rotor_dir: np.ndarray
    thrust_curve_rpm: np.ndarray
    torque_coefficient_m: float
    time_constant_s: float = 0.0
    gyro_scale: float | None = None
    accel_scale: float | None = None
    effects: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    source: str = ""

    @property
    def n_rotors(self) -> int:
        return int(self.rotor_pos_b_m.shape[0])

    @property
    def mixer(self) -> np.ndarray:
        """M (4, n): [T; tau_b] = M f, f the rotor forces in N (thesis 2.9)."""
        cols = []
        for p, d in zip(self.rotor_pos_b_m, self.rotor_dir):
            tau = np.cross(p, E3) - d * self.torque_coefficient_m * E3
            cols.append(np.concatenate([[1.0], tau]))
        return np.array(cols).T

    def rotor_force_n(self, rpm: npt.ArrayLike) -> np.ndarray:
        """Rotor thrust f_i(r) = a r^2 + b r + c in N (thesis 2.7); rpm any shape."""
        a, b, c = self.thrust_curve_rpm
        r = np.asarray(rpm, dtype=float)
        return a * r * r + b * r + c

    def rpm_for_force(self, force_n: npt.ArrayLike) -> np.ndarray:
        """Inverse thrust curve (thesis 2.72): the non-negative RPM giving each force."""
        a, b, c = self.thrust_curve_rpm
        f = np.asarray(force_n, dtype=float)
        if a == 0.0:
            return np.maximum((f - c) / b, 0.0)
        disc = np.maximum(b * b - 4.0 * a * (c - f), 0.0)
        return np.maximum((-b + np.sqrt(disc)) / (2.0 * a), 0.0)

    def wrench(self, rpm: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Collective thrust (N,) N and body torque (N, 3) N m from rotor speeds (N, n) RPM."""
        f = self.rotor_force_n(rpm)
        w = f @ self.mixer.T
        return w[..., 0], w[..., 1:]

    @property
    def hover_rpm(self) -> float:
        """RPM at which equal rotors carry the weight."""
        return float(self.rpm_for_force(self.mass_kg * G0_M_S2 / self.n_rotors))

    def to_toml(self) -> str:
        """The vehicle as vehicle.toml text (round-trips through :func:`load_vehicle`)."""
        def vec(a) -> str:
            return "[" + ", ".join(_num(x) for x in np.ravel(a)) + "]"

        inertia = self.inertia_kg_m2
        if np.allclose(inertia, np.diag(np.diag(inertia))):
            inertia_txt = vec(np.diag(inertia))
        else:
            inertia_txt = "[" + ", ".join(vec(r) for r in inertia) + "]"
        lines = [
            "[vehicle]", f'name = "{self.name}"', f"mass = {_num(self.mass_kg)}", f"inertia = {inertia_txt}",
            "", "[rotors]", "positions = [" + ", ".join(vec(p) for p in self.rotor_pos_b_m) + "]",
            "directions = [" + ", ".join(str(int(d)) for d in self.rotor_dir) + "]",
            f"thrust_curve = {vec(self.thrust_curve_rpm)}",
            f"torque_coefficient = {_num(self.torque_coefficient_m)}",
            f"time_constant = {_num(self.time_constant_s)}",
        ]
        if self.gyro_scale is not None or self.accel_scale is not None:
            lines += ["", "[imu]"]
            if self.gyro_scale is not None:
                lines.append(f"gyro_scale = {_num(self.gyro_scale)}")
            if self.accel_scale is not None:
                lines.append(f"accel_scale = {_num(self.accel_scale)}")
        for name, params in self.effects.items():
            lines += ["", f"[effects.{name}]"]
            for k, v in params.items():
                lines.append(f"{k} = {vec(v) if np.ndim(v) else _num(v)}")
        return "\n".join(lines) + "\n"


def _num(x: float) -> str:
    return repr(float(x))


_MAX_VEHICLE_BYTES = 1 << 20  # a vehicle.toml is a few hundred bytes; anything this big is not one


def load_vehicle(path: str | Path) -> Vehicle:
    """Read and validate a vehicle.toml.

    Raises
    ------
    VehicleError
        Naming the file and key for a missing key, a wrong type or shape or a non-physical value; or
        a file that is not UTF-8 TOML text (binary, UTF-16, a device or FIFO, too large).
    """
    p = Path(path)
    try:
        st = p.stat()
        if not stat.S_ISREG(st.st_mode):
            what = "a folder" if stat.S_ISDIR(st.st_mode) else "not a regular file (a device, FIFO or socket)"
            raise VehicleError(f"{p}: cannot read vehicle file: expected a TOML text file, found {what}")
        if st.st_size > _MAX_VEHICLE_BYTES:
            raise VehicleError(f"{p}: not a vehicle file: expected a small TOML text file, "
                               f"found {st.st_size} bytes")
        raw = p.read_bytes()
    except OSError as e:
        raise VehicleError(f"{p}: cannot read vehicle file ({e.strerror or e})") from e
    text = _decode(p, raw)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise VehicleError(f"{p}: not valid TOML ({' '.join(str(e).split())})") from e
    return vehicle_from_dict(data, source=str(p))


def _decode(p: Path, raw: bytes) -> str:
    if raw.startswith((b"\xff\xfe", b"\xfe\xff")):
        raise VehicleError(f"{p}: vehicle file is UTF-16 text; expected UTF-8 (save it as UTF-8)")
    if b"\x00" in raw:
        raise VehicleError(f"{p}: not a vehicle file: expected UTF-8 TOML text, found binary data "
                           f"(a NUL byte at byte {raw.index(0)})")
    try:
        return raw.decode("utf-8").removeprefix("\ufeff")
    except UnicodeDecodeError as e:
        raise VehicleError(f"{p}: not a vehicle file: expected UTF-8 TOML text, found byte "
                           f"0x{raw[e.start]:02x} at byte {e.start}") from None


def _found(value: Any) -> str:
    """What a value is, for a message: its TOML type and a short repr."""
    kind = {bool: "a boolean", str: "a string", int: "a number", float: "a number", list: "a list",
            dict: "a table"}.get(type(value), f"a {type(value).__name__}")
    text = repr(value)
    return f"{kind} {text if len(text) <= 60 else text[:57] + '...'}"


def _numbers_only(value: Any) -> bool:
    """True for a number or a (nested) list of numbers; booleans and strings are not numbers."""
    if isinstance(value, list):
        return all(_numbers_only(v) for v in value)
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def vehicle_from_dict(data: Mapping[str, Any], source: str = "<dict>") -> Vehicle:
    """Validate a parsed vehicle mapping (the TOML structure) into a :class:`Vehicle`."""
    def table(section: str) -> Mapping[str, Any] | None:
        sec = data.get(section)
        if sec is not None and not isinstance(sec, Mapping):
            raise VehicleError(f"{source}: [{section}] must be a table of keys, found {_found(sec)}")
        return sec

    def get(section: str, key: str, required: bool = True, default: Any = None) -> Any:
        sec = table(section)
        if sec is None or key not in sec:
            if required:
                raise VehicleError(f"{source}: missing key [{section}] {key}")
            return default
        return sec[key]

    def arr(section: str, key: str, value: Any, shape_ok, expected: str) -> np.ndarray:
        if not _numbers_only(value):
            raise VehicleError(f"{source}: [{section}] {key} must be {expected}, found {_found(value)}")
        try:
            a = np.asarray(value, dtype=float)
        except (TypeError, ValueError) as e:  # ragged nesting
            raise VehicleError(f"{source}: [{section}] {key} must be {expected}, found {_found(value)}") from e
        if not shape_ok(a.shape):
            raise VehicleError(f"{source}: [{section}] {key} must be {expected}, found {_found(value)} "
                               f"(shape {list(a.shape)})")
        if not np.all(np.isfinite(a)):
            raise VehicleError(f"{source}: [{section}] {key} must be finite numbers, found {_found(value)}")
        return a

    def scalar(section: str, key: str, value: Any) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise VehicleError(f"{source}: [{section}] {key} must be a finite number, found {_found(value)}")
        return float(value)

    for section in ("vehicle", "rotors", "imu"):
        table(section)
    name = get("vehicle", "name", required=False, default=Path(source).stem)
    if not isinstance(name, str):
        raise VehicleError(f"{source}: [vehicle] name must be a string, found {_found(name)}")
    mass = scalar("vehicle", "mass", get("vehicle", "mass"))
    if mass <= 0:
        raise VehicleError(f"{source}: [vehicle] mass must be > 0 kg, got {mass}")
    inertia = arr("vehicle", "inertia", get("vehicle", "inertia"), lambda s: s in ((3,), (3, 3)),
                  "3 diagonal values or a 3x3 list (kg m^2)")
    if inertia.shape == (3,):
        inertia = np.diag(inertia)
    if not np.allclose(inertia, inertia.T, rtol=1e-9, atol=1e-12):
        raise VehicleError(f"{source}: [vehicle] inertia must be symmetric, found {inertia.tolist()}")
    eig = np.linalg.eigvalsh(inertia)
    if np.any(eig <= 0):
        raise VehicleError(f"{source}: [vehicle] inertia must be positive definite, eigenvalues {eig.tolist()}")
    pos = arr("rotors", "positions", get("rotors", "positions"), lambda s: len(s) == 2 and s[1] == 3 and s[0] >= 1,
              "a list of [x, y, z] rotor positions (m)")
    n = pos.shape[0]
    dirs = arr("rotors", "directions", get("rotors", "directions"), lambda s: s == (n,),
               f"{n} values of +1 or -1 (one per rotor position)")
    if not np.all(np.isin(dirs, (-1.0, 1.0))):
        raise VehicleError(f"{source}: [rotors] directions must each be +1 or -1, got {dirs.tolist()}")
    curve = arr("rotors", "thrust_curve", get("rotors", "thrust_curve"), lambda s: s == (3,),
                "[a, b, c] with f = a r^2 + b r + c (r in RPM, f in N)")
    if curve[0] < 0 or (curve[0] == 0 and curve[1] <= 0):
        raise VehicleError(f"{source}: [rotors] thrust_curve must give thrust rising with RPM, got {curve.tolist()}")
    ctau = scalar("rotors", "torque_coefficient", get("rotors", "torque_coefficient"))
    if ctau < 0:
        raise VehicleError(f"{source}: [rotors] torque_coefficient must be >= 0 m, got {ctau}")
    tc = scalar("rotors", "time_constant", get("rotors", "time_constant", required=False, default=0.0))
    if tc < 0:
        raise VehicleError(f"{source}: [rotors] time_constant must be >= 0 s, got {tc}")
    scales = {}
    for key in ("gyro_scale", "accel_scale"):
        v = get("imu", key, required=False)
        if v is not None:
            v = scalar("imu", key, v)
            if v <= 0:
                raise VehicleError(f"{source}: [imu] {key} must be > 0, got {v}")
        scales[key] = v
    effects = data.get("effects", {}) or {}
    if not isinstance(effects, Mapping):
        raise VehicleError(f"{source}: [effects] must be a table of effect tables, found {_found(effects)}")
    checked = {}
    for ename, params in effects.items():
        if isinstance(params, Mapping):
            bad = next((k for k, v in params.items() if not _numbers_only(v)), None)
            if bad is not None:
                raise VehicleError(f"{source}: [effects.{ename}] {bad} must be a number or a list of numbers, "
                                   f"found {_found(params[bad])}")
        try:
            checked[ename] = validate_effect(ename, params)
        except ValueError as e:
            raise VehicleError(f"{source}: [effects.{ename}] {e}") from e
    return Vehicle(name=name, mass_kg=mass, inertia_kg_m2=inertia, rotor_pos_b_m=pos, rotor_dir=dirs,
                   thrust_curve_rpm=curve, torque_coefficient_m=ctau, time_constant_s=tc,
                   gyro_scale=scales["gyro_scale"], accel_scale=scales["accel_scale"], effects=checked,
                   source=source)


def effect_parameters() -> Mapping[str, Mapping[str, Mapping[str, Any]]]:
    """The catalog's effects in order: effect -> parameter -> ``size``, ``unit`` and optional
    ``nonnegative`` / ``positive`` (``schemas/effects.json``; :data:`qlog.effects.EFFECTS` is built on it)."""
    return load_schema("effects.json")["effects"]


def validate_effect(name: str, params: Mapping[str, Any]) -> dict[str, Any]:
    """Check an effect's parameters against the catalog (:func:`effect_parameters`).

    Returns the parameters as floats (scalars) or lists of floats (vectors).

    Raises
    ------
    ValueError
        Unknown effect or parameter, wrong size, or a value of the wrong sign.
    """
    catalog = effect_parameters()
    spec = catalog.get(name)
    if spec is None:
        raise ValueError(f"unknown effect {name!r}; known: {', '.join(catalog)}")
    if not isinstance(params, Mapping):
        raise ValueError(f"parameters of {name} must be a table, got {params!r}")
    unknown = set(params) - set(spec)
    if unknown:
        raise ValueError(f"{name} has no parameter {min(unknown)!r}; expected {', '.join(spec)}")
    out: dict[str, Any] = {}
    for pname, ps in spec.items():
        size, unit = int(ps["size"]), str(ps["unit"])
        if pname not in params:
            raise ValueError(f"{name} needs parameter {pname!r} ({size} value(s), {unit})")
        try:
            a = np.asarray(params[pname], dtype=float).ravel()
        except (TypeError, ValueError) as e:
            raise ValueError(f"{name}.{pname} must be numeric, got {params[pname]!r}") from e
        if a.size != size:
            raise ValueError(f"{name}.{pname} must have {size} value(s) ({unit}), got {a.size}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name}.{pname} must be finite")
        if ps.get("nonnegative", False) and np.any(a < 0):
            raise ValueError(f"{name}.{pname} must be >= 0 ({unit}), got {a.tolist()}")
        if ps.get("positive", False) and np.any(a <= 0):
            raise ValueError(f"{name}.{pname} must be > 0, got {a.tolist()}")
        out[pname] = float(a[0]) if size == 1 else a.tolist()
    return out
