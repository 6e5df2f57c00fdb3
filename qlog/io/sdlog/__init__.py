"""qlog.io.sdlog."""
