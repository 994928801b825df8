"""The studio front-end in viser: record, inspect, scrub s*/S, execute, replay.

`launch_viewer(service)` starts a viser server over a `server.service.StudioService`
and builds the 3D scene (`scene`) and the GUI panels (`panels`).
"""
from app.studio.viewer import StudioViewer, launch_viewer

__all__ = ["StudioViewer", "launch_viewer"]
