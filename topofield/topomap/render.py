"""Top-down picture of a topometric map (paper Fig. "Topometric map construction example").

Occupancy in grey, region boxes coloured and labelled, entrances as diamonds, objects as small
boxes with labels, edges as lines between box centres; a planned path drawn as waypoints
coloured by the region the field predicts at each, with the route's vertices highlighted.
x (east) to the right, y (north) up. Uses matplotlib's Agg canvas directly (no pyplot, no
global backend), and writes the PNG atomically.

A map of several storeys draws one storey (``floor``: its rooms, entrances and objects, and
the stairs that reach it, hatched), or all of them on one plane when no storey is named; the
edges of the building level (floor-region, stairs-floor, stairs-region) are not drawn.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from topofield.scan.occupancy import FREE, OCCUPIED, OccupancyGrid
from topofield.topomap.plan import PlanResult
from topofield.topomap.schema import TopoMap, Vertex

if TYPE_CHECKING:
    from matplotlib.axes import Axes

__all__ = ["region_colors", "render_topomap", "render_topomap_png"]

_PALETTE = (
    "#e6194b",
    "#3cb44b",
    "#4363d8",
    "#f58231",
    "#911eb4",
    "#42d4f4",
    "#f032e6",
    "#9a6324",
    "#469990",
    "#808000",
    "#000075",
    "#bfef45",
)


def region_colors(labels: list[str]) -> dict[str, str]:
    """A stable colour per region label (in vocabulary order)."""
    return {lab: _PALETTE[i % len(_PALETTE)] for i, lab in enumerate(labels)}


def render_topomap_png(
    topomap: TopoMap,
    occupancy: OccupancyGrid | None = None,
    plan: PlanResult | None = None,
    title: str | None = None,
    dpi: int = 110,
    object_labels: bool = True,
    floor: int | None = None,
) -> bytes:
    """The picture as PNG bytes: occupancy, edges, regions, entrances, objects, the plan, in
    that order from the bottom; ``floor``: only that storey of a map of several (pass its
    occupancy grid)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    stairs = [v for v in topomap.stairs() if floor is None or floor in (v.floors or [v.floor or 0])]
    topomap = _drawn(topomap, floor)

    regions = topomap.regions()
    labels = list(dict.fromkeys([*topomap.meta.region_labels, *(r.class_name for r in regions)]))
    colors = region_colors(labels)
    fig = Figure(figsize=(9, 7.5), dpi=dpi)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    ax.set_aspect("equal")
    if occupancy is not None:
        _draw_occupancy(ax, occupancy)
    on_route = {s.id for s in plan.route} if plan is not None else set()
    centers = {v.id: np.asarray(v.bbox_center[:2]) for v in topomap.iter_vertices()}
    _draw_edges(ax, topomap, centers, plan)
    _draw_regions(ax, regions, centers, colors, on_route)
    _draw_entrances(ax, topomap, centers, on_route)
    _draw_objects(ax, topomap, centers, colors, on_route, object_labels)
    _draw_stairs(ax, stairs)
    if plan is not None and floor is not None:
        plan = _plan_on(plan, floor)
    if plan is not None and plan.waypoints:
        _draw_plan(ax, plan, colors)
    c = topomap.counts()
    ax.set_title(
        title
        or f"{c['vertices']} vertices ({c['region']} regions, {c['object']} objects, {c['entrance']} entrances), "
        f"{c['edges']} edges",
        fontsize=9,
    )
    ax.set_xlabel("x (east), m")
    ax.set_ylabel("y (north), m")
    if regions:
        lo = np.min([r.bbox_min[:2] for r in regions], axis=0) - 0.5
        hi = np.max([r.bbox_max[:2] for r in regions], axis=0) + 0.5
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


def _drawn(topomap: TopoMap, floor: int | None) -> TopoMap:
    """The regions, entrances and objects (of storey ``floor`` when given) with the edges
    among them: what the picture draws (the map itself where nothing is left out)."""
    keep = {
        v.id
        for v in topomap.iter_vertices()
        if v.node_type in ("region", "entrance", "object")
        and (floor is None or (v.floor or 0) == floor)
    }
    if len(keep) == len(topomap):
        return topomap
    out = TopoMap(topomap.meta)
    for vid in sorted(keep):
        out.add_vertex(topomap.vertex(vid))
    for e in topomap.edges:
        if e.start_node in keep and e.end_node in keep:
            out.add_edge(e)
    return out


def _draw_stairs(ax: Axes, stairs: list[Vertex]) -> None:
    """Stairs as hatched boxes, named."""
    from matplotlib.patches import Rectangle

    for v in stairs:
        lo, hi = v.bbox_min, v.bbox_max
        ax.add_patch(
            Rectangle(
                (lo[0], lo[1]),
                hi[0] - lo[0],
                hi[1] - lo[1],
                facecolor="none",
                edgecolor="#333333",
                hatch="//",
                lw=1.0,
                zorder=4,
            )
        )
        ax.annotate(
            v.display_name,
            (float(v.bbox_center[0]), float(v.bbox_center[1])),
            fontsize=7,
            ha="center",
            va="center",
            zorder=6,
        )


def _draw_occupancy(ax: Axes, occupancy: OccupancyGrid) -> None:
    """Free cells white, occupied dark grey, unknown light grey."""
    img = np.full(occupancy.shape, 0.85)
    img[occupancy.cells == FREE] = 1.0
    img[occupancy.cells == OCCUPIED] = 0.35
    h, w = occupancy.shape
    x0, y0 = occupancy.origin
    ax.imshow(
        img,
        cmap="gray",
        vmin=0,
        vmax=1,
        origin="lower",
        extent=(x0, x0 + w * occupancy.resolution, y0, y0 + h * occupancy.resolution),
        interpolation="nearest",
        zorder=0,
    )


def _draw_edges(
    ax: Axes, topomap: TopoMap, centers: dict[int, np.ndarray], plan: PlanResult | None
) -> None:
    """Edges as lines between box centres, styled by type; the route's in green."""
    route_pairs = (
        {frozenset((a.id, b.id)) for a, b in zip(plan.route[:-1], plan.route[1:], strict=True)}
        if plan is not None
        else set()
    )
    styles: dict[str, dict[str, Any]] = {  # matplotlib keyword arguments
        "object_region": dict(color="#999999", lw=0.5, ls="-", alpha=0.6),
        "object_object": dict(color="#555555", lw=0.6, ls=":", alpha=0.8),
        "region_region": dict(color="#222222", lw=1.0, ls="--", alpha=0.5),
        "region_entrance": dict(color="#222222", lw=1.4, ls="-", alpha=0.8),
    }
    for e in topomap.edges:
        a, b = centers[e.start_node], centers[e.end_node]
        st = dict(styles[e.edge_type])
        if frozenset((e.start_node, e.end_node)) in route_pairs:
            st.update(color="#00a000", lw=3.0, alpha=0.9, ls="-")
        ax.plot([a[0], b[0]], [a[1], b[1]], zorder=2, **st)


def _draw_regions(
    ax: Axes,
    regions: list[Vertex],
    centers: dict[int, np.ndarray],
    colors: dict[str, str],
    on_route: set[int],
) -> None:
    """Region boxes filled in their label's colour, a dot at the centre, the label above."""
    from matplotlib.patches import Rectangle

    for r in regions:
        lo, hi = r.bbox_min, r.bbox_max
        c = colors.get(r.class_name, "#888888")
        ax.add_patch(
            Rectangle(
                (lo[0], lo[1]),
                hi[0] - lo[0],
                hi[1] - lo[1],
                facecolor=c,
                alpha=0.12,
                edgecolor=c,
                lw=3.0 if r.id in on_route else 1.5,
                zorder=1,
            )
        )
        ax.plot(
            *centers[r.id],
            marker="o",
            ms=9,
            color=c,
            mec="#00a000" if r.id in on_route else "k",
            mew=2,
            zorder=4,
        )
        ax.annotate(
            f"{r.display_name} #{r.id}",
            centers[r.id],  # type: ignore[arg-type]  # the stubs ask a tuple; any pair works
            xytext=(0, 9),
            textcoords="offset points",
            ha="center",
            fontsize=9,
            weight="bold",
            color=c,
            zorder=6,
        )


def _draw_entrances(
    ax: Axes, topomap: TopoMap, centers: dict[int, np.ndarray], on_route: set[int]
) -> None:
    """Entrances as gold diamonds."""
    for e in topomap.entrances():
        ax.plot(
            *centers[e.id],
            marker="D",
            ms=8,
            color="#ffd700",
            mec="#00a000" if e.id in on_route else "k",
            mew=2 if e.id in on_route else 1,
            zorder=5,
        )


def _draw_objects(
    ax: Axes,
    topomap: TopoMap,
    centers: dict[int, np.ndarray],
    colors: dict[str, str],
    on_route: set[int],
    object_labels: bool,
) -> None:
    """Object boxes outlined in their region's colour, with their class names."""
    from matplotlib.patches import Rectangle

    for o in topomap.objects():
        lo, hi = o.bbox_min, o.bbox_max
        region = topomap.region_of_object(o.id)
        c = colors.get(region.class_name, "#444444") if region else "#444444"
        hl = o.id in on_route
        ax.add_patch(
            Rectangle(
                (lo[0], lo[1]),
                max(hi[0] - lo[0], 0.03),
                max(hi[1] - lo[1], 0.03),
                facecolor="none",
                edgecolor="#00a000" if hl else c,
                lw=2.5 if hl else 0.9,
                zorder=3,
            )
        )
        if object_labels:
            ax.annotate(
                o.class_name,
                centers[o.id],  # type: ignore[arg-type]  # the stubs ask a tuple; any pair works
                fontsize=6,
                ha="center",
                va="center",
                color="#222222",
                zorder=6,
            )


def _plan_on(plan: PlanResult, floor: int) -> PlanResult:
    """The plan with the waypoints on storey ``floor`` only (a waypoint without a storey is on
    every one; those on a flight of stairs on both storeys it joins are kept by their ``floor``)."""
    import dataclasses

    kept = [w for w in plan.waypoints if w.floor is None or w.floor == floor]
    return dataclasses.replace(plan, waypoints=kept)


def _draw_plan(ax: Axes, plan: PlanResult, colors: dict[str, str]) -> None:
    """The waypoints coloured by region, start (star) and goal (cross), the route as text."""
    xy = np.array([[w.x, w.y] for w in plan.waypoints])
    ax.plot(xy[:, 0], xy[:, 1], color="#00a000", lw=1.2, alpha=0.7, zorder=7)
    wc = [colors.get(w.region, "#000000") if w.region else "#000000" for w in plan.waypoints]
    ax.scatter(xy[:, 0], xy[:, 1], c=wc, s=16, edgecolors="k", linewidths=0.4, zorder=8)
    ax.plot(*xy[0], marker="*", ms=14, color="#00a000", mec="k", zorder=9)
    ax.plot(*xy[-1], marker="X", ms=11, color="#00a000", mec="k", zorder=9)
    visited = " -> ".join(f"{s.class_name}#{s.id}" for s in plan.route)
    ax.text(
        0.01,
        0.01,
        f"route: {visited}\nlength {plan.length:.2f} m, {len(plan.waypoints)} waypoints",
        transform=ax.transAxes,
        fontsize=7,
        va="bottom",
        bbox=dict(facecolor="white", alpha=0.8, lw=0),
        zorder=10,
    )


def render_topomap(
    topomap: TopoMap,
    path: str | Path,
    occupancy: OccupancyGrid | None = None,
    plan: PlanResult | None = None,
    title: str | None = None,
    dpi: int = 110,
    floor: int | None = None,
) -> Path:
    """Write the picture to ``path`` (PNG, atomically) and return the path (``floor``: one
    storey, as :func:`render_topomap_png`)."""
    from topofield.atomic_files import atomic_write_bytes

    path = Path(path)
    atomic_write_bytes(path, render_topomap_png(topomap, occupancy, plan, title, dpi, floor=floor))
    return path
