"""The catalog of physical effects (public API: names and parameter conventions).

``EFFECTS`` maps an effect name to its :class:`EffectSpec`: parameters with
shapes, units and sign constraints, and the physics it adds to the truth
(implemented by the simulator, :mod:`qlog.sim.dynamics`, and fitted by the
gap workflow). Physics (R = R_wb, v world velocity, v_b = R^T v):

=============== ================================ ==============================================
name            parameters                       effect on the truth
=============== ================================ ==============================================
linear_drag     d = [dx, dy, dz] 1/s             a += -R diag(d) R^T v
quadratic_drag  c = [cx, cy, cz] 1/m             a += -R (c * |v_b| * v_b)
force_bias      accel = [ax, ay, az] m/s^2       a += accel (world)
thrust_scale    scale                            every rotor force multiplied by scale
motor_lag       tau s                            rotors follow commands with first-order lag tau
rotor_inertia   inertia kg m^2                   thesis (5.3)-(5.5) rotor angular momentum
inertia_error   scale = [sx, sy, sz]             true inertia = scale * nominal inertia
torque_bias     torque = [tx, ty, tz] N m        constant body torque
imu_offset      position = [x, y, z] m           f_imu = f_cg + dw/dt x r + w x (w x r)
time_offset     delay s                          odometry stamps late by delay
=============== ================================ ==============================================
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np


@dataclass(frozen=True)
class ParamSpec:
    """One effect parameter: ``size`` components (1 = scalar), unit, sign constraint."""

    size: int
    unit: str
    nonnegative: bool = False
    positive: bool = False


@dataclass(frozen=True)
class EffectSpec:
    """A catalog entry: name, parameters and which channels its physics touches."""

    name: str
    params: Mapping[str, ParamSpec]
    channels: tuple[str, ...]
    description: str


EFFECTS: dict[str, EffectSpec] = {
    e.name: e
    for e in (
        EffectSpec("linear_drag", {"d": ParamSpec(3, "1/s", nonnegative=True)}, ("translational",),
                   "body-frame rotor drag proportional to velocity"),
        EffectSpec("quadratic_drag", {"c": ParamSpec(3, "1/m", nonnegative=True)}, ("translational",),
                   "body-frame aerodynamic drag quadratic in velocity"),
        EffectSpec("force_bias", {"accel": ParamSpec(3, "m/s^2")}, ("translational",),
                   "constant world-frame acceleration (wind, tether)"),
        EffectSpec("thrust_scale", {"scale": ParamSpec(1, "1", positive=True)}, ("translational", "rotational"),
                   "every rotor force multiplied by scale (mass or thrust-curve error)"),
        EffectSpec("motor_lag", {"tau": ParamSpec(1, "s", nonnegative=True)}, ("translational", "rotational"),
                   "rotors follow commands with a first-order lag"),
        EffectSpec("rotor_inertia", {"inertia": ParamSpec(1, "kg m^2", nonnegative=True)}, ("rotational",),
                   "rotor angular momentum, thesis (5.3)-(5.5)"),
        EffectSpec("inertia_error", {"scale": ParamSpec(3, "1", positive=True)}, ("rotational",),
                   "true inertia = scale * nominal inertia"),
        EffectSpec("torque_bias", {"torque": ParamSpec(3, "N m")}, ("rotational",),
                   "constant body torque (CG offset, bent motor)"),
        EffectSpec("imu_offset", {"position": ParamSpec(3, "m")}, ("specific_force",),
                   "accelerometer away from the CG"),
        EffectSpec("time_offset", {"delay": ParamSpec(1, "s")}, ("translational",),
                   "odometry stamps late relative to the IMU"),
    )
}


def validate_effect(name: str, params: Mapping[str, Any]) -> dict[str, Any]:
    """Check an effect's parameters against the catalog.

    Returns the parameters as floats (scalars) or lists of floats (vectors).

    Raises
    ------
    ValueError
        Unknown effect or parameter, wrong size, or a value of the wrong sign.
    """
    spec = EFFECTS.get(name)
    if spec is None:
        raise ValueError(f"unknown effect {name!r}; known: {', '.join(EFFECTS)}")
    if not isinstance(params, Mapping):
        raise ValueError(f"parameters of {name} must be a table, got {params!r}")
    unknown = set(params) - set(spec.params)
    if unknown:
        raise ValueError(f"{name} has no parameter {sorted(unknown)[0]!r}; expected {', '.join(spec.params)}")
    out: dict[str, Any] = {}
    for pname, ps in spec.params.items():
        if pname not in params:
            raise ValueError(f"{name} needs parameter {pname!r} ({ps.size} value(s), {ps.unit})")
        try:
            a = np.asarray(params[pname], dtype=float).ravel()
        except (TypeError, ValueError) as e:
            raise ValueError(f"{name}.{pname} must be numeric, got {params[pname]!r}") from e
        if a.size != ps.size:
            raise ValueError(f"{name}.{pname} must have {ps.size} value(s) ({ps.unit}), got {a.size}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name}.{pname} must be finite")
        if ps.nonnegative and np.any(a < 0):
            raise ValueError(f"{name}.{pname} must be >= 0 ({ps.unit}), got {a.tolist()}")
        if ps.positive and np.any(a <= 0):
            raise ValueError(f"{name}.{pname} must be > 0, got {a.tolist()}")
        out[pname] = float(a[0]) if ps.size == 1 else a.tolist()
    return out


def parse_effect_arg(text: str) -> tuple[str, dict[str, Any]]:
    """Parse a CLI effect ``NAME:PARAM=V[,V...][;PARAM=...]`` e.g. ``linear_drag:d=0.4,0.4,0.1``.

    Raises
    ------
    ValueError
        With a message naming the expected form.
    """
    name, _, rest = text.partition(":")
    name = name.strip()
    params: dict[str, Any] = {}
    if rest.strip():
        for part in rest.split(";"):
            key, eq, val = part.partition("=")
            if not eq:
                raise ValueError(f"effect {text!r}: expected NAME:PARAM=VALUE[,VALUE...], e.g. linear_drag:d=0.4,0.4,0.1")
            try:
                params[key.strip()] = [float(v) for v in val.split(",")]
            except ValueError as e:
                raise ValueError(f"effect {text!r}: {val!r} is not a list of numbers") from e
    return name, validate_effect(name, params)
