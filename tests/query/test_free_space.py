"""Position -> region over a room's free space, and outside as an answer (issue 25), on the
real "small" scene (its field, drawn layout and occupancy)."""

from __future__ import annotations

import numpy as np
import pytest

from topofield.query.free_space import (
    ABOVE_CEILING,
    BELOW_FLOOR,
    BEYOND_SCAN,
    IN_WALL,
    SOURCE_FIELD,
    SOURCE_LAYOUT,
    RegionLocator,
)
from topofield.scan.occupancy import OCCUPIED
from topofield.scan.regions import Region, RegionLayout
from topofield.scene import Scene
from topofield.store import read_regions


@pytest.fixture(scope="module")
def layout(small_scene: Scene) -> RegionLayout:
    lay = read_regions(small_scene.bundle)
    assert lay is not None and len(lay) >= 2
    return lay


def _near_edges(layout: RegionLayout, n: int, spread: float, seed: int = 0) -> np.ndarray:
    """(N, 2) points scattered within ``spread`` metres of the rooms' edges."""
    rng = np.random.default_rng(seed)
    out = []
    for r in layout.regions:
        a = r.polygon
        b = np.roll(a, -1, axis=0)
        k = rng.integers(0, len(a), n)
        t = rng.random(n)[:, None]
        out.append(a[k] + t * (b[k] - a[k]) + rng.uniform(-spread, spread, (n, 2)))
    return np.concatenate(out)


def test_free_space_answers_the_rooms_polygon_at_every_height(
    small_scene: Scene, layout: RegionLayout
) -> None:
    loc = small_scene.region_locator()
    rng = np.random.default_rng(1)
    lo = np.min([r.polygon.min(0) for r in layout.regions], 0)
    hi = np.max([r.polygon.max(0) for r in layout.regions], 0)
    xy = np.concatenate([rng.uniform(lo, hi, (4000, 2)), _near_edges(layout, 400, 0.03)])
    truth = layout.region_of(xy)
    for h in (0.1, 0.6, 1.2, 1.8):
        pts = np.concatenate([xy, np.full((len(xy), 1), h)], axis=1)
        ans = loc.locate(pts)
        inside = truth >= 0
        want = [layout[int(i)].label for i in truth[inside]]
        # inside a polygon: the polygon test's room exactly, also within 3 cm of an edge
        assert [ans.labels[i] for i in ans.index[inside]] == want
        assert np.all(ans.source[inside] == SOURCE_LAYOUT)
        assert np.all(ans.confidence[inside] >= 0.5) and np.all(ans.confidence[inside] <= 1)
    # a room's middle is surer than its edge
    c = layout.regions[0].polygon.mean(axis=0)
    edge = layout.regions[0].polygon[0] * 0.999 + c * 0.001
    conf = loc.locate(np.array([[*c, 1.0], [*edge, 1.0]])).confidence
    assert conf[0] > 0.99 and conf[1] < conf[0]


def test_outside_is_an_answer_with_its_reason(small_scene: Scene, layout: RegionLayout) -> None:
    loc = small_scene.region_locator()
    c = layout.regions[0].polygon.mean(axis=0)
    lo = np.min([r.polygon.min(0) for r in layout.regions], 0)
    pts = np.array(
        [
            [*c, loc.floor - 0.5],
            [*c, loc.ceiling + 0.5],
            [lo[0] - 3.0, c[1], 1.0],
            [*c, 1.0],
        ]
    )
    ans = loc.locate(pts)
    assert ans.reason == [BELOW_FLOOR, ABOVE_CEILING, BEYOND_SCAN, None]
    assert ans.label[:3] == [None, None, None] and ans.label[3] == layout.regions[0].label
    assert np.all(ans.index[:3] == -1) and np.all(ans.confidence[:3] == 0)
    assert np.all(ans.probabilities[:3] == 0)


def test_in_a_wall_outside_every_room(small_scene: Scene, layout: RegionLayout) -> None:
    """With one room left out of the layout, its occupied cells farther than ``reach`` from
    the other rooms are "in a wall", its free ones "outside every room"."""
    gone = layout.regions[0]
    rest = RegionLayout([r for r in layout.regions if r.id != gone.id])
    loc = RegionLocator(small_scene.query, rest, small_scene.occupancy)
    occ = small_scene.occupancy
    assert occ is not None
    iy, ix = np.nonzero(occ.cells == OCCUPIED)
    xy = occ.cell_to_world(np.stack([ix, iy], axis=1))
    mine = RegionLayout([gone]).region_of(xy) >= 0
    xy = xy[mine]
    ans = loc.locate(np.concatenate([xy, np.full((len(xy), 1), 1.0)], axis=1))
    far = np.array([r is not None for r in ans.reason])
    assert far.any()
    assert {ans.reason[i] for i in np.flatnonzero(far)} == {IN_WALL}
    assert np.all(ans.index[far] == -1)
    # near the other rooms (within reach): the field answers
    assert np.all(ans.source[~far] == SOURCE_FIELD)


def test_without_a_layout_the_field_answers(small_scene: Scene) -> None:
    loc = RegionLocator(small_scene.query, None)
    pts = small_scene.query.index.points[::97][:200].astype(np.float64)
    ans = loc.locate(pts)
    field = small_scene.query.regions(pts)
    assert np.array_equal(ans.index, field.index)
    assert np.all(ans.source == SOURCE_FIELD)
    beyond = loc.locate(np.array([[loc.hi[0] + 2.0, loc.hi[1], 1.0]]))
    assert beyond.reason == [BEYOND_SCAN]


def test_an_edited_label_is_answered_at_once(small_scene: Scene, layout: RegionLayout) -> None:
    first = layout.regions[0]
    edited = RegionLayout(
        [
            Region(first.id, "reading room", first.polygon, first.z_min, first.z_max),
            *layout.regions[1:],
        ]
    )
    loc = RegionLocator(small_scene.query, edited, small_scene.occupancy)
    assert loc.labels[: len(small_scene.query.region_labels)] == small_scene.query.region_labels
    c = first.polygon.mean(axis=0)
    ans = loc.locate(np.array([[*c, 1.0]]))
    assert ans.label == ["reading room"]
    assert ans.probabilities.shape == (1, len(loc.labels))
