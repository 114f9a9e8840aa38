"""The service's libraries out of the garbage collector's full passes (``gc.freeze``).

A serving process holds ~530k objects the collector tracks before it loads a scene: torch,
transformers and sentence-transformers (their modules, functions, classes), the service. They
live as long as the process, yet every full collection walks them all: 130-280 ms with the GIL
held on the 2-core EPYC (measured: four while the first scene loads, an explicit one 278 ms),
and a query that meets one waits that long. (The live benchmark's slowest plans turned out to
be something else, the map's texts encoded by the first plan on each snapshot:
:meth:`~topofield.topomap.planning.Planner.warm_texts`; how often a full collection meets a
query in the service was not separated.)

So the service, once per process and before it loads or builds anything, imports those
libraries, collects, and freezes what is alive (:func:`gc.freeze`: the permanent generation, never
walked again): a full collection then walks only the scenes and requests (~1 ms). Frozen
objects are still freed by reference counting; what is frozen is never freed as part of a
reference cycle, so only what lives as long as the process is alive at that moment (the
collection first: no garbage is frozen). Scenes are never frozen: a dropped scene's field is
freed through its cycles (~40 MB of tensors). ``freeze_heap=false`` turns it off.
"""

from __future__ import annotations

import gc
import importlib
import logging
import threading
import time

__all__ = ["LIBRARIES", "freeze_libraries", "frozen"]

log = logging.getLogger(__name__)

LIBRARIES = ("torch", "sentence_transformers")
"""Imported before the freeze: the default encoders' (the first scene would import them)."""

_lock = threading.Lock()
_frozen: int | None = None


def frozen() -> int | None:
    """How many objects :func:`freeze_libraries` froze in this process (None: not yet)."""
    return _frozen


def freeze_libraries(libraries: tuple[str, ...] = LIBRARIES) -> int:
    """Once per process: import ``libraries`` (one that is not installed is skipped), run a
    full collection, and freeze every object alive. Returns how many objects are frozen (a
    second call does nothing and returns the first's count)."""
    global _frozen
    with _lock:
        if _frozen is not None:
            return _frozen
        t0 = time.perf_counter()
        for name in libraries:
            try:
                importlib.import_module(name)
            except ImportError:
                log.info("freeze: %s is not installed", name)
        gc.collect()
        gc.freeze()
        _frozen = gc.get_freeze_count()
        log.info(
            "froze %d long-lived objects out of the collector's full passes in %.1f s",
            _frozen,
            time.perf_counter() - t0,
        )
        return _frozen
