"""TopoField: Layout-Object-Position neural fields and topometric maps (Hou et al.).

The core library: scans in, targets, the field, queries, the topometric map, evaluation and
scene bundles. It never imports the web service, zenoh or the clients, and importing it
changes nothing in the environment (thread settings: :mod:`topofield.threads`, applied by the
entry points).
"""

from __future__ import annotations

__version__ = "0.1.0"

__all__ = ["__version__"]
