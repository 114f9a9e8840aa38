"""schemathesis hooks of the contract run (``PYTHONPATH=. SCHEMATHESIS_HOOKS=tests.robustness.st_hooks``):
the one rule of the API that OpenAPI 3.1 cannot state for separate query parameters —
``k`` and ``radius`` of ``GET .../topomap/vertices`` only with ``near`` (their descriptions
say so; the server answers 422 otherwise) — is taught to the generator (cases breaking it are left out)."""

from __future__ import annotations

from typing import Any

import schemathesis

import tests.robustness.st_npy  # noqa: F401 - registers the .npy serializer


@schemathesis.hook
def filter_query(ctx: Any, query: dict[str, Any] | None) -> bool:
    op = getattr(ctx, "operation", None)
    if op is None or not op.path.endswith("/topomap/vertices") or not query:
        return True
    return not (("k" in query or "radius" in query) and query.get("near") is None)
