"""Write the service's OpenAPI document and the topomap JSON Schema.

``python -m topofield_service.openapi_export openapi`` (``make openapi``) writes
``openapi/openapi.json`` (from ``app.openapi()``) and ``openapi/topomap.schema.json`` (from
``TopoMap.json_schema()``); ``--check`` only compares and exits 1 on a difference (CI).
The documents do not depend on the settings.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path
from typing import Any

__all__ = ["documents", "main", "render"]

OPENAPI_FILE = "openapi.json"
TOPOMAP_SCHEMA_FILE = "topomap.schema.json"


def render(doc: Any) -> str:
    """The committed form of a JSON document: sorted keys, 2-space indent, final newline."""
    return json.dumps(doc, indent=2, sort_keys=True, ensure_ascii=False) + "\n"


def documents() -> dict[str, str]:
    """File name -> content of every generated document."""
    from topofield.topomap.schema import TopoMap
    from topofield_service.app import create_app
    from topofield_service.settings import Settings

    with tempfile.TemporaryDirectory() as tmp:
        app = create_app(Settings(store_path=Path(tmp) / "store"))
        openapi = app.openapi()
    return {OPENAPI_FILE: render(openapi), TOPOMAP_SCHEMA_FILE: render(TopoMap.json_schema())}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m topofield_service.openapi_export")
    parser.add_argument("out", nargs="?", default="openapi", help="output directory")
    parser.add_argument("--check", action="store_true", help="compare only; exit 1 on a diff")
    args = parser.parse_args(argv)
    out = Path(args.out)
    stale = []
    for name, text in documents().items():
        path = out / name
        current = path.read_text() if path.is_file() else None
        if current == text:
            continue
        stale.append(name)
        if not args.check:
            from topofield.atomic_files import atomic_write_text

            atomic_write_text(path, text)
            path.chmod(0o644)
            print(f"wrote {path}")
    if args.check and stale:
        print(
            f"{', '.join(stale)} in {out} differ from the app: run `make openapi`",
            file=sys.stderr,
        )
        return 1
    if not stale:
        print(f"{out}: up to date")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
