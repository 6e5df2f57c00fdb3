"""The nominal model plus catalog effects, evaluated on the measured channels.

Every parameter of the catalog enters the three channels multilinearly once the rotor
speeds (motor_lag's tau) and the odometry clock (time_offset's delay) are fixed, so each
channel prediction is a combination of *basis signals* computed once from the measured
states and rotor speeds and low-passed by the channel's own ``L`` (the low-pass commutes
with constant coefficients, so prediction = filtered physics exactly)::

    translational   a = s R e3 T/m + g + R a_drag_b + accel_bias                  thesis (2.6)
    specific_force  f = s (T/m) e3 + a_drag_b + R^T accel_bias + dw/dt x r + w x (w x r)
    rotational      alpha = I_t^-1 (s tau + tau_bias - I_r (dW_r/dt e3 + w x W_r e3) - w x I_t w)
                                                                                     thesis (2.70), (5.4)

with T, tau the rotor thrust and torques through the mixer (2.7), (2.9) of rotor speeds
lagged by tau, I_t = S^(1/2) I S^(1/2) (inertia_error) and, against odometry, the rotor
forces taken at t - delay. This is the simulator's truth physics (:mod:`qlog.sim.dynamics`),
written on measured states.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from qlog import rotations as rot
from qlog.effects import EFFECTS
from qlog.effects.bias import force_bias_basis_b
from qlog.effects.drag import linear_drag_basis_b, quadratic_drag_basis_b
from qlog.effects.imu import lever_arm_basis_b
from qlog.effects.inertia import gyroscopic_basis_b, scaled_inertia
from qlog.effects.rotor import lagged_bin_means, net_rotor_spin_rad_s, rotor_momentum_basis_b
from qlog.effects.timing import at_delay
from qlog.gap.residuals import Prepared, block_mean, lowpass
from qlog.signal.smoothing import savgol_derivative
from qlog.units import GRAVITY_W_M_S2

__all__ = ["GapModel", "ParamLayout", "base_tau", "merge_effects"]

E3 = np.array([0.0, 0.0, 1.0])
LATTICE_S = 2.5e-4
"""Lattice step of rotor lag and odometry delay on which rotor regressors are computed exactly."""


def _lattice(x: float) -> list[tuple[float, float]]:
    """Lattice nodes around x with their linear-interpolation weights."""
    k = x / LATTICE_S
    lo = np.floor(k + 1e-9)
    a = k - lo
    if a < 1e-6:
        return [(float(lo * LATTICE_S), 1.0)]
    return [(float(lo * LATTICE_S), 1.0 - a), (float((lo + 1) * LATTICE_S), a)]


def base_tau(vehicle_effects: Mapping[str, Mapping[str, Any]], time_constant_s: float) -> float:
    """The rotor lag of a vehicle: its motor_lag effect if it has one, else its time_constant."""
    ml = vehicle_effects.get("motor_lag")
    return float(ml["tau"]) if ml else float(time_constant_s)


def merge_effects(base: Mapping[str, Mapping[str, Any]], extra: Mapping[str, Mapping[str, Any]]) -> dict:
    """Effects of the base (vehicle file) overridden by ``extra``."""
    return {**{k: dict(v) for k, v in base.items()}, **{k: dict(v) for k, v in extra.items()}}


@dataclass(frozen=True)
class Slot:
    """One scalar parameter component in the fit vector."""

    effect: str
    param: str
    comp: int
    size: int
    low: float
    high: float
    null: float
    resolution: float

    @property
    def label(self) -> str:
        return f"{self.effect}.{self.param}" + (f"[{'xyz'[self.comp]}]" if self.size == 3 else "")


class ParamLayout:
    """The scalar parameter vector of a set of effects, with bounds, null values and resolutions.

    Parameters
    ----------
    names : effect names in order
    tau0_s : the base rotor lag (motor_lag's null value)
    """

    def __init__(self, names: list[str] | tuple[str, ...], tau0_s: float) -> None:
        self.names = list(names)
        self.slots: list[Slot] = []
        for name in self.names:
            spec = EFFECTS[name]
            for pname, ps in spec.params.items():
                lo, hi = spec.bounds[pname]
                null = spec.null[pname]
                null = tau0_s if null is None else null
                for k in range(ps.size):
                    self.slots.append(Slot(name, pname, k, ps.size, lo, hi, float(null), spec.resolution[pname]))

    def __len__(self) -> int:
        return len(self.slots)

    @property
    def null(self) -> np.ndarray:
        return np.array([s.null for s in self.slots])

    @property
    def low(self) -> np.ndarray:
        return np.array([s.low for s in self.slots])

    @property
    def high(self) -> np.ndarray:
        return np.array([s.high for s in self.slots])

    @property
    def resolution(self) -> np.ndarray:
        return np.array([s.resolution for s in self.slots])

    def index(self, name: str) -> np.ndarray:
        """Positions of an effect's components in the vector."""
        return np.array([i for i, s in enumerate(self.slots) if s.effect == name], dtype=int)

    def to_effects(self, theta: np.ndarray) -> dict[str, dict[str, Any]]:
        """Vector -> {effect: {param: float or [x, y, z]}} (the vehicle.toml convention)."""
        out: dict[str, dict[str, Any]] = {}
        for s, v in zip(self.slots, theta):
            p = out.setdefault(s.effect, {})
            if s.size == 1:
                p[s.param] = float(v)
            else:
                p.setdefault(s.param, [0.0] * s.size)[s.comp] = float(v)
        return out

    def from_effects(self, effects: Mapping[str, Mapping[str, Any]]) -> np.ndarray:
        """{effect: params} -> vector (null where absent)."""
        out = self.null
        for i, s in enumerate(self.slots):
            if s.effect in effects:
                out[i] = float(np.ravel(effects[s.effect][s.param])[s.comp])
        return out


class GapModel:
    """Channel predictions of the model (nominal + effects) on prepared measurements.

    Basis signals are cached per rotor lag and per odometry delay, so evaluating a new set
    of linear parameters costs a few array operations.
    """

    def __init__(self, prep: Prepared) -> None:
        self.prep = prep
        v = prep.vehicle
        self.mass = float(v.mass_kg)
        self.inertia = np.asarray(v.inertia_kg_m2, dtype=float)
        self.mixer_tau = v.mixer[1:].T  # (n, 3)
        self._rotor: dict[int, dict[str, np.ndarray]] = {}
        self._shifted: dict[tuple[int, int], np.ndarray] = {}
        self._thrust_per_kg: dict[int, np.ndarray] = {}
        self._odo: dict[int, dict[str, np.ndarray]] = {}
        self._static: dict[str, np.ndarray] | None = None
        self.evaluations = 0

    # -- basis ---------------------------------------------------------------------------------
    def _lp(self, channel: str, x: np.ndarray) -> np.ndarray:
        """Low-pass along time (axis -2 for stacked bases) and decimate to the analysis grid."""
        p = self.prep
        a = np.moveaxis(x, -2, 0) if x.ndim > 2 else x
        shp = a.shape
        y = lowpass(a.reshape(shp[0], -1), p.sos[channel])[:: p.step].reshape((-1,) + shp[1:])
        return np.moveaxis(y, 0, -2) if x.ndim > 2 else y

    def static_basis(self) -> dict[str, np.ndarray]:
        """Rotor- and delay-independent regressors (gyroscopic, lever arm)."""
        if self._static is None:
            p = self.prep
            st: dict[str, np.ndarray] = {}
            w = p.rate_w
            if "rotational" in p.measured:
                st["GYRO"] = self._lp("rotational", gyroscopic_basis_b(w))
            if "specific_force" in p.measured:
                al = savgol_derivative(p.t_w, w, 4.5 / p.work_hz, 2)
                st["IMU"] = self._lp("specific_force", lever_arm_basis_b(al, w))
            if "translational" in p.measured:
                q, v = p.odometry_at(p.t_w)
                v_b = rot.rotate_inverse(q, v)
                for key, fn in (("LIN_W", linear_drag_basis_b), ("QUAD_W", quadratic_drag_basis_b)):
                    b = fn(v_b)
                    st[key] = self._lp("translational", np.stack([rot.rotate(q, b[j]) for j in range(3)]))
                st["Q_O"] = q
            self._static = st
        return self._static

    def odometry_basis(self, delay_s: float) -> dict[str, np.ndarray]:
        """Accelerometer-channel regressors that need odometry states, taken at t + delay (lattice-interpolated)."""
        nodes = _lattice(delay_s)
        if len(nodes) == 1:
            return self._odometry_node(nodes[0][0])
        out: dict[str, np.ndarray] | None = None
        for node, wt in nodes:
            b = self._odometry_node(node)
            if out is None:
                out = {k: wt * v for k, v in b.items()}
            else:
                for k, v in b.items():
                    out[k] = out[k] + wt * v
        return out or {}

    def _odometry_node(self, delay_s: float) -> dict[str, np.ndarray]:
        key = round(delay_s / LATTICE_S)
        if key not in self._odo:
            p = self.prep
            out: dict[str, np.ndarray] = {}
            if "specific_force" in p.measured and p.odometry is not None:
                q, v = p.odometry_at(p.t_w + delay_s)
                v_b = rot.rotate_inverse(q, v)
                out["LIN_B"] = self._lp("specific_force", linear_drag_basis_b(v_b))
                out["QUAD_B"] = self._lp("specific_force", quadratic_drag_basis_b(v_b))
                out["BIAS_B"] = self._lp("specific_force", force_bias_basis_b(q))
            if len(self._odo) > 256:
                self._odo.clear()
            self._odo[key] = out
        return self._odo[key]

    def rotor_basis(self, tau_s: float, delay_s: float) -> dict[str, np.ndarray]:
        """Thrust, rotor torque and rotor-momentum regressors for rotor lag tau and odometry delay.

        Computed exactly on a lattice of tau and delay (step :data:`LATTICE_S`) and
        interpolated linearly between lattice points (the regressors are smooth in both), so
        a fit that moves tau costs two evaluations per lattice cell at most.
        """
        lt, ld = _lattice(tau_s), _lattice(delay_s)
        if len(lt) == 1 and len(ld) == 1:
            return self._rotor_node(lt[0][0], ld[0][0])
        out: dict[str, np.ndarray] = {}
        for t_node, wt in lt:
            for d_node, wd in ld:
                for k, v in self._rotor_node(t_node, d_node).items():
                    out[k] = out[k] + wt * wd * v if k in out else wt * wd * v
        return out

    def _rotor_node(self, tau_s: float, delay_s: float) -> dict[str, np.ndarray]:
        key = round(tau_s / LATTICE_S)
        if key not in self._rotor:
            p = self.prep
            out: dict[str, np.ndarray] = {}
            f_w, w_r = self.rotor_means(tau_s, 0.0)
            thrust = f_w.sum(axis=1) / self.mass
            self._thrust_per_kg[key] = thrust
            if "specific_force" in p.measured:
                out["THR_B"] = self._lp("specific_force", thrust[:, None])[:, 0]
            if "rotational" in p.measured:
                out["TAU"] = self._lp("rotational", f_w @ self.mixer_tau)
                w_r_dot = savgol_derivative(p.t_w, w_r, 4.5 / p.work_hz, 2)
                out["ROT"] = self._lp("rotational", rotor_momentum_basis_b(p.rate_w, w_r, w_r_dot))
            if "translational" in p.measured:
                out["THR_W"] = self._thrust_w(thrust)
            if len(self._rotor) > 256:
                self._rotor.clear()
                self._thrust_per_kg = {key: thrust}
            self._rotor[key] = out
        node = self._rotor[key]
        if delay_s == 0.0 or "translational" not in self.prep.measured:
            return node
        dkey = (key, round(delay_s / LATTICE_S))
        if dkey not in self._shifted:
            if len(self._shifted) > 256:
                self._shifted.clear()
            # The bin-mean thrust at t - delay, interpolated on the work grid (it is smooth there:
            # a 5 ms grid interpolates 10 Hz content to 0.3 %).
            thrust = self._thrust_per_kg[key]
            self._shifted[dkey] = self._thrust_w(at_delay(self.prep.t_w, thrust, delay_s))
        return {**node, "THR_W": self._shifted[dkey]}

    def _thrust_w(self, thrust_per_kg: np.ndarray) -> np.ndarray:
        q = self.static_basis()["Q_O"]
        return self._lp("translational", rot.rotate(q, thrust_per_kg[:, None] * E3))

    def rotor_means(self, tau_s: float, delay_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Work-grid bin means of the rotor forces (Nw, n) and W_r (Nw,), rotors at t - delay."""
        p = self.prep
        t = p.motors_t + delay_s
        if p.commanded:
            return lagged_bin_means(t, p.motors_rpm, tau_s, p.vehicle, p.t_w)
        r = np.asarray(p.motors_rpm, dtype=float)
        return block_mean(t, p.vehicle.rotor_force_n(r), p.t_w), block_mean(t, net_rotor_spin_rad_s(p.vehicle, r), p.t_w)

    # -- prediction ----------------------------------------------------------------------------
    def predict(self, effects: Mapping[str, Mapping[str, Any]], tau0_s: float) -> dict[str, np.ndarray]:
        """Predicted channel signals (Na, 3) on the analysis grid for the given effects.

        Parameters
        ----------
        effects : {effect: params}, the complete model (base effects included)
        tau0_s : the vehicle's time_constant (used when effects has no motor_lag)
        """
        self.evaluations += 1
        e = effects
        tau = float(e["motor_lag"]["tau"]) if "motor_lag" in e else tau0_s
        delay = float(e["time_offset"]["delay"]) if "time_offset" in e else 0.0
        s = float(e["thrust_scale"]["scale"]) if "thrust_scale" in e else 1.0
        rb = self.rotor_basis(tau, delay)
        st = self.static_basis()
        out: dict[str, np.ndarray] = {}
        p = self.prep

        def vec(name: str, key: str) -> np.ndarray | None:
            return np.asarray(e[name][key], dtype=float) if name in e else None

        d, c, fb = vec("linear_drag", "d"), vec("quadratic_drag", "c"), vec("force_bias", "accel")
        if "translational" in p.measured:
            a = s * rb["THR_W"] + GRAVITY_W_M_S2
            if d is not None:
                a = a + np.tensordot(d, st["LIN_W"], axes=1)
            if c is not None:
                a = a + np.tensordot(c, st["QUAD_W"], axes=1)
            if fb is not None:
                a = a + fb
            out["translational"] = a
        if "specific_force" in p.measured:
            f = np.zeros((rb["THR_B"].size, 3))
            f[:, 2] = s * rb["THR_B"]
            if d is not None or c is not None or fb is not None:
                ob = self.odometry_basis(delay)
                if ob:
                    if d is not None:
                        f = f + np.tensordot(d, ob["LIN_B"], axes=1)
                    if c is not None:
                        f = f + np.tensordot(c, ob["QUAD_B"], axes=1)
                    if fb is not None:
                        f = f + np.tensordot(fb, ob["BIAS_B"], axes=1)
            r = vec("imu_offset", "position")
            if r is not None:
                f = f + np.tensordot(r, st["IMU"], axes=1)
            out["specific_force"] = f
        if "rotational" in p.measured:
            inertia = self.inertia if "inertia_error" not in e else scaled_inertia(self.inertia, e["inertia_error"]["scale"])
            m = s * rb["TAU"] - np.tensordot(inertia, st["GYRO"], axes=2)
            tb = vec("torque_bias", "torque")
            if tb is not None:
                m = m + tb
            if "rotor_inertia" in e:
                m = m + float(e["rotor_inertia"]["inertia"]) * rb["ROT"]
            out["rotational"] = np.linalg.solve(inertia, m.T).T
        return out
