"""Region vertices from a region layout: one vertex per room polygon (issue 27, "rooms are
instances").

Where the scene has a layout — drawn (``regions.json``), proposed from the depth
(:mod:`topofield.rooms`) or edited — each polygon is a room, and each room is one region
vertex with the polygon's id (``layout_id``) and a name unique in the map ("Office 2.14" where
the layout names it, else "office 3" where several rooms share the label, else the label:
:meth:`~topofield.scan.regions.RegionLayout.names`). Two bedrooms that share a wall, eight
offices in a row: one vertex each, however alike the field finds them. The field's labels of
the free space still give each vertex its confidence (the share of its free cells the field
labels with the room's type), and the rooms without a layout are still found from the labels
(:mod:`topofield.topomap.regions`).

The free cells of the label grid belong to the polygon holding their centre; free cells outside
every polygon (a polygon drawn along a wall's middle leaves the wall's free side outside it)
go to the nearest room within ``config.layout_reach`` metres through free space.
"""

from __future__ import annotations

import numpy as np

from topofield.scan.regions import RegionLayout
from topofield.topomap.config import MapConfig
from topofield.topomap.free_space import FreeSpaceLabels
from topofield.topomap.regions import grow_regions
from topofield.topomap.schema import TopoMap, Vertex

__all__ = ["layout_cells", "layout_region_vertices", "uses_layout"]


def uses_layout(topomap: TopoMap) -> bool:
    """Whether the map's region vertices are the rooms of a layout (all have a ``layout_id``)."""
    regions = topomap.regions()
    return bool(regions) and all(r.layout_id is not None for r in regions)


def layout_cells(labels: FreeSpaceLabels, layout: RegionLayout, reach: float) -> np.ndarray:
    """(H, W) int64 layout region id of each free cell of the label grid, -1 elsewhere: the
    polygon holding the cell's centre (at the samples' height, so rooms bounded in z keep to
    their floor), else the room whose cells reach it first through free space within ``reach``
    metres."""
    h, w = labels.shape
    iy, ix = np.mgrid[0:h, 0:w]
    xy = labels.cell_centers(iy.ravel(), ix.ravel())
    pts = np.column_stack([xy, np.full(len(xy), labels.sample_z)])
    rid = layout.region_of(pts).reshape(h, w)
    steps = int(np.floor(max(0.0, reach) / labels.resolution + 1e-9))
    if steps <= 0:
        return np.where(labels.free, rid, -1)
    return grow_regions(rid, labels.free, max_steps=steps)


def layout_region_vertices(
    topomap: TopoMap,
    labels: FreeSpaceLabels,
    layout: RegionLayout,
    floor_z: float,
    height: float,
    config: MapConfig,
) -> list[Vertex]:
    """One region vertex per polygon of ``layout``, in the layout's order.

    A vertex's class is the polygon's label, its name :meth:`RegionLayout.names`' name, its
    box the polygon's bounds (floor to ``height`` above ``floor_z``, or the polygon's own z
    range), ``observations`` its free cells, ``confidence`` the share of them the field labels
    with the room's type (0 for a room with no free cell seen). Sets ``labels.vertex_of_cell``
    (free cells of each room, :func:`layout_cells`).
    """
    names = layout.names()
    rid = layout_cells(labels, layout, config.layout_reach)
    vocab = list(labels.region_labels)
    vertex_of_cell = np.full(labels.shape, -1, dtype=np.int64)
    out: list[Vertex] = []
    for region in layout:
        cells = rid == region.id
        li = vocab.index(region.label) if region.label in vocab else -2
        raw = labels.raw_labels[cells]
        known = raw[raw >= 0]
        lo_xy, hi_xy = region.bounds
        z0 = floor_z if region.z_min is None else max(floor_z, float(region.z_min))
        z1 = floor_z + height if region.z_max is None else float(region.z_max)
        v = Vertex(
            id=topomap.new_vertex_id(),
            node_type="region",
            class_name=region.label,
            name=names[region.id],
            layout_id=region.id,
            bbox_center=(0.0, 0.0, 0.0),
            bbox_extent=(0.0, 0.0, 0.0),
            observations=int(cells.sum()),
            confidence=float(np.mean(known == li)) if known.size else 0.0,
        )
        v.set_box(np.array([*lo_xy, z0]), np.array([*hi_xy, max(z1, z0)]))
        topomap.add_vertex(v)
        vertex_of_cell[cells] = v.id
        out.append(v)
    labels.vertex_of_cell = vertex_of_cell
    return out
