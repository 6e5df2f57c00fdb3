"""Signal processing on flight data, scipy-style: functions, arrays in and out, explicit ``fs_hz``.

spectrum, harmonics, harmonic_scores, rpm_scale, spectrogram: STFT spectrograms, rotor-harmonic
lines (alias-aware) and their scores, the RPM-scale check, and the ``qlog spectrogram`` entry points.
notch*, fasttrig, smoothing: notch design, replay, evaluation and the firmware forms.
"""
