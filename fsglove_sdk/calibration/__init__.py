"""DiffHCal: pose, shape and dorsal calibration of the glove (DESIGN §6)."""
