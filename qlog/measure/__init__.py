"""Analysis channels of a flight: the one place measured signals are filtered, gridded and notched.

``qlog fit`` (:mod:`qlog.dynamics.targets`) and ``qlog gap`` (:mod:`qlog.gap.residuals`) build their
measured channels from these functions, so one flight gives one acceleration whichever command reads it.

filters   Butterworth low-pass (zero-phase or causal), anti-aliased resampling onto a grid,
          zero-order hold, exact bin averages (block_mean)
notch     rotor-harmonic notch cascade on IMU axes, aliased lines notched at their folded frequency
rotors    rotor speeds: measured ones as they are, commands through the first-order rotor lag
"""

from __future__ import annotations

from qlog.measure.filters import block_mean, butter_lowpass, filtfilt_sos, hold_last, lowpass, to_grid
from qlog.measure.notch import notch_rotor_harmonics, rotor_line_centres
from qlog.measure.rotors import lag_rotor_rpm, rotor_speeds_rpm

__all__ = ["block_mean", "butter_lowpass", "filtfilt_sos", "hold_last", "lag_rotor_rpm", "lowpass",
           "notch_rotor_harmonics", "rotor_line_centres", "rotor_speeds_rpm", "to_grid"]
