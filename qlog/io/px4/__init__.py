"""qlog.io.px4."""
