"""The MCP tools on the service itself, over streamable HTTP at ``/mcp`` (setting
``mcp_http_enabled``, off by default): the tools of :mod:`topofield_service.mcp_server` over the
service's loaded scenes, plus ``list_jobs`` and ``cancel_job``.

Auth follows the REST routes (RFC 6750 bearer, :mod:`topofield_service.deps`):

- a request carrying an ``Authorization`` header whose token is wrong: 401
  (``error="invalid_token"``), checked before the MCP transport sees the request;
- with ``protect_reads``: every request needs the token (401 with a bare ``Bearer`` challenge);
- the tools are read-only unless the token allows more: ``cancel_job`` (the one that changes
  something) needs the service's API token on the request, and refuses on a service that has
  none (there the endpoint is read-only).

The SDK's session manager runs inside the service's lifespan (:func:`mcp_lifespan`).
"""

from __future__ import annotations

import hmac
from collections.abc import AsyncIterator, Callable, Mapping
from contextlib import asynccontextmanager
from typing import Annotated, Any

from mcp.server import MCPServer
from mcp.server.mcpserver import Context
from mcp.server.mcpserver.exceptions import ToolError
from mcp.server.streamable_http_manager import StreamableHTTPASGIApp
from mcp.server.transport_security import TransportSecuritySettings
from pydantic import Field
from starlette.types import Receive, Scope, Send

from topofield.scene import Scene
from topofield_service.deps import ServiceState, _check_token
from topofield_service.mcp_server import _problems, add_tool, build_mcp_server
from topofield_service.operations import Limits
from topofield_service.problems import NotFoundError, ServiceError, problem_for, problem_response
from topofield_service.settings import Settings

__all__ = ["MCP_PATH", "McpEndpoint", "build_service_mcp", "mcp_lifespan"]

MCP_PATH = "/mcp"
"""Where the streamable-HTTP endpoint is mounted."""

WRITE_TOOLS = frozenset({"cancel_job"})
"""Tools that change something: they need the API token."""


def _bearer(headers: Mapping[str, str] | None) -> str | None:
    """The bearer token of a request's headers (None without one)."""
    raw = headers.get("authorization", "") if headers is not None else ""
    scheme, _, token = str(raw).partition(" ")
    return token.strip() or None if scheme.lower() == "bearer" else None


def _require_token(settings: Settings, ctx: Context) -> None:
    """A write tool's gate: the service's API token on the request (ToolError otherwise)."""
    if settings.api_token is None:
        raise ToolError(
            "403 Forbidden: this service has no API token, so its MCP endpoint is read-only"
        )
    token = _bearer(ctx.headers)
    expected = settings.api_token.get_secret_value().encode()
    if token is None or not hmac.compare_digest(token.encode(), expected):
        raise ToolError(
            "401 Unauthorized: this tool changes the service: send 'Authorization: Bearer "
            "<token>' with the service's API token"
        )


def build_service_mcp(
    get_state: Callable[[], ServiceState | None], settings: Settings
) -> MCPServer:
    """The MCP server of a running service (``get_state`` gives its state once started)."""

    def state() -> ServiceState:
        s = get_state()
        if s is None:
            raise ServiceError("the service is not started", status=503, slug="not-started")
        return s

    def get_scene(scene_id: str) -> Scene:
        return state().registry.get(scene_id)

    def scene_ids() -> list[str]:
        return sorted(state().store.list())

    mcp = build_mcp_server(
        get_scene,
        scene_ids,
        Limits(settings.max_points_per_request, settings.max_image_bytes),
    )

    @add_tool(mcp)
    def list_jobs(
        scene_id: Annotated[str | None, Field(description="Only the jobs of this scene")] = None,
    ) -> dict[str, Any]:
        """Builds and map updates, newest first: state, stage, progress, error."""
        with _problems():
            jobs = [j.public() for j in state().jobs.list(scene_id, None)]
            return {"jobs": [j.model_dump(mode="json", exclude_none=True) for j in jobs]}

    @add_tool(mcp, read_only=False)
    def cancel_job(
        job_id: Annotated[str, Field(pattern=r"^[0-9a-f]{1,64}$", description="Job id")],
        ctx: Context,
    ) -> dict[str, Any]:
        """Cancel a build or map update (needs the service's API token on the request)."""
        _require_token(settings, ctx)
        with _problems():
            job = state().jobs.cancel(job_id)
            if job is None:
                raise NotFoundError(f"no job {job_id}", slug="job-not-found")
            out: dict[str, Any] = job.public().model_dump(mode="json", exclude_none=True)
            return out

    host = settings.host.strip("[]")
    security = None
    if settings.loopback:  # the SDK's DNS-rebinding protection, as it sets it up for loopback
        security = TransportSecuritySettings(
            enable_dns_rebinding_protection=True,
            allowed_hosts=["127.0.0.1:*", "localhost:*", "[::1]:*"],
            allowed_origins=["http://127.0.0.1:*", "http://localhost:*", "http://[::1]:*"],
        )
    # creates the session manager (its Starlette app is not used: the service mounts the
    # ASGI handler itself, behind its own auth and middlewares)
    mcp.streamable_http_app(
        streamable_http_path=MCP_PATH,
        max_request_body_size=settings.max_body_bytes,
        transport_security=security,
        host=host,
    )
    return mcp


class McpEndpoint:
    """The ASGI handler at ``/mcp``: the service's bearer-token rules, then the SDK's
    streamable-HTTP transport."""

    def __init__(self, mcp: MCPServer, settings: Settings) -> None:
        self.settings = settings
        self.transport = StreamableHTTPASGIApp(mcp.session_manager)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http" and self.settings.api_token is not None:
            headers = {
                k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope["headers"]
            }
            token = _bearer(headers)
            try:
                if token is not None or "authorization" in headers or self.settings.protect_reads:
                    _check_token(self.settings, token)
            except ServiceError as exc:
                p = problem_for(exc, scope.get("path"))
                await problem_response(p, exc.headers)(scope, receive, send)
                return
        await self.transport(scope, receive, send)


@asynccontextmanager
async def mcp_lifespan(mcp: MCPServer | None) -> AsyncIterator[None]:
    """Run the MCP session manager (when the endpoint is enabled) for the service's life."""
    if mcp is None:
        yield
        return
    async with mcp.session_manager.run():
        yield
