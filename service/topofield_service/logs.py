"""Logging of the service: request ids, JSON lines, uvicorn's log config.

- Every HTTP request gets an id: the client's ``X-Request-ID`` when it is a sane one (1-128
  visible ASCII characters), else a new ``uuid4().hex``. The response echoes it in
  ``X-Request-ID`` and every log line emitted while handling the request carries it (a
  :class:`contextvars.ContextVar`, copied into the query workers, the scene-load thread and the
  jobs a request submits; a :class:`RequestIdFilter` puts it on the records).
- ``TOPOFIELD_LOG_FORMAT=json``: :class:`JsonFormatter` writes one JSON object per line
  (``time``, ``level``, ``logger``, ``message``, ``request_id``; access lines also ``method``,
  ``path``, ``status``, ``duration_ms``), for log shippers that parse JSON lines.
- :func:`log_config` is the ``logging.config.dictConfig`` that ``topofield serve`` hands uvicorn
  (``log_config=``), so uvicorn's own lines, the application's and the access log share one
  format.
"""

from __future__ import annotations

import contextvars
import json
import logging
import re
import uuid
from datetime import UTC, datetime
from typing import Any

__all__ = [
    "ACCESS_LOGGER",
    "REQUEST_ID",
    "JsonFormatter",
    "RequestIdFilter",
    "log_config",
    "request_id_from",
]

REQUEST_ID: contextvars.ContextVar[str | None] = contextvars.ContextVar(
    "topofield_request_id", default=None
)
"""The id of the HTTP request being handled (None outside requests)."""

ACCESS_LOGGER = "topofield_service.access"
"""The logger of the access log (one INFO line per answered request)."""

ACCESS_FIELDS = ("method", "path", "status", "duration_ms")
"""The extra fields of an access log record (``logger.info(..., extra={...})``)."""

_REQUEST_ID = re.compile(r"^[\x21-\x7e]{1,128}$")


def request_id_from(value: str | bytes | None) -> str:
    """The client's request id when it is 1-128 visible ASCII characters, else a new one."""
    if isinstance(value, bytes):
        value = value.decode("latin-1")
    if value and _REQUEST_ID.fullmatch(value):
        return value
    return uuid.uuid4().hex


class RequestIdFilter(logging.Filter):
    """Puts ``request_id`` (the current request's id, or None) on every record it sees."""

    def filter(self, record: logging.LogRecord) -> bool:
        if not hasattr(record, "request_id"):
            record.request_id = REQUEST_ID.get()
        return True


class TextFormatter(logging.Formatter):
    """``time level logger: message [request_id]`` (the request id only within a request)."""

    def __init__(self) -> None:
        super().__init__("%(asctime)s %(levelname)s %(name)s: %(message)s")

    def format(self, record: logging.LogRecord) -> str:
        line = super().format(record)
        rid = getattr(record, "request_id", None)
        return f"{line} [request_id={rid}]" if rid else line


class JsonFormatter(logging.Formatter):
    """One JSON object per line: ``time`` (ISO 8601, UTC), ``level``, ``logger``, ``message``,
    ``request_id``, the access fields when present, and ``exc_info`` (the traceback) when the
    record has one."""

    def format(self, record: logging.LogRecord) -> str:
        doc: dict[str, Any] = {
            "time": datetime.fromtimestamp(record.created, UTC).isoformat(timespec="milliseconds"),
            "level": record.levelname,
            "logger": record.name,
            "message": record.getMessage(),
            "request_id": getattr(record, "request_id", None),
        }
        for name in ACCESS_FIELDS:
            if hasattr(record, name):
                doc[name] = getattr(record, name)
        if record.exc_info:
            doc["exc_info"] = self.formatException(record.exc_info)
        elif record.exc_text:
            doc["exc_info"] = record.exc_text
        return json.dumps(doc, default=str)


def log_config(
    log_format: str = "text", level: str = "info", access_log: bool = False
) -> dict[str, Any]:
    """The ``dictConfig`` of ``topofield serve``: every logger (root, uvicorn's, the access log
    when ``access_log``) to stderr in ``log_format`` (``text`` or ``json``), with request ids."""
    lvl = level.upper()
    formatter = {"()": JsonFormatter} if log_format == "json" else {"()": TextFormatter}
    handler = {
        "class": "logging.StreamHandler",
        "stream": "ext://sys.stderr",
        "formatter": "default",
        "filters": ["request_id"],
    }
    return {
        "version": 1,
        "disable_existing_loggers": False,
        "filters": {"request_id": {"()": RequestIdFilter}},
        "formatters": {"default": formatter},
        "handlers": {"default": handler},
        "root": {"handlers": ["default"], "level": lvl},
        "loggers": {
            # uvicorn's loggers propagate to the root handler (one format for all)
            "uvicorn": {"handlers": [], "level": lvl, "propagate": True},
            "uvicorn.error": {"handlers": [], "level": lvl, "propagate": True},
            # the service writes its own access log (with the request id and duration)
            "uvicorn.access": {"handlers": [], "level": "WARNING", "propagate": False},
            ACCESS_LOGGER: {"level": "INFO" if access_log else "WARNING"},
        },
    }
