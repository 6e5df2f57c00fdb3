"""qlog.sync."""
