"""Errors the clients raise: the service's problem detail, as an exception per status."""

from __future__ import annotations

from typing import Any

from topofield_client.models import Problem

__all__ = [
    "BadRequestError",
    "ConflictError",
    "ForbiddenError",
    "InvalidInputError",
    "NotFoundError",
    "PayloadTooLargeError",
    "PlanningFailedError",
    "ServerError",
    "TopoFieldAPIError",
    "TopoFieldClientError",
    "TopoFieldConnectionError",
    "TopoFieldTimeoutError",
    "UnauthorizedError",
    "error_for",
]


class TopoFieldClientError(Exception):
    """Base of everything the clients raise on purpose."""


class TopoFieldConnectionError(TopoFieldClientError):
    """The service could not be reached (after the retries)."""


class TopoFieldTimeoutError(TopoFieldClientError):
    """No answer in time (HTTP read timeout, or no zenoh reply: nobody serves that scene)."""


class TopoFieldAPIError(TopoFieldClientError):
    """The service answered with an error; ``problem`` holds its problem detail."""

    status: int = 0

    def __init__(self, problem: Problem) -> None:
        self.problem = problem
        self.status = problem.status
        super().__init__(f"{problem.status} {problem.title}: {problem.detail}")

    @property
    def detail(self) -> str:
        return self.problem.detail

    @property
    def reason(self) -> str | None:
        """Machine-readable cause (planning: ``unreachable``, ``unknown_target``, ...)."""
        return self.problem.reason


class BadRequestError(TopoFieldAPIError):
    """400: the request could not be read."""


class UnauthorizedError(TopoFieldAPIError):
    """401: the route needs the API token and none was sent."""


class ForbiddenError(TopoFieldAPIError):
    """403: wrong token, or a server-side path outside the allowed scan root."""


class NotFoundError(TopoFieldAPIError):
    """404: unknown scene, job, vertex or edge."""


class ConflictError(TopoFieldAPIError):
    """409: busy (a build runs for that scene) or the scene exists."""


class PayloadTooLargeError(TopoFieldAPIError):
    """413: too many points, too large an image or body."""


class InvalidInputError(TopoFieldAPIError):
    """422: bad input (NaN, wrong shape, empty text, undecodable image)."""


class PlanningFailedError(InvalidInputError):
    """422 with a planning ``reason`` (``unreachable``, ``unknown_target``, ...)."""


class ServerError(TopoFieldAPIError):
    """5xx: the service failed."""


_BY_STATUS: dict[int, type[TopoFieldAPIError]] = {
    400: BadRequestError,
    401: UnauthorizedError,
    403: ForbiddenError,
    404: NotFoundError,
    409: ConflictError,
    413: PayloadTooLargeError,
    422: InvalidInputError,
}


def error_for(status: int, body: Any, fallback_title: str = "") -> TopoFieldAPIError:
    """The exception for an error answer: ``body`` is a problem document (or anything else,
    which becomes the detail)."""
    problem: Problem
    if isinstance(body, dict) and "title" in body and "status" in body:
        try:
            problem = Problem.model_validate(body)
        except ValueError:
            problem = Problem(title=fallback_title or "Error", status=status, detail=str(body))
    else:
        problem = Problem(
            title=fallback_title or "Error", status=status, detail="" if body is None else str(body)
        )
    if problem.status != status:
        problem.status = status
    if status == 422 and problem.reason:
        return PlanningFailedError(problem)
    cls = _BY_STATUS.get(status, ServerError if status >= 500 else TopoFieldAPIError)
    return cls(problem)
