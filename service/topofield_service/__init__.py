"""The TopoField service (import name ``topofield_service``): a FastAPI app over HTTP and a
zenoh bridge, serving scenes built by the ``topofield`` library.

```python
import uvicorn
from topofield_service import Settings, create_app

uvicorn.run(create_app(Settings(store_path="store")), host="127.0.0.1", port=8000)
```
or ``topofield serve --store store``. The names load on first use, so that the ``topofield``
command's plugin hook (``topofield_service.cli``) imports nothing heavy.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from topofield_service.app import create_app
    from topofield_service.settings import Settings, load_settings

__all__ = ["Settings", "create_app", "load_settings"]


def __getattr__(name: str) -> Any:
    if name == "create_app":
        from topofield_service.app import create_app

        return create_app
    if name in ("Settings", "load_settings"):
        from topofield_service import settings

        return getattr(settings, name)
    raise AttributeError(f"module 'topofield_service' has no attribute {name!r}")
