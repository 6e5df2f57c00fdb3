"""qlog.io.ros."""
