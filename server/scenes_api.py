"""The REST route of a demo's scene fit (added to the app by `server.api`).

    POST /api/demos/{id}/fit-scene   -> SceneSuggestion {placement, rms_mm, frames_used, ...}

The suggestion is not stored: `PATCH /api/demos/{id}` with `{"scene": placement}`
stores it as the demo's scene edit (`{"scene": {}}` goes back to the demo's own
layout). Errors: 404 unknown demo; 422 `no_scene_fit` for a task without a fit (only
close_laptop has one) or a hand path with no arc, naming which.
"""
from __future__ import annotations

from typing import Annotated, Any

from fastapi import FastAPI
from fastapi import Path as PathParam

from server.scenes import SceneSuggestion
from server.schemas import ID_PATTERN

DemoId = Annotated[str, PathParam(pattern=ID_PATTERN, description="e.g. demo-0123456789ab")]


def add_scene_routes(app: FastAPI, s: Any, responses: dict) -> None:
    """Register the route above on `app`, over the service `s`."""

    @app.post("/api/demos/{demo_id}/fit-scene", response_model=SceneSuggestion, responses=responses)
    def fit_scene(demo_id: DemoId) -> SceneSuggestion:
        """Suggest where the demo's task objects stood, fitted to the hand's path, with the
        fit's RMS error and the frames it used (close_laptop: the finger pads' closing arc
        about the lid's hinge). Store it with PATCH /api/demos/{id} {"scene": placement}."""
        return s.fit_scene(demo_id)
