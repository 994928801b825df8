"""The REST routes of teleoperation and its episodes (added to the app by `server.api`).

    POST   /api/teleop                    {mode, robot, task, prompt?, rig_id?, noise_level?} -> {session_id}
    GET    /api/teleop                    every session this process ran (newest last)
    GET    /api/teleop/{id}               {state, message, tcp_pose, q, gripper_opening, target, ...}
    POST   /api/teleop/{id}/target        {tcp_pose (4x4), gripper}: a stream of them is the held clutch
    POST   /api/teleop/{id}/clutch        {held}: the clutch (hand mode; releasing also stops a gizmo at once)
    POST   /api/teleop/{id}/stop          end the session (its episode is written)
    GET    /api/episodes                  the recorded episodes
    GET    /api/episodes/{id}             one
    PATCH  /api/episodes/{id}             {label, trim}
    DELETE /api/episodes/{id}
    GET    /api/episodes/{id}/mcap        the log (opens in Foxglove)

The e-stop is `POST /api/robot/stop` (`server.robots`). Errors are the API's JSON
`{error, detail}`: 404 unknown session or episode, 409 a robot already held or a
session that has ended, 422 bad poses (NaN, non-orthonormal) and bad values.
"""
from __future__ import annotations

from typing import Annotated, Any

from fastapi import FastAPI, Path as PathParam
from fastapi.responses import FileResponse, Response

from server.episodes import EpisodeInfo, EpisodePatch
from server.schemas import ID_PATTERN
from server.teleop import TeleopClutch, TeleopCreated, TeleopInfo, TeleopRequest, TeleopTarget

SessionId = Annotated[str, PathParam(pattern=ID_PATTERN, description="e.g. tele-0123456789ab")]
EpisodeId = Annotated[str, PathParam(pattern=ID_PATTERN, description="e.g. epi-0123456789ab")]


def add_teleop_routes(app: FastAPI, s: Any, responses: dict) -> None:  # noqa: ANN401 - the StudioService
    """Register the routes above on `app`, over the service `s`."""

    @app.post("/api/teleop", response_model=TeleopCreated, status_code=201, responses=responses)
    def start_teleop(body: TeleopRequest) -> TeleopCreated:
        """Start a teleop session: takes the robot (409 when another session holds it)."""
        return s.teleop.start(body)

    @app.get("/api/teleop", response_model=list[TeleopInfo])
    def list_teleop() -> list[TeleopInfo]:
        return s.teleop.list()

    @app.get("/api/teleop/{session_id}", response_model=TeleopInfo, responses=responses)
    def get_teleop(session_id: SessionId) -> TeleopInfo:
        return s.teleop.get(session_id)

    @app.post("/api/teleop/{session_id}/target", response_model=TeleopInfo, responses=responses)
    def teleop_target(session_id: SessionId, body: TeleopTarget) -> TeleopInfo:
        """One TCP target; keep sending (>= 2 per second) to keep the clutch held."""
        return s.teleop.target(session_id, body)

    @app.post("/api/teleop/{session_id}/clutch", response_model=TeleopInfo, responses=responses)
    def teleop_clutch(session_id: SessionId, body: TeleopClutch) -> TeleopInfo:
        return s.teleop.clutch(session_id, body.held)

    @app.post("/api/teleop/{session_id}/stop", response_model=TeleopInfo, responses=responses)
    def stop_teleop(session_id: SessionId) -> TeleopInfo:
        return s.teleop.stop(session_id)

    @app.get("/api/episodes", response_model=list[EpisodeInfo])
    def list_episodes() -> list[EpisodeInfo]:
        return s.episodes.list()

    @app.get("/api/episodes/{episode_id}", response_model=EpisodeInfo, responses=responses)
    def get_episode(episode_id: EpisodeId) -> EpisodeInfo:
        return s.episodes.get(episode_id)

    @app.patch("/api/episodes/{episode_id}", response_model=EpisodeInfo, responses=responses)
    def patch_episode(episode_id: EpisodeId, body: EpisodePatch) -> EpisodeInfo:
        """Label (success / failure) and trim (steps dropped at each end) an episode."""
        return s.episodes.patch(episode_id, body)

    @app.delete("/api/episodes/{episode_id}", status_code=204, responses=responses)
    def delete_episode(episode_id: EpisodeId) -> Response:
        s.episodes.delete(episode_id)
        return Response(status_code=204)

    @app.get("/api/episodes/{episode_id}/mcap", response_class=FileResponse, responses=responses)
    def episode_mcap(episode_id: EpisodeId) -> FileResponse:
        return FileResponse(s.episodes.mcap_path(episode_id), media_type="application/octet-stream",
                            filename=f"{episode_id}.mcap")
