"""Capture: camera rigs, ChArUco calibration, triangulation, video and live recording."""
