"""qlog.io.blackbox."""
