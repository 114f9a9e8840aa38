"""TopoField: Layout-Object-Position neural fields and topometric maps (Hou et al.).

The core library: scans in, targets, the field, queries, the topometric map, evaluation and
scene bundles. It never imports the web service, zenoh or the clients.
"""

from __future__ import annotations

import os as _os
import sys as _sys

if "numpy" not in _sys.modules:  # read once, when numpy loads its BLAS
    # OpenBLAS workers spin ~50 ms of CPU after every call by default (measured: one 100k x 128
    # gemv, then 50 ms idle -> 48 ms of CPU burnt), which starves the next request's torch
    # threads on a small machine; 2^4 cycles of spinning keeps the gemv at full speed. Set
    # OPENBLAS_THREAD_TIMEOUT yourself (before numpy is imported) to override.
    _os.environ.setdefault("OPENBLAS_THREAD_TIMEOUT", "4")

__version__ = "0.1.0"

__all__ = ["__version__"]
