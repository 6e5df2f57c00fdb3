"""qlog.io.dataflash."""
