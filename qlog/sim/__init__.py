"""The closed-loop simulator: sample logs and test data with known truth.

::

    from qlog.sim import simulate, SCENARIOS, default_vehicle
    res = simulate("figure8", effects={"linear_drag": {"d": [0.4, 0.4, 0.1]}}, seed=0)
    res.flight      # streams imu, motors (commanded RPM), odometry, reference, motors_true
    res.vehicle     # the nominal vehicle
    res.truth       # JSON-able: injected effects, noise, vibration, true vehicle
    res.save("out/fig8", format="sdlog")

Physics (thesis Chapter 2): rigid body (2.6) with rotor forces (2.7) through the
mixer (2.9); controller (2.62), (2.64), (2.78) + yaw, (2.70)-(2.72). Effects from
:data:`qlog.effects.EFFECTS` act on the truth only; see :mod:`qlog.sim.dynamics`.
``motor_lag`` replaces the vehicle's time_constant (true lag = tau); ``rotor_inertia``
needs a non-zero true lag. The ``motors`` stream holds the commanded RPM at every IMU
sample (the command in force at that instant), ``motors_true`` the true rotor speeds.
"""

from __future__ import annotations

from qlog.sim.control import Controller, Gains
from qlog.sim.result import SimResult, SimStates, default_vehicle
from qlog.sim.scenario import simulate
from qlog.sim.trajectories import SCENARIOS, ReferenceSample, Trajectory

__all__ = ["SCENARIOS", "Controller", "Gains", "ReferenceSample", "SimResult", "SimStates", "Trajectory",
           "default_vehicle", "simulate"]
