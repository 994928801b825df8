"""The studio's GUI panels, one module each: Demo, Timeline, Refine, Execute,
Rollouts, Calibration; `common` holds what they share (the context, the guard that
turns callback errors into notifications)."""
