"""qlog.vibration."""
