"""Process-wide thread settings, applied by the entry points (the ``topofield`` CLI, and so
``topofield serve``) — never on import: a library must not change its host's environment.
"""

from __future__ import annotations

import os
import sys

__all__ = ["configure_threads", "set_torch_threads"]


def configure_threads() -> None:
    """Set ``OPENBLAS_THREAD_TIMEOUT=4`` unless it is set, when numpy is not loaded yet.

    OpenBLAS workers spin ~50 ms of CPU after every call by default (measured: one 100k x 128
    gemv, then 50 ms idle -> 48 ms of CPU burnt), which starves the next request's torch
    threads on a small machine; 2^4 cycles of spinning keeps the gemv at full speed. OpenBLAS
    reads it once, when numpy loads it, so this must run first.
    """
    if "numpy" not in sys.modules:
        os.environ.setdefault("OPENBLAS_THREAD_TIMEOUT", "4")


def set_torch_threads(threads: int) -> None:
    """Cap torch's intra-op threads of this process (a worker process's entry point: a live
    scene's trainer), so that callers outside the core need not import torch themselves."""
    import torch

    torch.set_num_threads(int(threads))
