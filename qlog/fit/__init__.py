"""qlog.fit."""
