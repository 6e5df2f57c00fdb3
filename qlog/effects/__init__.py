"""The catalog of physical effects (public API: names and parameter conventions).

``EFFECTS`` maps an effect name to its :class:`EffectSpec`: parameters with
shapes, units and sign constraints, the channels its physics touches, and the
hooks the gap workflow (:mod:`qlog.gap`) uses to fit it: bounds, the value that
means "no effect", the resolution below which a parameter does not matter, and
the manoeuvre that reveals it. The physics is written once per family in the
modules below (loaded lazily through :attr:`EffectSpec.family`) and is the same
physics the simulator (:mod:`qlog.sim.dynamics`) gives the truth. The parameters
(sizes, units, signs) are read from ``schemas/effects.json``, the same data a vehicle
file's ``[effects.*]`` tables are checked with (:func:`qlog.vehicle.validate_effect`).
Physics (R = R_wb, v world velocity, v_b = R^T v, w body rate):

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

Channels (:mod:`qlog.gap.residuals`): ``translational`` world acceleration from
odometry, ``specific_force`` the accelerometer (body), ``rotational`` body angular
acceleration from the gyro.

Families: drag (linear_drag, quadratic_drag), bias (force_bias, torque_bias),
rotor (thrust_scale, motor_lag, rotor_inertia), inertia (inertia_error),
imu (imu_offset), timing (time_offset).
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import ModuleType
from typing import Any

from qlog.vehicle import effect_parameters, validate_effect

__all__ = ["EFFECTS", "EffectSpec", "ParamSpec", "parse_effect_arg", "validate_effect"]


@dataclass(frozen=True)
class ParamSpec:
    """One effect parameter: ``size`` components (1 = scalar), unit, sign constraint."""

    size: int
    unit: str
    nonnegative: bool = False
    positive: bool = False


def _params(effect: str) -> dict[str, ParamSpec]:
    """An effect's parameters from ``schemas/effects.json``, the data the vehicle file is checked with."""
    return {name: ParamSpec(**spec) for name, spec in effect_parameters()[effect].items()}


@dataclass(frozen=True)
class EffectSpec:
    """A catalog entry: name, parameters, the channels its physics touches and its fit hooks.

    Attributes
    ----------
    name, description : str
    params : parameter name -> :class:`ParamSpec`
    channels : channels whose prediction the effect changes
    family : module of :mod:`qlog.effects` holding its physics (see :attr:`module`)
    null : parameter -> value meaning "no effect" (None: the vehicle's own value, e.g. its time_constant)
    bounds : parameter -> (low, high) physical search range, per component
    resolution : parameter -> size below which a component is physically irrelevant; a
        component whose 95% interval is wider than this is not identifiable from the flight
    reveal : the manoeuvre that excites the effect (reported when a flight does not)
    """

    name: str
    params: Mapping[str, ParamSpec]
    channels: tuple[str, ...]
    description: str
    family: str = ""
    null: Mapping[str, float | None] = field(default_factory=dict)
    bounds: Mapping[str, tuple[float, float]] = field(default_factory=dict)
    resolution: Mapping[str, float] = field(default_factory=dict)
    reveal: str = ""

    @property
    def module(self) -> ModuleType:
        """The family module (imported on first use): its physics and regressors."""
        return importlib.import_module(f"{__name__}.{self.family}")

    @property
    def size(self) -> int:
        """Total number of scalar parameter components."""
        return sum(p.size for p in self.params.values())


_T, _S, _R = ("translational",), ("specific_force",), ("rotational",)

EFFECTS: dict[str, EffectSpec] = {
    e.name: e
    for e in (
        EffectSpec("linear_drag", _params("linear_drag"), _T + _S,
                   "body-frame rotor drag proportional to velocity", family="drag",
                   null={"d": 0.0}, bounds={"d": (0.0, 5.0)}, resolution={"d": 0.05},
                   reveal="fly at >= 2 m/s along each body axis (z: climb and descend)"),
        EffectSpec("quadratic_drag", _params("quadratic_drag"), _T + _S,
                   "body-frame aerodynamic drag quadratic in velocity", family="drag",
                   null={"c": 0.0}, bounds={"c": (0.0, 5.0)}, resolution={"c": 0.02},
                   reveal="fly faster than 5 m/s, at varying speeds, along each body axis"),
        EffectSpec("force_bias", _params("force_bias"), _T + _S,
                   "constant world-frame acceleration (wind, tether)", family="bias",
                   null={"accel": 0.0}, bounds={"accel": (-20.0, 20.0)}, resolution={"accel": 0.05},
                   reveal="any flight with odometry; z: vary thrust (climbs) to separate it from thrust_scale"),
        EffectSpec("thrust_scale", _params("thrust_scale"), _T + _S + _R,
                   "every rotor force multiplied by scale (mass or thrust-curve error)", family="rotor",
                   null={"scale": 1.0}, bounds={"scale": (0.5, 2.0)}, resolution={"scale": 0.02},
                   reveal="vary thrust (climbs, descents) and command torques"),
        EffectSpec("motor_lag", _params("motor_lag"), _T + _S + _R,
                   "rotors follow commands with a first-order lag", family="rotor",
                   null={"tau": None}, bounds={"tau": (0.0, 0.3)}, resolution={"tau": 0.005},
                   reveal="rapid rotor speed changes: yaw steps, aggressive attitude or thrust steps"),
        EffectSpec("rotor_inertia", _params("rotor_inertia"), _R,
                   "rotor angular momentum, thesis (5.3)-(5.5)", family="rotor",
                   null={"inertia": 0.0}, bounds={"inertia": (0.0, 1e-3)}, resolution={"inertia": 5e-6},
                   reveal="yaw steps or other rapid changes of the rotors' net spin"),
        EffectSpec("inertia_error", _params("inertia_error"), _R,
                   "true inertia = scale * nominal inertia", family="inertia",
                   null={"scale": 1.0}, bounds={"scale": (0.5, 2.0)}, resolution={"scale": 0.05},
                   reveal="angular accelerations about every axis: attitude and yaw steps"),
        EffectSpec("torque_bias", _params("torque_bias"), _R,
                   "constant body torque (CG offset, bent motor)", family="bias",
                   null={"torque": 0.0}, bounds={"torque": (-0.5, 0.5)}, resolution={"torque": 0.001},
                   reveal="any flight with gyro and rotor speeds (hover suffices)"),
        EffectSpec("imu_offset", _params("imu_offset"), _S,
                   "accelerometer away from the CG", family="imu",
                   null={"position": 0.0}, bounds={"position": (-0.5, 0.5)}, resolution={"position": 0.01},
                   reveal="body rates and angular accelerations about every axis"),
        EffectSpec("time_offset", _params("time_offset"), _T,
                   "odometry stamps late relative to the IMU", family="timing",
                   null={"delay": 0.0}, bounds={"delay": (-0.2, 0.2)}, resolution={"delay": 0.005},
                   reveal="rapid thrust changes with odometry: climbs, dashes, stops"),
    )
}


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
