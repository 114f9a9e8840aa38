"""A top-down picture of a (proposed) region layout over the occupancy grid."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from topofield.scan.occupancy import FREE, OCCUPIED, OccupancyGrid
from topofield.scan.regions import RegionLayout

__all__ = ["render_layout"]


def render_layout(
    layout: RegionLayout,
    path: str | Path,
    occupancy: OccupancyGrid | None = None,
    truth: RegionLayout | None = None,
    title: str | None = None,
    doors: list[tuple[int, int, tuple[float, float]]] | None = None,
) -> Path:
    """Write a PNG: occupancy (white free, black occupied, grey unknown), each region filled in
    its own colour with its id and label, optional ground-truth outlines (dashed) and doors."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon

    fig, ax = plt.subplots(figsize=(8, 8), dpi=100)
    if occupancy is not None:
        shade = np.full(occupancy.shape, 0.6)
        shade[occupancy.cells == FREE] = 1.0
        shade[occupancy.cells == OCCUPIED] = 0.0
        h, w = occupancy.shape
        x0, y0 = occupancy.origin
        r = occupancy.resolution
        ax.imshow(
            shade,
            cmap="gray",
            vmin=0,
            vmax=1,
            origin="lower",
            extent=(x0, x0 + w * r, y0, y0 + h * r),
            interpolation="nearest",
        )
    colours = plt.get_cmap("tab10")
    for k, region in enumerate(layout):
        c = colours(k % 10)
        ax.add_patch(Polygon(region.polygon, closed=True, fc=(*c[:3], 0.35), ec=c, lw=2))
        cx, cy = region.polygon.mean(axis=0)
        ax.text(cx, cy, f"{region.id}: {region.label}", ha="center", va="center", fontsize=9)
    if truth is not None:
        for region in truth:
            ax.add_patch(Polygon(region.polygon, closed=True, fill=False, ec="red", lw=1, ls="--"))
    for _, _, (x, y) in doors or []:
        ax.plot([x], [y], marker="s", color="orange", ms=6)
    ax.set_aspect("equal")
    ax.autoscale_view()
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    if title:
        ax.set_title(title)
    out = Path(path)
    fig.savefig(out, bbox_inches="tight")
    plt.close(fig)
    return out
