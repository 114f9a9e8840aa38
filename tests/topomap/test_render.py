"""The top-down picture: a PNG with the map and a path on it."""

from __future__ import annotations

import io

import numpy as np
from PIL import Image

from topofield.evaluation.topomap import LayoutOracle
from topofield.topomap import Planner, TopoMap, render_topomap, render_topomap_png


def test_render_with_a_plan(topomap: TopoMap, apartment, text_encoder, tmp_path) -> None:
    planner = Planner(
        topomap, apartment.occupancy, LayoutOracle(apartment.gt.regions), text_encoder
    )
    plan = planner.plan(topomap.regions()[0].id, "sink in the kitchen")
    path = render_topomap(topomap, tmp_path / "map.png", apartment.occupancy, plan)
    img = np.asarray(Image.open(path).convert("RGB"))
    assert img.shape[0] > 500 and img.shape[1] > 600
    # the highlighted route (green) and more than a grey picture
    green = (img[..., 1] > 140) & (img[..., 0] < 80) & (img[..., 2] < 80)
    assert green.sum() > 200
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 50
    assert not list(tmp_path.glob(".*tmp"))  # written atomically, no leftovers


def test_render_without_occupancy_or_plan(topomap: TopoMap) -> None:
    data = render_topomap_png(topomap, title="just the graph")
    assert Image.open(io.BytesIO(data)).format == "PNG"


def test_render_empty_map() -> None:
    assert render_topomap_png(TopoMap())[:8] == b"\x89PNG\r\n\x1a\n"
