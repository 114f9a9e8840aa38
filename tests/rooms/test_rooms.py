"""Rooms from geometry and their names, measured against the synthetic apartments' drawn
layouts (per-room IoU after a Hungarian matching, rooms found, names), plus the edge cases:
toy grids (a door, no door, a wide opening, one room, no free space) and the file format."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from topofield.errors import InputError
from topofield.evaluation.rooms import evaluate_layout
from topofield.rooms import LayoutConfig, NamingConfig, propose_regions
from topofield.rooms.segment import SegmentConfig, mask_outline, segment_rooms
from topofield.scan import open_scan
from topofield.scan.occupancy import FREE, OCCUPIED, UNKNOWN, OccupancyGrid
from topofield.scan.regions import RegionLayout

HELD_OUT = {
    # seeds no threshold of the segmentation was chosen on: (seed, rooms, frames, w, h)
    "five": (41, 5, 56, 128, 96),
}


@pytest.fixture(scope="module")
def apartments(small_scan_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    from topofield.scan.synthetic import SyntheticConfig, write_synthetic_scan

    out = {"small": small_scan_dir}
    for name, (seed, rooms, frames, w, h) in HELD_OUT.items():
        out[name] = write_synthetic_scan(
            tmp_path_factory.mktemp("layout") / name,
            SyntheticConfig(seed=seed, rooms=rooms, frames=frames, width=w, height=h),
        )
    return out


@pytest.fixture(scope="module")
def proposals(apartments: dict[str, Path]) -> dict[str, tuple]:
    """Each apartment's proposal (names from the annotated objects and the sentence encoder)
    and its drawn layout."""
    from topofield.perception import get_detector, get_text_encoder

    text = get_text_encoder("sbert")
    out = {}
    for name, path in apartments.items():
        scan = open_scan(path)
        truth = scan.regions
        detector = get_detector("annotations", min_score=0.6)
        out[name] = (propose_regions(scan, text=text, detector=detector), truth)
    return out


@pytest.mark.parametrize("name", ["small", *HELD_OUT])
def test_rooms_match_the_drawn_layout(proposals: dict[str, tuple], name: str) -> None:
    proposal, truth = proposals[name]
    ev = evaluate_layout(proposal.layout, truth)
    assert ev["matched"] == len(truth), ev
    assert ev["extra"] <= 1, ev
    assert ev["mean_iou"] >= 0.8 and ev["worst_iou"] >= 0.6, ev
    # each room's polygon is simple enough to edit by hand
    assert all(len(r.polygon) <= 40 for r in proposal.layout)


@pytest.mark.parametrize("name", ["small", *HELD_OUT])
def test_surface_points_keep_their_room(
    proposals: dict[str, tuple], apartments: dict[str, Path], name: str
) -> None:
    """Issue 25: the served answer inside a proposed polygon is its room, so the polygons must
    hold the surfaces too, walls included (most surface points lie on a wall's face, 0.05 m
    from the wall line the drawn rooms split at)."""
    from topofield.evaluation.metrics import held_out_points

    proposal, truth = proposals[name]
    scan = open_scan(apartments[name])
    pts, rid, _ = held_out_points(scan, list(range(0, len(scan), 4)))
    ev = evaluate_layout(proposal.layout, truth)
    to_true = {p["proposed"]: p["true"] for p in ev["pairs"]}
    got = np.array([to_true.get(int(r), -1) for r in proposal.layout.region_of(pts)])
    assert (got == rid).mean() >= 0.94, (got == rid).mean()  # 0.90 / 0.88 at simplify 0.08


@pytest.mark.parametrize("name", ["small", *HELD_OUT])
def test_names_from_objects(proposals: dict[str, tuple], name: str) -> None:
    proposal, truth = proposals[name]
    ev = evaluate_layout(proposal.layout, truth)
    assert ev["name_accuracy"] >= 0.75, ev["pairs"]
    for region, room in zip(proposal.layout, proposal.names, strict=True):
        assert region.label == room.label
        assert region.name_method in ("objects", "none")
        assert 0.0 <= (region.name_confidence or 0.0) <= 1.0
        if room.method == "objects":
            assert room.objects and room.scores and region.label in room.scores


def test_proposal_round_trips_through_regions_json(
    proposals: dict[str, tuple], tmp_path: Path
) -> None:
    """The proposal is an ordinary regions.json (plus optional keys); an edited file (a room
    renamed by hand, the extra keys dropped as an older file has none) loads again."""
    proposal, _ = proposals["small"]
    path = tmp_path / "regions.json"
    proposal.layout.save(path)
    back = RegionLayout.load(path)
    assert back.labels == proposal.layout.labels and back.meta["proposed"] is True
    assert [r.name_method for r in back] == [r.name_method for r in proposal.layout]
    data = json.loads(path.read_text())
    data.pop("meta")
    for r in data["regions"]:
        r.pop("name_method"), r.pop("name_confidence")
    data["regions"][0]["label"] = "studio"
    path.write_text(json.dumps(data))
    edited = RegionLayout.load(path)
    assert edited.labels[0] == "studio" and edited.regions[0].name_method is None
    np.testing.assert_allclose(edited.regions[1].polygon, proposal.layout.regions[1].polygon)


def test_names_fall_back_to_room_numbers(apartments: dict[str, Path]) -> None:
    """Without a detector or a text-capable image encoder a room keeps ``room N`` (method
    ``none``); the room-type vocabulary is the caller's."""
    scan = open_scan(apartments["small"])
    proposal = propose_regions(scan)
    assert [r.label for r in proposal.layout] == [
        f"room {i + 1}" for i in range(len(proposal.layout))
    ]
    assert {r.name_method for r in proposal.layout} == {"none"}
    with pytest.raises(ValueError, match="repeat"):
        NamingConfig(room_types=("kitchen", "kitchen"))
    with pytest.raises(ValueError, match="region source"):
        LayoutConfig(source="drawn")


# --- toy grids ------------------------------------------------------------------------------


def _grid(
    width_m: float,
    height_m: float,
    walls: list[tuple[float, float, float, float]],
    res: float = 0.05,
) -> OccupancyGrid:
    """Free inside [0, w] x [0, h] with 0.1 m outer walls and the given wall boxes."""
    origin = (-0.3, -0.3)
    w, h = int((width_m + 0.6) / res), int((height_m + 0.6) / res)
    ys, xs = np.mgrid[0:h, 0:w]
    x, y = origin[0] + (xs + 0.5) * res, origin[1] + (ys + 0.5) * res
    cells = np.full((h, w), UNKNOWN, np.uint8)
    inside = (x > -0.05) & (x < width_m + 0.05) & (y > -0.05) & (y < height_m + 0.05)
    cells[inside] = FREE
    ring = inside & ((x < 0.05) | (x > width_m - 0.05) | (y < 0.05) | (y > height_m - 0.05))
    cells[ring] = OCCUPIED
    for x0, y0, x1, y1 in walls:
        cells[(x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)] = OCCUPIED
    return OccupancyGrid(cells, res, origin)


def _two_rooms(door: float | None) -> OccupancyGrid:
    """Rooms x 0-4 and 4-8 (y 0-3); a wall at x = 4 with an opening of ``door`` metres."""
    if door is None:
        return _grid(8, 3, [(3.95, 0, 4.05, 3)])
    lo, hi = 1.5 - door / 2, 1.5 + door / 2
    return _grid(8, 3, [(3.95, 0, 4.05, lo), (3.95, hi, 4.05, 3)])


@pytest.mark.parametrize(
    "door",
    [0.9, None, 1.5, 2.5],
    ids=["door", "no door", "double door", "open-plan opening"],
)
def test_toy_rooms(door: float | None) -> None:
    """Two rooms side by side stay two rooms whatever the gap in the wall between them: a
    door, a double door (wider than ``door_width``: the rooms' cores meet through it, which
    merged them before issue 25) and an open-plan opening with a stub of wall either side."""
    seg = segment_rooms(_two_rooms(door))
    assert len(seg.layout) == 2
    truth = RegionLayout.from_boxes([("a", 0, 0, 4, 3), ("b", 4, 0, 8, 3)])
    ev = evaluate_layout(seg.layout, truth)
    assert ev["worst_iou"] >= 0.9, ev
    assert len(seg.doors) == (1 if door else 0)
    if door:
        a, b, (dx, dy) = seg.doors[0]
        assert {a, b} == {0, 1} and abs(dx - 4) < 0.2 and abs(dy - 1.5) < 0.3


def test_wide_opening_without_a_jamb_across_is_one_room() -> None:
    """A wall from one side only (nothing on its line across the 2.5 m opening) is no doorway:
    the two halves touch along more than ``max_door_width`` of free space and are one room."""
    seg = segment_rooms(_grid(8, 3, [(3.95, 0, 4.05, 0.5)]))
    assert len(seg.layout) == 1
    assert abs(seg.layout.regions[0].area - 8.1 * 3.1) < 0.3  # to the outer walls' faces


def test_same_type_rooms_behind_a_door_by_a_corner_stay_two() -> None:
    """Issue 27 item 1 / issue 25: two bedrooms of one size share a wall whose double door
    sits by the corner (a 0.1 m stub of wall), and the wall was seen from both faces only (its
    inside unseen): still two rooms, the cut on the wall's line."""
    g = _grid(4, 7, [(0, 3.45, 4, 3.55)])
    x = g.origin[0] + (np.arange(g.shape[1]) + 0.5) * g.resolution
    y = g.origin[1] + (np.arange(g.shape[0]) + 0.5) * g.resolution
    cells = g.cells.copy()
    door = (x > 0.15) & (x < 1.65)
    cells[np.ix_((y > 3.45) & (y < 3.55), door)] = FREE
    inside = (y > 3.48) & (y < 3.52)
    cells[np.ix_(inside, (x > 1.7) & (x < 3.9))] = UNKNOWN  # the wall's core, never seen
    seg = segment_rooms(OccupancyGrid(cells, g.resolution, g.origin))
    truth = RegionLayout.from_boxes([("bedroom", 0, 0, 4, 3.5), ("bedroom", 0, 3.5, 4, 7)])
    ev = evaluate_layout(seg.layout, truth)
    assert len(seg.layout) == 2 and ev["worst_iou"] >= 0.9, ev
    assert len(seg.doors) == 1 and abs(seg.doors[0][2][1] - 3.5) < 0.1


def _cells_where(
    g: OccupancyGrid, value: int, boxes: list[tuple[float, float, float, float]]
) -> OccupancyGrid:
    """``g`` with the cells whose centres lie in each (x0, y0, x1, y1) box set to ``value``."""
    x = g.origin[0] + (np.arange(g.shape[1]) + 0.5) * g.resolution
    y = g.origin[1] + (np.arange(g.shape[0]) + 0.5) * g.resolution
    cells = g.cells.copy()
    for x0, y0, x1, y1 in boxes:
        cells[np.ix_((y > y0) & (y < y1), (x > x0) & (x < x1))] = value
    return OccupancyGrid(cells, g.resolution, g.origin)


def test_a_weakly_seen_wall_parts_two_rooms() -> None:
    """Seed 9742's laundry room (issue 25): a narrow room (1 m wide, too narrow for a core)
    beside a big one, the doorless wall between them unseen for 0.3 m where a wardrobe stands
    against it (its end is thick: no jamb). No door is that narrow: the gap is wall, and the
    narrow room stays a room of its own (it was flooded from its neighbour's core before)."""
    g = _grid(5.1, 3, [(3.95, 0, 4.05, 3), (4.05, 0.7, 4.4, 1.7)])
    g = _cells_where(g, UNKNOWN, [(3.9, 0.4, 4.1, 0.7)])
    seg = segment_rooms(g)
    truth = RegionLayout.from_boxes([("bedroom", 0, 0, 4, 3), ("laundry room", 4, 0, 5.1, 3)])
    ev = evaluate_layout(seg.layout, truth)
    assert len(seg.layout) == 2 and ev["worst_iou"] >= 0.8, ev  # the wardrobe splits
    assert seg.doors == []  # the hidden wall is no door


@pytest.mark.parametrize("stub", ["one face each", "in pieces"])
def test_an_opening_whose_stubs_were_barely_seen_parts_two_rooms(stub: str) -> None:
    """Seeds 9741 / 9743 hard-robot (issue 25): an open-plan opening (2.5 m) between two
    rooms, with a stub of wall either side that the camera saw on one face each (in
    neighbouring cells across the wall line), or in pieces along the line: still two rooms
    with one doorway between them (one room before)."""
    g = _grid(8, 3, [])
    if stub == "one face each":
        g = _cells_where(g, OCCUPIED, [(3.95, 0, 4.0, 0.3), (4.0, 2.7, 4.05, 3)])
    else:
        g = _cells_where(g, OCCUPIED, [(3.95, 0, 4.05, 0.3), (3.95, 2.75, 4.05, 2.85)])
        g = _cells_where(g, OCCUPIED, [(3.95, 2.9, 4.05, 3)])
    seg = segment_rooms(g)
    truth = RegionLayout.from_boxes([("kitchen", 0, 0, 4, 3), ("living room", 4, 0, 8, 3)])
    ev = evaluate_layout(seg.layout, truth)
    assert len(seg.layout) == 2 and ev["worst_iou"] >= 0.9, ev
    assert len(seg.doors) == 1 and abs(seg.doors[0][2][0] - 4) < 0.1, seg.doors


def test_an_open_plan_opening_by_an_outer_wall_parts_two_rooms() -> None:
    """Seed 9745 (issue 25; 12-room hard 9741 too): an open-plan opening (3.2 m) whose stub
    of wall by the outer wall is one cell beyond it, the outer wall seen on its inner face
    only. The stub faces a wall (2.7 m of it) across the opening: a jamb, so two rooms with
    one doorway (one room before: the stub was shorter than ``min_wall_run``)."""
    g = _grid(6, 6, [(0, 2.92, 6, 3.06)])
    g = _cells_where(g, UNKNOWN, [(-0.05, 0, 0, 6)])  # the outer wall's outer face
    g = _cells_where(g, FREE, [(0.1, 2.9, 3.3, 3.1)])
    seg = segment_rooms(g)
    truth = RegionLayout.from_boxes([("kitchen", 0, 0, 6, 3), ("living room", 0, 3, 6, 6)])
    ev = evaluate_layout(seg.layout, truth)
    assert len(seg.layout) == 2 and ev["worst_iou"] >= 0.9, ev
    assert len(seg.doors) == 1 and abs(seg.doors[0][2][1] - 3) < 0.1, seg.doors


def test_a_wall_seen_in_pieces_is_wall_not_doors() -> None:
    """A wall between two rooms seen with breaks of one cell along it (every 0.5 m) and a
    door in it: two rooms, one door (each break was a doorway of its own before)."""
    g = _cells_where(_two_rooms(0.9), FREE, [(3.9, y, 4.1, y + 0.05) for y in (0.3, 0.8, 2.2, 2.7)])
    seg = segment_rooms(g)
    truth = RegionLayout.from_boxes([("a", 0, 0, 4, 3), ("b", 4, 0, 8, 3)])
    ev = evaluate_layout(seg.layout, truth)
    assert len(seg.layout) == 2 and ev["worst_iou"] >= 0.9, ev
    assert len(seg.doors) == 1 and abs(seg.doors[0][2][1] - 1.5) < 0.3, seg.doors


@pytest.mark.parametrize(
    "furniture",
    [
        [(1.0, 1.3, 2.0, 1.7), (2.4, 1.3, 3.4, 1.7)],
        [(2.2, 0.05, 2.25, 1.0), (2.15, 2.0, 2.3, 2.15)],
        [(2.2, 0.05, 2.25, 0.25), (2.15, 2.9, 2.2, 2.95)],
    ],
    ids=["wardrobes in a row", "a shelf in line with a pillar", "a stray cell by a wall"],
)
def test_furniture_in_line_does_not_split_a_room(
    furniture: list[tuple[float, float, float, float]],
) -> None:
    """Pieces of furniture on one line are no wall across the room: two wardrobes 0.4 m apart
    (the gap between them closed, as narrower than a door, but nothing is parted by it); a
    thin shelf and a pillar on its line (the pillar is as long as it is thick: no jamb, so no
    doorway from the shelf to it, which left a door-wide passage and two rooms); a shelf
    against a wall and a stray occupied cell beside the opposite wall (a one-cell jamb). One
    room, no door."""
    seg = segment_rooms(_grid(4.5, 3, furniture))
    assert len(seg.layout) == 1 and not seg.doors, seg.doors
    assert seg.layout.regions[0].area > 4.6 * 3.1 - 1.0


def test_a_box_by_a_wall_in_line_with_a_shelf_is_no_stub() -> None:
    """Seeds 9745 / 9746: a box one cell deep against a wall seen on its inner face only looks
    like the stub of the open-plan test above, and a short shelf across the room lies on its
    line; but the box faces no wall (the shelf is 0.15 m long), so it is no jamb and the room
    is not cut in two (it was, with a door-wide passage left beside the shelf)."""
    g = _grid(4.0, 3, [(0.05, 1.45, 0.1, 1.6), (3.0, 1.5, 3.15, 1.55)])
    seg = segment_rooms(_cells_where(g, UNKNOWN, [(-0.05, 0, 0, 3)]))
    assert len(seg.layout) == 1 and not seg.doors, seg.doors


def test_three_offices_in_a_column_stay_three() -> None:
    """Issue 27 item 1: rooms of one type in a row ("three offices in a column became one
    vertex over two of them"), each behind a plain door from the next: three rooms, two
    doors, each in its wall."""
    g = _grid(4, 9, [(0, 2.95, 1.0, 3.05), (1.9, 2.95, 4, 3.05), (0, 5.95, 2.6, 6.05)])
    g = _cells_where(g, OCCUPIED, [(3.5, 5.95, 4, 6.05)])
    seg = segment_rooms(g)
    truth = RegionLayout.from_boxes(
        [("office", 0, 0, 4, 3), ("office", 0, 3, 4, 6), ("office", 0, 6, 4, 9)]
    )
    ev = evaluate_layout(seg.layout, truth)
    assert len(seg.layout) == 3 and ev["worst_iou"] >= 0.9, ev
    assert sorted(round(d[2][1]) for d in seg.doors) == [3, 6], seg.doors


def test_an_l_shaped_room_is_not_cut_at_its_corner() -> None:
    """An L (a solid block in one corner) has wall ends on lines across the room, but they are
    corners of a block, not jambs: one room."""
    seg = segment_rooms(_grid(6, 4, [(4, 2.5, 6, 4)]))
    assert len(seg.layout) == 1 and not seg.doors
    # the L's floor, the polygon reaching at most 0.2 m into the block
    assert 6.1 * 4.1 - 2 * 1.5 - 0.1 < seg.layout.regions[0].area < 6.1 * 4.1 - 1.8 * 1.3 + 0.1


def test_a_room_seen_only_through_its_door_is_whole() -> None:
    """Seed 9501's badly cut bedroom (issue 25): the camera never entered room b, it only
    looked in through the door, so b is a cone of seen floor reaching its far wall, and its
    side walls are seen only where the cone meets them. Its polygon still covers the room (the
    unseen floor enclosed between what was seen, walls not crossed), and stops at its walls."""
    g = _two_rooms(0.9)
    x = g.origin[0] + (np.arange(g.shape[1]) + 0.5) * g.resolution
    y = g.origin[1] + (np.arange(g.shape[0]) + 0.5) * g.resolution
    xx, yy = np.meshgrid(x, y)
    cells = g.cells.copy()
    cone = np.abs(yy - 1.5) < 0.45 + 0.3 * np.clip(xx - 4.05, 0, None)
    cells[(xx > 4.05) & ~cone] = UNKNOWN  # room b and its walls, except what the cone saw
    seg = segment_rooms(OccupancyGrid(cells, g.resolution, g.origin))
    truth = RegionLayout.from_boxes([("a", 0, 0, 4, 3), ("b", 4, 0, 8, 3)])
    ev = evaluate_layout(seg.layout, truth)
    assert len(seg.layout) == 2 and ev["worst_iou"] >= 0.9, ev  # 0.68 before: the cone only
    for region in seg.layout:  # nothing beyond the walls (outside is an answer)
        lo, hi = region.bounds
        assert lo[0] > -0.1 and lo[1] > -0.1 and hi[0] < 8.1 and hi[1] < 3.1, region.bounds


def test_one_room_and_no_free_space() -> None:
    seg = segment_rooms(_grid(4, 3, []))
    assert len(seg.layout) == 1 and abs(seg.layout.regions[0].area - 4.1 * 3.1) < 0.3
    # a rectangle's outline is its four corners
    assert len(seg.layout.regions[0].polygon) == 4
    blocked = OccupancyGrid(np.full((40, 40), OCCUPIED, np.uint8), 0.05, (0.0, 0.0))
    with pytest.raises(InputError, match="no free space"):
        segment_rooms(blocked)
    tiny = _grid(1.0, 1.0, [])
    with pytest.raises(InputError, match="no free space"):
        segment_rooms(tiny, SegmentConfig(min_room_area=2.0))


def test_mask_outline_traces_an_l_shape() -> None:
    mask = np.zeros((10, 10), bool)
    mask[1:9, 1:4] = True
    mask[1:4, 1:9] = True
    poly = mask_outline(mask, (0.0, 0.0), 1.0)
    assert poly is not None and len(poly) == 6
    from topofield.scan.regions import Region

    area = Region(0, "l", poly).area
    assert area == pytest.approx(mask.sum())


def test_cli_scan_regions_then_build_with_the_edited_file(
    small_scan_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``topofield scan regions SCAN --png`` on a scan without a layout writes the proposal and
    its picture; the file is what ``build --regions`` takes."""
    from topofield.cli import main

    bare = tmp_path / "bare"
    shutil.copytree(small_scan_dir, bare)
    (bare / "regions.json").unlink()
    png = tmp_path / "rooms.png"
    assert (
        main(
            [
                "scan",
                "regions",
                str(bare),
                "--png",
                str(png),
                "--room-types",
                "kitchen,bathroom,bedroom,living room",
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "proposed" in out and png.stat().st_size > 1000
    proposed = RegionLayout.load(bare / "regions.proposed.json")
    assert set(proposed.labels) <= {"kitchen", "bathroom", "bedroom", "living room"} | {
        f"room {i}" for i in range(1, 10)
    }
    types = tmp_path / "types.txt"
    types.write_bytes(b"\xff\xfe\x00")
    assert main(["scan", "regions", str(bare), "--room-types", str(types)]) == 2
    assert "room types" in capsys.readouterr().err
