"""Office floors of 12 / 20 / 40 rooms from the synthetic generator (issue 27), and the default
apartments unchanged by them."""

from __future__ import annotations

import hashlib
import json
from collections import Counter
from pathlib import Path

import pytest

from topofield.cli import main
from topofield.scan.formats import read_native
from topofield.scan.synthetic import ROOM_TYPES, SyntheticConfig, generate_apartment


def _digest(config: SyntheticConfig) -> str:
    apt = generate_apartment(config)
    doc = {
        "rooms": [[r.label, list(r.rect)] for r in apt.rooms],
        "doors": [[list(d.rooms), list(d.center), d.width] for d in apt.doors],
        "objects": [[o.label, o.room_id] for o in apt.objects],
    }
    return hashlib.sha256(json.dumps(doc).encode()).hexdigest()


def test_default_apartments_are_as_they_were() -> None:
    # digests of the default apartments' plans and furniture as drawn before office floors
    # (main at dd48407): the room count's new range must not move a default apartment
    assert _digest(SyntheticConfig(seed=0)) == (
        "4f8dc0edf8b063b36f22576078221760566a2c892dac831c95eebd4a5dcb9cdc"
    )
    assert _digest(SyntheticConfig(seed=5)) == (
        "448940032a0f1f2e24fd9fd79a0ba02d48e65c78ceffac11a9122e9cd8c9f949"
    )


@pytest.mark.parametrize("rooms", [12, 20, 40])
def test_office_floors_have_every_room_connected(rooms: int) -> None:
    for seed in (0, 1):
        config = SyntheticConfig(seed=seed, rooms=rooms)
        apt = generate_apartment(config)
        assert len(apt.rooms) == rooms
        labels = Counter(r.label for r in apt.rooms)
        assert set(labels) == set(ROOM_TYPES)  # every type once, the rest offices
        assert labels["office"] == rooms - len(ROOM_TYPES) + 1
        lo, hi = config.area_range()
        assert (lo, hi) == (rooms * 12.0, rooms * 16.0)
        total = sum(r.area for r in apt.rooms)
        assert lo - 1.0 <= total <= hi + 1.0
        seen, stack = {0}, [0]
        while stack:
            for _, other in apt.neighbours(stack.pop()):
                if other not in seen:
                    seen.add(other)
                    stack.append(other)
        assert seen == {r.id for r in apt.rooms}


def test_room_count_limits_and_an_explicit_area() -> None:
    with pytest.raises(ValueError, match=r"4\.\.40"):
        SyntheticConfig(rooms=41)
    assert SyntheticConfig(rooms=8).area_range() == (60.0, 120.0)
    assert SyntheticConfig(rooms=12, total_area=(100.0, 300.0)).area_range() == (100.0, 300.0)
    duplicated = generate_apartment(SyntheticConfig(seed=2, rooms=12, duplicate_rooms=4))
    labels = Counter(r.label for r in duplicated.rooms)
    assert labels["bedroom"] == labels["bathroom"] == labels["kitchen"] == 2
    assert labels["office"] == 2


def test_scan_synth_makes_a_20_room_floor(tmp_path: Path) -> None:
    out = tmp_path / "office"
    argv = ["scan", "synth", str(out), "--rooms", "20", "--frames", "40"]
    assert main([*argv, "--width", "48", "--height", "36", "--seed", "3"]) == 0
    scan = read_native(out)
    assert len(scan) == 40 and scan.regions is not None and len(scan.regions) == 20
    assert sum(r.label == "office" for r in scan.regions) == 13
