"""``topofield scan slice``: a stretch of a walk as a scan of its own (the new frames that
``topofield update`` folds in)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from topofield.cli import main
from topofield.errors import InputError
from topofield.scan.formats.native import read_native
from topofield.scan.slice import parse_frame_range, slice_frames


def test_two_slices_are_the_whole_walk(tiny_scan_dir: Path, tmp_path: Path) -> None:
    whole = read_native(tiny_scan_dir)
    n = len(whole)
    cut = n // 2 + 1
    assert (
        main(["scan", "slice", str(tiny_scan_dir), str(tmp_path / "a"), "--frames", f":{cut}"]) == 0
    )
    assert (
        main(["scan", "slice", str(tiny_scan_dir), str(tmp_path / "b"), "--frames", f"{cut}:"]) == 0
    )
    first, rest = read_native(tmp_path / "a"), read_native(tmp_path / "b")
    assert (len(first), len(rest)) == (cut, n - cut)
    frames = [first[i] for i in range(len(first))] + [rest[i] for i in range(len(rest))]
    for i, frame in enumerate(frames):
        ref = whole[i]
        assert frame.name == ref.name
        np.testing.assert_array_equal(frame.pose, ref.pose)
        np.testing.assert_array_equal(frame.depth, ref.depth)
        np.testing.assert_array_equal(frame.rgb, ref.rgb)
    # the layout and the intrinsics travel with each part
    assert first.regions is not None and whole.regions is not None
    assert [(r.id, r.label) for r in first.regions.regions] == [
        (r.id, r.label) for r in whole.regions.regions
    ]
    assert first.intrinsics[0] == whole.intrinsics[0]
    # the images are not all copied into the slice: only its own frames are there
    assert len(list((tmp_path / "a" / "depth").iterdir())) == cut


def test_negative_and_open_ranges() -> None:
    assert parse_frame_range("75:") == (75, None)
    assert parse_frame_range(":-20") == (None, -20)
    assert parse_frame_range("3:9") == (3, 9)
    for bad in ("12", "a:b", "1.5:3"):
        with pytest.raises(InputError):
            parse_frame_range(bad)


def test_empty_range_or_existing_out_is_one_clear_error(
    tiny_scan_dir: Path, tmp_path: Path
) -> None:
    with pytest.raises(InputError, match="hold no frame"):
        slice_frames(tiny_scan_dir, tmp_path / "none", 500, None)
    assert not (tmp_path / "none").exists()
    (tmp_path / "taken").mkdir()
    with pytest.raises(InputError, match="exists"):
        slice_frames(tiny_scan_dir, tmp_path / "taken", 0, 4)
    with pytest.raises(InputError, match="not a native scan"):
        slice_frames(tmp_path / "taken", tmp_path / "x", 0, 4)
    # through the CLI: a data mistake, reported without a traceback
    assert main(["scan", "slice", str(tiny_scan_dir), str(tmp_path / "y"), "--frames", "500:"]) != 0
    assert not (tmp_path / "y").exists()
