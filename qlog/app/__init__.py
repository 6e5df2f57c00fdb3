"""qlog.app."""
