"""Rigid-body multirotor dynamics evaluated on measured inputs (thesis Chapter 2).

nominal   rotor forces (2.7), mixer (2.9), predicted acceleration, specific force and
          angular acceleration of the nominal vehicle; the rotor lag of the vehicle file
targets   (owned by the fit workflow) learning targets built from the same model
"""

from qlog.dynamics.nominal import (
           lag_rotor_rpm,
           nominal_accel_w,
           nominal_ang_accel_b,
           nominal_specific_force_b,
           rotor_forces_n,
           thrust_torque,
)

__all__ = ["lag_rotor_rpm", "nominal_accel_w", "nominal_ang_accel_b", "nominal_specific_force_b",
           "rotor_forces_n", "thrust_torque"]
