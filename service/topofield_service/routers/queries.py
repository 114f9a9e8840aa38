"""``/v1/scenes/{id}/regions|objects|localize``: position inference and localization (the
``.npy`` region query at ``.../regions/npy``, a multipart image at ``.../localize/image``).

The two region routes are a robot's hot path (a query per pose, ~0.3 ms of work for one
point): :func:`install_region_fast_routes` puts a plain Starlette route in front of each
(:class:`RegionFastRoute`), which answers a request for a loaded scene with the same code
without FastAPI's route matching and dependency solving (one point: 0.70 -> 0.48 ms of the
app's own time, in-process); anything else it hands to the documented route.
"""

from __future__ import annotations

import json
import re
from collections.abc import Awaitable, Callable
from email.message import Message
from typing import Any

from fastapi import APIRouter, FastAPI, Request, Response
from starlette.datastructures import UploadFile
from starlette.routing import Match, Route, Router
from starlette.types import Receive, Scope, Send

from topofield.errors import InputError
from topofield.scene import Scene
from topofield_client.models import (
    SCENE_ID_PATTERN,
    LocalizeRequest,
    LocalizeResult,
    ObjectQuery,
    ObjectResult,
    RegionResult,
)
from topofield_service import operations as ops
from topofield_service.deps import (
    ReadAuth,
    SceneDep,
    ServiceState,
    StateDep,
    json_bytes_response,
    require_read_token,
)
from topofield_service.problems import (
    PROBLEM_RESPONSES,
    ServiceError,
    TooLargeError,
    problem_response_doc,
)

__all__ = ["RegionFastRoute", "install_region_fast_routes", "router"]

router = APIRouter(
    prefix="/v1/scenes", tags=["queries"], responses=PROBLEM_RESPONSES, dependencies=[ReadAuth]
)


SMALL_BODY = 64 * 1024
"""Region queries with a body up to this many bytes may run on the event loop
(:meth:`ServiceState.run_small`): ~1,100 points as JSON, ~2,700 as a float64 ``.npy``, at
most ~2 ms of work here. The hop to a worker thread and back costs more than a 1k-point
query's own time on a busy machine (1k ``.npy`` points, in-process, load average 7.5 on 2
cores: 5.7 ms with the hop, 2.0 ms without)."""


def _json_body_type(request: Request) -> None:
    """415 unless the body is JSON (no Content-Type is taken as JSON, as FastAPI does)."""
    ctype = request.headers.get("content-type")
    if ctype is None:
        return
    msg = Message()
    msg["content-type"] = ctype
    sub = msg.get_content_subtype()
    if msg.get_content_maintype() != "application" or not (sub == "json" or sub.endswith("+json")):
        raise ServiceError(
            f"send application/json, not {msg.get_content_type()}",
            status=415,
            slug="unsupported-media-type",
        )


_REGION_NPY_DOC = (
    "numpy's .npy format (NEP 1): an (N, 3) float32 or float64 array in C order, answered as a "
    "JSON query without flags is (with probabilities), or as .npy when Accept asks for it."
)
_BINARY: dict[str, Any] = {"type": "string", "format": "binary"}
"""The schema of a binary body or answer (OpenAPI 3.1 §4.8.14.3 keeps ``format: binary`` for
generators; openapi-python-client reads it as a file)."""

_REGION_ANSWERS: dict[int | str, dict[str, Any]] = {
    200: {
        "content": {ops.NPY: {"schema": _BINARY, "example": "(binary)"}},
        "description": (
            "The answer. With ``Accept: application/x-npy``: a .npy structured array of "
            "(index int32, confidence float32, vertex int32) per point (-1: outside every "
            "room / no vertex); the labels the indices point into are in the "
            "``X-Region-Labels`` header (a JSON list), the revision in ``X-Scene-Revision``."
        ),
    },
}


@router.post(
    "/{scene_id}/regions",
    response_model=RegionResult,
    responses={**_REGION_ANSWERS, 415: problem_response_doc("Unsupported media type (send JSON)")},
    openapi_extra={
        "requestBody": {
            "required": True,
            "content": {
                "application/json": {"schema": {"$ref": "#/components/schemas/RegionQuery"}}
            },
        }
    },
)
async def infer_regions(request: Request, scene: SceneDep, state: StateDep) -> Response:
    """Region of each point (paper: position attribute inference): label, label index, the
    map's region vertex and per-region probabilities (``compact``: no label string per point,
    probabilities only when asked for). 413 beyond the per-request point limit. The answer
    goes back as a ``.npy`` array with ``Accept: application/x-npy``; the points go as one
    to ``POST .../regions/npy``."""
    return await _infer_regions(request, scene, state)


async def _infer_regions(request: Request, scene: Scene, state: ServiceState) -> Response:
    # One media type per documented operation (generated clients break on two, issue 28), but
    # the .npy body this operation took before .../regions/npy existed is still taken here.
    npy_in = _media_type(request) == ops.NPY
    if not npy_in:
        _json_body_type(request)
    return await _regions(request, scene, state, npy_in)


@router.post(
    "/{scene_id}/regions/npy",
    response_model=RegionResult,
    responses={
        **_REGION_ANSWERS,
        415: problem_response_doc("Unsupported media type (send application/x-npy)"),
    },
    openapi_extra={
        "requestBody": {
            "required": True,
            "content": {ops.NPY: {"schema": {**_BINARY, "description": _REGION_NPY_DOC}}},
        }
    },
)
async def infer_regions_npy(request: Request, scene: SceneDep, state: StateDep) -> Response:
    """Region of each point, the points as a ``.npy`` array (``Content-Type:
    application/x-npy``): bulk queries without JSON's cost. The same answer as ``POST
    .../regions`` with ``{"points": ...}`` (with probabilities), or a ``.npy`` array with
    ``Accept: application/x-npy``. 413 beyond the per-request point limit."""
    return await _infer_regions_npy(request, scene, state)


async def _infer_regions_npy(request: Request, scene: Scene, state: ServiceState) -> Response:
    ctype = _media_type(request)
    if ctype != ops.NPY:
        raise ServiceError(
            f"send {ops.NPY}, not {ctype or 'a body without a Content-Type'}",
            status=415,
            slug="unsupported-media-type",
        )
    return await _regions(request, scene, state, npy_in=True)


async def _regions(request: Request, scene: Scene, state: ServiceState, npy_in: bool) -> Response:
    # The body is read as bytes and parsed on the worker thread straight into arrays (orjson,
    # with the RegionQuery model's checks), and the answer is written from the arrays: for
    # 100k points FastAPI's body parsing and the model's validation cost more than the field.
    raw = await request.body()
    run = state.run_small if len(raw) <= SMALL_BODY else state.run
    if _accepts_npy(request):
        if npy_in:
            data, labels = await run(ops.regions_npy_of_npy, scene, raw, state.limits)
        else:
            data, labels = await run(ops.regions_npy_of_json, scene, raw, state.limits)
        headers = {
            "X-Region-Labels": json.dumps(labels, ensure_ascii=True),
            "X-Scene-Revision": str(scene.revision),
        }
        return Response(data, media_type=ops.NPY, headers=headers)
    if npy_in:
        data = await run(ops.regions_json_of_npy, scene, raw, state.limits)
    else:
        data = await run(ops.regions_json, scene, raw, state.limits)
    return json_bytes_response(data)


_SCENE_ID = re.compile(SCENE_ID_PATTERN)

RegionHandler = Callable[[Request, Scene, ServiceState], Awaitable[Response]]


class RegionFastRoute(Route):
    """A region route without FastAPI's route matching and dependency solving, in front of the
    documented route of the same path (which stays in the OpenAPI document). For a request
    to a loaded scene of a started service with a valid scene id it does what the documented
    route's dependencies do (the read token when ``protect_reads``; the scene) and runs the
    same handler; exceptions take the same way to the same problem documents. Anything else
    (not started yet, an invalid or unloaded scene id) it hands, unread, to the app's router,
    which then skips this route: the documented route answers as it always did (422, 404,
    503; loading a scene).

    ``router``: the app's router; ``handler``: the route's body after its dependencies."""

    SKIP = "topofield.region_fast_route.skip"
    """Scope key: set when handed on, so that routing passes this route by."""

    def __init__(self, path: str, handler: RegionHandler, router: Router) -> None:
        self.handler = handler
        self.router = router
        self.served = 0
        """Requests this route answered itself (the others it handed on)."""
        super().__init__(path, _Asgi(self._serve), methods=["POST"], include_in_schema=False)

    def matches(self, scope: Scope) -> tuple[Match, Scope]:
        if scope.get(self.SKIP):
            return Match.NONE, {}
        return super().matches(scope)

    async def _serve(self, scope: Scope, receive: Receive, send: Send) -> None:
        app = scope["app"]
        state: ServiceState | None = getattr(app.state, "topofield", None)
        scene_id = scope["path_params"]["scene_id"]
        scene = None
        if state is not None and _SCENE_ID.fullmatch(scene_id):
            scene = state.registry.peek(scene_id)
        if state is None or scene is None:
            scope[self.SKIP] = True
            await self.router(scope, receive, send)
            return
        request = Request(scope, receive)
        await require_read_token(request)
        self.served += 1
        response = await self.handler(request, scene, state)
        await response(scope, receive, send)


class _Asgi:
    """An ASGI callable Starlette's ``Route`` takes as an app (a bound method it would wrap as
    a request -> response function)."""

    def __init__(self, fn: Callable[[Scope, Receive, Send], Awaitable[None]]) -> None:
        self.fn = fn

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        await self.fn(scope, receive, send)


def install_region_fast_routes(app: FastAPI) -> None:
    """Put a :class:`RegionFastRoute` in front of ``POST .../regions`` and
    ``POST .../regions/npy`` (first in the app's routes: no other route's path overlaps)."""
    prefix = router.prefix
    app.router.routes[0:0] = [
        RegionFastRoute(f"{prefix}/{{scene_id}}/regions", _infer_regions, app.router),
        RegionFastRoute(f"{prefix}/{{scene_id}}/regions/npy", _infer_regions_npy, app.router),
    ]


def _media_type(request: Request) -> str | None:
    ctype = request.headers.get("content-type")
    if ctype is None:
        return None
    msg = Message()
    msg["content-type"] = ctype
    return msg.get_content_type()


def _accepts_npy(request: Request) -> bool:
    """Whether ``Accept`` names .npy before (or without) JSON (RFC 9110 12.5.1, q-values)."""
    best: dict[str, float] = {}
    for part in request.headers.get("accept", "").split(","):
        kind, _, params = part.strip().partition(";")
        q = 1.0
        for p in params.split(";"):
            k, _, v = p.strip().partition("=")
            if k == "q":
                try:
                    q = float(v)
                except ValueError:
                    q = 0.0
        best[kind.strip().lower()] = max(q, best.get(kind.strip().lower(), 0.0))
    npy = best.get(ops.NPY, 0.0)
    return npy > 0 and npy >= max(best.get("application/json", 0.0), best.get("*/*", 0.0))


@router.post("/{scene_id}/objects", response_model=ObjectResult)
async def infer_objects(body: ObjectQuery, scene: SceneDep, state: StateDep) -> Response:
    """Object at each point (None = background) with its score."""
    return await state.run_json(ops.infer_objects, scene, body, state.limits)


_MULTIPART_SCHEMA = {
    "type": "object",
    "properties": {
        "image": {"type": "string", "format": "binary", "description": "PNG or JPEG"},
        "top_k": {"type": "integer", "minimum": 1, "maximum": 10000},
        # a form field is text (RFC 7578 carries no JSON types): the two spellings the
        # server takes are listed, so "0" or "yes" is not valid by the schema and is refused
        "heatmap": {"type": "string", "enum": ["true", "false"], "default": "false"},
    },
    "required": ["image"],
}


def _form_bool(value: object, name: str) -> bool:
    """A multipart boolean field: exactly ``true`` or ``false`` (what the schema lists)."""
    if value == "true":
        return True
    if value == "false":
        return False
    raise InputError(f"{name} must be 'true' or 'false', got {str(value)[:40]!r}")


def _form_int(value: object, name: str) -> int:
    try:
        return int(str(value))
    except ValueError:
        raise InputError(f"{name} must be an integer, got {value!r}") from None


@router.post(
    "/{scene_id}/localize",
    response_model=LocalizeResult,
    responses={415: problem_response_doc("Unsupported media type (send JSON)")},
    openapi_extra={
        "requestBody": {
            "required": True,
            "content": {
                "application/json": {"schema": {"$ref": "#/components/schemas/LocalizeRequest"}}
            },
        }
    },
)
async def localize(request: Request, scene: SceneDep, state: StateDep) -> Response:
    """Where is this text ("sink in the kitchen") or this view (``image_base64``)? The best
    points, clusters (boxes with their regions), the view's region and optionally a top-down
    heatmap. Exactly one of ``text`` and ``image_base64`` (else 422). An image file goes as
    multipart to ``POST .../localize/image``."""
    msg = Message()
    msg["content-type"] = request.headers.get("content-type", "application/json")
    ctype = msg.get_content_type()
    # One media type per documented operation (generated clients break on two, issue 28); the
    # multipart upload this operation took before .../localize/image existed is still taken.
    if ctype == "multipart/form-data":
        return await _localize_form(request, scene, state)
    if ctype != "application/json":
        raise ServiceError(
            f"send application/json (an image file: multipart to .../localize/image), not {ctype}",
            status=415,
            slug="unsupported-media-type",
        )
    body = LocalizeRequest.model_validate(ops.loads_strict(await request.body()))
    return await state.run_json(ops.localize, scene, body, state.limits)


@router.post(
    "/{scene_id}/localize/image",
    response_model=LocalizeResult,
    responses={415: problem_response_doc("Unsupported media type (send multipart/form-data)")},
    openapi_extra={
        "requestBody": {
            "required": True,
            "content": {"multipart/form-data": {"schema": _MULTIPART_SCHEMA}},
        }
    },
)
async def localize_image(request: Request, scene: SceneDep, state: StateDep) -> Response:
    """Where is this view? A multipart upload (RFC 7578) with an ``image`` file (PNG or
    JPEG) and optional ``top_k`` and ``heatmap`` fields: the same answer as ``POST
    .../localize`` with ``image_base64``, without base64's third more bytes."""
    msg = Message()
    msg["content-type"] = request.headers.get("content-type", "")  # none: text/plain
    if msg.get_content_type() != "multipart/form-data":
        raise ServiceError(
            f"send multipart/form-data, not {request.headers.get('content-type', 'no Content-Type')}",
            status=415,
            slug="unsupported-media-type",
        )
    return await _localize_form(request, scene, state)


async def _localize_form(request: Request, scene: Scene, state: ServiceState) -> Response:
    """A multipart localization: the ``image`` file, ``top_k`` and ``heatmap`` fields."""
    limits = state.limits
    async with request.form(max_files=1, max_fields=8) as form:
        upload = form.get("image")
        if not isinstance(upload, UploadFile):
            raise InputError("multipart localize needs an 'image' file field")
        if upload.size is not None and upload.size > limits.max_image_bytes:
            raise TooLargeError(f"image is {upload.size} bytes, more than {limits.max_image_bytes}")
        data = await upload.read(limits.max_image_bytes + 1)
        top_k = _form_int(form["top_k"], "top_k") if "top_k" in form else None
        heatmap = _form_bool(form.get("heatmap", "false"), "heatmap")
    if top_k is not None and not 1 <= top_k <= 10_000:
        raise InputError("top_k must be between 1 and 10000")
    return await state.run_json(ops.localize, scene, None, limits, data, top_k, heatmap)
