"""Teleoperation: drive a `RobotEnvironment` from operator TCP targets (a browser gizmo,
REST clients, a live tracked hand), optionally refined online by DemoDiffusion, and
record every session as an episode.

- `controller`: clutch, dead-man stop, start check + ramp, IK, assist -> one action a tick;
- `loop`: the 15 Hz pacing around a controller and a robot;
- `pose`: checking target poses that arrive from outside;
- `hand`: the live hand pipeline (views -> triangulation -> causal filter -> retarget);
- `recorder`: a session as an episode (MCAP log + the robot dataset format).
"""
