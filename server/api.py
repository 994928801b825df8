"""The REST API: thin FastAPI routes under /api over one `StudioService`.

`create_app(service, token=..., cors_origins=...)` builds the app:
- routes as listed in issue 7 (OpenAPI at /openapi.json, Swagger UI at /docs);
- every error is a JSON body `{"error": "<type>", "detail": "<what was wrong>"}`:
  service errors with their status (404, 409, 413), core validation errors and
  request validation 422, unknown routes 404, anything unexpected 500;
- uploads are limited while they are read (413 as soon as the body passes the limit);
- with a token, every route (the landing page, static files and the docs included)
  needs `Authorization: Bearer <token>` or `?token=<token>` (401 otherwise);
- CORS is closed unless origins are given;
- GET / serves static/index.html when it exists; static/ is mounted at /static.
Routes are plain functions: FastAPI runs them in its thread pool, so the service's
blocking calls never stall the event loop.
"""
from __future__ import annotations

import hmac
import json
from pathlib import Path
from typing import Annotated, Sequence

from fastapi import FastAPI, File, Form, Path as PathParam, Query, Request, UploadFile
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import FileResponse, JSONResponse, Response
from fastapi.staticfiles import StaticFiles
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from demodiffusion_core.errors import DemoDiffusionError, ValidationError
from server.errors import PayloadTooLargeError, ServiceError
from server.schemas import (
    DEFAULT_NOISE_LEVEL,
    ID_PATTERN,
    CreatedId,
    DemoEditsPatch,
    DemoInfo,
    ErrorBody,
    Health,
    JobInfo,
    MethodName,
    PolicyInfo,
    Preview,
    RigInfo,
    RecordDemoRequest,
    RolloutCreated,
    RolloutInfo,
    RolloutRequest,
    SimulatedDemoRequest,
    TaskInfo,
)
from server.schemas import RobotReleaseRequest, RobotStatus, RobotStopRequest, RobotStopResult
from server.service import StudioService
from server.scenes_api import add_scene_routes
from server.teleop_api import add_teleop_routes

STATIC_DIR = Path(__file__).resolve().parents[1] / "static"
#: Multipart framing and form fields allowed on top of the file size limit.
FORM_OVERHEAD_BYTES = 64 * 1024
_ERRORS = {code: {"model": ErrorBody} for code in (401, 404, 409, 413, 422)}

Id = Annotated[str, PathParam(pattern=ID_PATTERN, description="e.g. demo-0123456789ab")]


def _body(error: str, detail: str, status: int, headers: dict | None = None) -> JSONResponse:
    return JSONResponse({"error": error, "detail": detail}, status_code=status, headers=headers)


def _snake(name: str) -> str:
    return "".join(f"_{c.lower()}" if c.isupper() and i else c.lower() for i, c in enumerate(name))


# ---------------------------------------------------------------------- ASGI middleware


class TokenMiddleware:
    """Reject requests without the token (constant-time comparison)."""

    def __init__(self, app: ASGIApp, token: str) -> None:
        self.app, self.token = app, token

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        request = Request(scope)
        given = request.query_params.get("token", "")
        auth = request.headers.get("authorization", "")
        if auth.lower().startswith("bearer "):
            given = auth[7:].strip()
        if not hmac.compare_digest(given.encode(), self.token.encode()):
            response = _body("unauthorized", "missing or wrong API token; send 'Authorization: Bearer <token>' "
                             "or '?token=<token>'", 401, {"WWW-Authenticate": "Bearer"})
            return await response(scope, receive, send)
        await self.app(scope, receive, send)


class _BodyTooLarge(StarletteHTTPException):
    pass


class BodyLimitMiddleware:
    """413 for a request body over `max_bytes`: at once from Content-Length, else as
    soon as the streamed body passes the limit (nothing more is read)."""

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app, self.max_bytes = app, max_bytes

    def _detail(self, size: str) -> str:
        return f"request body {size} exceeds the upload limit of {self.max_bytes} bytes"

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        length = dict(scope["headers"]).get(b"content-length")
        if length is not None and length.isdigit() and int(length) > self.max_bytes:
            return await _body("payload_too_large", self._detail(f"of {int(length)} bytes"), 413)(scope, receive, send)
        received = 0
        started = False

        async def limited() -> Message:
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.max_bytes:
                    raise _BodyTooLarge(413, self._detail(f"of more than {received} bytes"))
            return message

        async def tracking_send(message: Message) -> None:
            nonlocal started
            started = started or message["type"] == "http.response.start"
            await send(message)

        try:
            await self.app(scope, limited, tracking_send)
        except _BodyTooLarge as exc:
            if not started:
                await _body("payload_too_large", str(exc.detail), 413)(scope, receive, send)


# ---------------------------------------------------------------------- app


def create_app(service: StudioService, *, token: str | None, cors_origins: Sequence[str] = ()) -> FastAPI:
    """The FastAPI app over `service` (which the caller starts and closes)."""
    from demodiffusion_core.version import code_version

    app = FastAPI(title="DemoDiffusion Studio", version=code_version(), docs_url=None, redoc_url=None,
                  description="One-shot robot imitation of a human demonstration: demos, preview refinement, "
                  "simulated rollouts with MCAP logs. Errors are JSON {error, detail}.")
    _install_error_handlers(app)
    _add_routes(app, service)
    add_teleop_routes(app, service, _ERRORS)
    add_scene_routes(app, service, _ERRORS)
    app.add_middleware(BodyLimitMiddleware, max_bytes=service.config.max_upload_bytes + FORM_OVERHEAD_BYTES)
    if token:
        app.add_middleware(TokenMiddleware, token=token)
    if cors_origins:
        from fastapi.middleware.cors import CORSMiddleware

        app.add_middleware(CORSMiddleware, allow_origins=list(cors_origins), allow_methods=["*"],
                           allow_headers=["Authorization", "Content-Type"])
    app.mount("/static", StaticFiles(directory=STATIC_DIR, check_dir=False), name="static")
    return app


def _install_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(ServiceError)
    async def service_error(_: Request, exc: ServiceError) -> JSONResponse:
        return _body(_snake(type(exc).__name__).removesuffix("_error"), str(exc), exc.status)

    @app.exception_handler(DemoDiffusionError)
    async def core_error(_: Request, exc: DemoDiffusionError) -> JSONResponse:
        return _body(_snake(type(exc).__name__).removesuffix("_error"), str(exc), 422)

    @app.exception_handler(RequestValidationError)
    async def request_error(_: Request, exc: RequestValidationError) -> JSONResponse:
        parts = [_validation_text(e) for e in exc.errors()]
        return _body("validation", "; ".join(dict.fromkeys(parts)) or "invalid request", 422)

    @app.exception_handler(StarletteHTTPException)
    async def http_error(_: Request, exc: StarletteHTTPException) -> JSONResponse:
        names = {404: "not_found", 405: "method_not_allowed", 413: "payload_too_large"}
        detail = "no such route" if exc.status_code == 404 and exc.detail == "Not Found" else str(exc.detail)
        return _body(names.get(exc.status_code, "http"), detail, exc.status_code, getattr(exc, "headers", None))

    @app.exception_handler(Exception)
    async def internal_error(_: Request, exc: Exception) -> JSONResponse:
        return _body("internal", f"{type(exc).__name__}: {exc}", 500)


#: Where a request value came from, as pydantic names it (left out of the message).
_LOCATIONS = ("body", "query", "path", "form", "header")


def _validation_text(e: dict) -> str:
    """One request validation error as a person reads it: the field, what was wrong,
    what was expected."""
    loc = ".".join(str(x) for x in e.get("loc", ()) if x not in _LOCATIONS and not isinstance(x, int)) or "request"
    kind = e.get("type", "")
    if kind == "json_invalid":
        reason = (e.get("ctx") or {}).get("error", "")
        return (f"the request body is not valid JSON{f' ({reason})' if reason else ''}; expected a JSON object "
                "with Content-Type: application/json")
    if kind == "finite_number":
        return f"{loc}: {e.get('input')!r} is not a finite number; expected a number"
    if kind == "missing":
        return f"{loc}: missing; this field is required"
    got = e.get("input")
    seen = f" (got {got!r})" if isinstance(got, (int, float, str)) and len(repr(got)) <= 40 else ""
    return f"{loc}: {e.get('msg', 'invalid')}{seen}"


def _read_upload(service: StudioService, upload: UploadFile, what: str) -> bytes:
    """Read an upload, refusing it (413) as soon as it passes the limit."""
    limit = service.config.max_upload_bytes
    data = upload.file.read(limit + 1)
    if len(data) > limit:
        raise PayloadTooLargeError(f"{what} {upload.filename!r}: more than {limit} bytes, expected at most {limit}")
    return data


def _json_value(text: str, what: str) -> object:
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValidationError(f"{what}: not JSON ({exc})") from exc


def _json_object(text: str, what: str) -> dict:
    value = _json_value(text, what)
    if not isinstance(value, dict):
        raise ValidationError(f"{what}: a JSON {type(value).__name__}, expected an object")
    return value


def _calibration_views(service: StudioService, uploads: list[UploadFile]) -> dict[str, list[bytes]]:
    """CAMERA__VIEW.ext uploads -> camera -> images in view order (b"" where a camera lacks a view)."""
    by_camera: dict[str, dict[str, bytes]] = {}
    for upload in uploads:
        stem = Path(upload.filename or "").stem
        camera, sep, view = stem.partition("__")
        if not sep or not camera or not view:
            raise ValidationError(f"image {upload.filename!r}: expected a name CAMERA__VIEW.png")
        by_camera.setdefault(camera, {})[view] = _read_upload(service, upload, "image")
    views = sorted({v for images in by_camera.values() for v in images})
    return {cam: [images.get(v, b"") for v in views] for cam, images in by_camera.items()}


def _add_routes(app: FastAPI, s: StudioService) -> None:  # noqa: C901 - one short function per route
    @app.get("/", include_in_schema=False)
    def landing() -> Response:
        index = STATIC_DIR / "index.html"
        if index.is_file():
            return FileResponse(index, media_type="text/html")
        return JSONResponse({"name": "DemoDiffusion Studio", "api": "/api", "docs": "/docs"})

    @app.get("/docs", include_in_schema=False)
    def docs(token: str | None = None) -> Response:
        url = "/openapi.json" + (f"?token={token}" if token else "")
        return get_swagger_ui_html(openapi_url=url, title="DemoDiffusion Studio API")

    @app.get("/api/health", response_model=Health)
    def health() -> Health:
        return s.health()

    @app.get("/api/tasks", response_model=list[TaskInfo])
    def tasks() -> list[TaskInfo]:
        return s.tasks()

    @app.get("/api/policies", response_model=list[PolicyInfo])
    def policies() -> list[PolicyInfo]:
        return s.policies()

    # -------------------------------------------------------------- demos

    @app.post("/api/demos", response_model=CreatedId, status_code=201, responses=_ERRORS)
    def import_demo(file: Annotated[UploadFile, File(description="release (T, 21, 3) .npy or our .npz")],
                    task: Annotated[str, Form(max_length=100)],
                    prompt: Annotated[str | None, Form(max_length=500)] = None,
                    name: Annotated[str | None, Form(max_length=200)] = None,
                    force: Annotated[bool, Form(description="store a demo that is only suspicious (e.g. out of the robot's "
                                                      "reach for most frames), with its warnings")] = False) -> CreatedId:
        data = _read_upload(s, file, "keypoints")
        return CreatedId(id=s.import_demo(data, file.filename or "upload", task, prompt, name, force=force).id)

    @app.post("/api/demos/from-videos", response_model=JobInfo, status_code=202, responses=_ERRORS)
    def import_from_videos(videos: Annotated[list[UploadFile], File(description="one video per camera, named as in the rig")],
                           rig_id: Annotated[str, Form(pattern=ID_PATTERN)],
                           task: Annotated[str, Form(max_length=100)],
                           prompt: Annotated[str | None, Form(max_length=500)] = None,
                           force: Annotated[bool, Form(description="store a demo that is only suspicious (e.g. out of the robot's "
                                                                  "reach for most frames), with its warnings")] = False) -> JobInfo:
        data = {Path(v.filename or f"camera{i}").stem: _read_upload(s, v, "video") for i, v in enumerate(videos)}
        return s.import_demo_from_videos(data, rig_id, task, prompt, force=force)

    @app.post("/api/demos/record", response_model=JobInfo, status_code=202, responses=_ERRORS)
    def record_demo(body: RecordDemoRequest) -> JobInfo:
        """Record the rig's connected cameras, then process the recording into a demo."""
        return s.record_demo_from_cameras(body.rig_id, body.seconds, body.task, body.prompt, force=body.force)

    @app.post("/api/demos/simulated", response_model=JobInfo, status_code=202, responses=_ERRORS)
    def simulated_demo(body: SimulatedDemoRequest) -> JobInfo:
        return s.create_simulated_demo(body.task, body.seed)

    @app.get("/api/demos", response_model=list[DemoInfo])
    def list_demos() -> list[DemoInfo]:
        return s.list_demos()

    @app.get("/api/demos/{demo_id}", response_model=DemoInfo, responses=_ERRORS)
    def get_demo(demo_id: Id) -> DemoInfo:
        return s.get_demo(demo_id)

    @app.patch("/api/demos/{demo_id}", response_model=DemoInfo, responses=_ERRORS)
    def edit_demo(demo_id: Id, edits: DemoEditsPatch) -> DemoInfo:
        return s.edit_demo(demo_id, edits)

    @app.delete("/api/demos/{demo_id}", status_code=204, responses=_ERRORS)
    def delete_demo(demo_id: Id) -> Response:
        s.delete_demo(demo_id)
        return Response(status_code=204)

    @app.get("/api/demos/{demo_id}/preview", response_model=Preview, responses=_ERRORS)
    def preview(demo_id: Id,
                noise_level: Annotated[float, Query(ge=0.0, le=1.0, allow_inf_nan=False,
                                                    description="k = s*/S in [0, 1]")] = DEFAULT_NOISE_LEVEL,
                method: MethodName = "demodiffusion",
                seed: Annotated[int, Query(ge=0, le=2**31 - 1)] = 0) -> Preview:
        return s.preview(demo_id, method, noise_level, seed)

    # -------------------------------------------------------------- rollouts and jobs

    @app.post("/api/rollouts", response_model=RolloutCreated, status_code=202, responses=_ERRORS)
    def start_rollout(body: RolloutRequest) -> RolloutCreated:
        job, rollout_id = s.start_rollout(body)
        return RolloutCreated(job_id=job.id, rollout_id=rollout_id)

    @app.get("/api/rollouts", response_model=list[RolloutInfo])
    def list_rollouts() -> list[RolloutInfo]:
        return s.list_rollouts()

    @app.get("/api/rollouts/{rollout_id}", response_model=RolloutInfo, responses=_ERRORS)
    def get_rollout(rollout_id: Id) -> RolloutInfo:
        return s.get_rollout(rollout_id)

    @app.get("/api/rollouts/{rollout_id}/mcap", response_class=FileResponse, responses=_ERRORS)
    def rollout_mcap(rollout_id: Id) -> FileResponse:
        return FileResponse(s.rollout_mcap_path(rollout_id), media_type="application/octet-stream",
                            filename=f"{rollout_id}.mcap")

    @app.get("/api/robots", response_model=list[RobotStatus])
    def list_robots() -> list[RobotStatus]:
        return [RobotStatus(**r) for r in s.robots.status()]

    @app.post("/api/robot/stop", response_model=RobotStopResult, responses=_ERRORS)
    def robot_stop(body: RobotStopRequest | None = None) -> RobotStopResult:
        """E-stop: every robot stops at once and refuses new sessions until released."""
        return RobotStopResult(**s.robots.estop((body or RobotStopRequest()).reason))

    @app.post("/api/robot/release", response_model=list[RobotStatus], responses=_ERRORS)
    def robot_release(body: RobotReleaseRequest) -> list[RobotStatus]:
        """Release one robot's e-stop latch (an explicit act, as on the hardware button)."""
        s.robots.release_estop(body.robot)
        return [RobotStatus(**r) for r in s.robots.status()]

    @app.post("/api/robot/recover", response_model=list[RobotStatus], responses=_ERRORS)
    def robot_recover(body: RobotReleaseRequest) -> list[RobotStatus]:
        """Explicit error recovery of a connected real robot (409 when it refuses or is not connected)."""
        s.robots.recover(body.robot)
        return [RobotStatus(**r) for r in s.robots.status()]

    @app.get("/api/jobs", response_model=list[JobInfo])
    def list_jobs() -> list[JobInfo]:
        return s.list_jobs()

    @app.get("/api/jobs/{job_id}", response_model=JobInfo, responses=_ERRORS)
    def get_job(job_id: Id) -> JobInfo:
        return s.get_job(job_id)

    @app.delete("/api/jobs/{job_id}", response_model=JobInfo, responses=_ERRORS)
    def cancel_job(job_id: Id) -> JobInfo:
        return s.cancel_job(job_id)

    # -------------------------------------------------------------- rigs

    @app.post("/api/rigs", response_model=RigInfo, status_code=201, responses=_ERRORS)
    def add_rig(file: Annotated[UploadFile, File(description="rig JSON (capture.rig format)")],
                name: Annotated[str | None, Form(max_length=200)] = None) -> RigInfo:
        return s.add_rig(_read_upload(s, file, "rig"), name)

    @app.post("/api/rigs/calibrate", response_model=JobInfo, status_code=202, responses=_ERRORS)
    def calibrate_rig(images: Annotated[list[UploadFile], File(description="board images named CAMERA__VIEW.png "
                                                                 "(view VIEW of camera CAMERA; the same VIEW names across "
                                                                 "cameras are the same instant)")],
                      board: Annotated[str, Form(max_length=2000, description="JSON: CharucoBoardSpec fields")],
                      name: Annotated[str | None, Form(max_length=200)] = None,
                      T_world_board: Annotated[str | None, Form(max_length=2000, description=(
                          "JSON 4x4: the board's pose in the robot base frame in the first view, metres"))] = None,
                      ) -> JobInfo:
        pose = None if T_world_board is None else _json_value(T_world_board, "T_world_board")
        return s.calibrate_rig(_calibration_views(s, images), _json_object(board, "board"), name, T_world_board=pose)

    @app.get("/api/rigs", response_model=list[RigInfo])
    def list_rigs() -> list[RigInfo]:
        return s.list_rigs()

    @app.get("/api/rigs/{rig_id}", response_model=RigInfo, responses=_ERRORS)
    def get_rig(rig_id: Id) -> RigInfo:
        return s.get_rig(rig_id)
