"""A scan without its answers, end to end: ``scan withhold`` leaves frames, poses and intrinsics;
a build of the copy finds rooms (from the depth), names and objects (``geometric``) itself;
``eval --truth`` measures it against the original: the layout block, the class-agnostic object
block and the other figures after the room matching."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from topofield.errors import InputError
from topofield.evaluation.rooms import evaluate_layout, relabel_truth
from topofield.scan import open_scan
from topofield.scan.regions import RegionLayout
from topofield.scan.withhold import withhold_answers


def test_the_copy_keeps_only_frames_poses_and_intrinsics(
    small_scan_dir: Path, tmp_path: Path
) -> None:
    bare = withhold_answers(small_scan_dir, tmp_path / "bare", ("regions", "instances"))
    names = {p.name for p in bare.iterdir()}
    assert names == {"scan.json", "poses.txt", "rgb", "depth"}
    scan, orig = open_scan(bare), open_scan(small_scan_dir)
    assert scan.regions is None and len(scan.instance_table) == 0
    assert len(scan) == len(orig)
    frame = next(iter(scan.frames([3])))
    assert frame.instances is None
    assert (frame.depth == next(iter(orig.frames([3]))).depth).all()
    # only the regions: the masks stay
    masks = withhold_answers(small_scan_dir, tmp_path / "masks", ["regions"])
    assert (masks / "instances").is_dir() and not (masks / "regions.json").exists()
    assert not (masks / "entrances.json").exists()  # the map's ground truth never travels


def test_withhold_refuses_what_it_cannot_do(small_scan_dir: Path, tmp_path: Path) -> None:
    with pytest.raises(InputError, match="cannot withhold poses"):
        withhold_answers(small_scan_dir, tmp_path / "a", ["poses"])
    with pytest.raises(InputError, match="not a native scan"):
        withhold_answers(tmp_path, tmp_path / "b")
    (tmp_path / "taken").mkdir()
    with pytest.raises(InputError, match="exists"):
        withhold_answers(small_scan_dir, tmp_path / "taken")
    assert not any(p.name.endswith(".partial") for p in tmp_path.iterdir())


def test_relabel_truth_renames_matched_rooms_only(small_scan_dir: Path) -> None:
    truth = open_scan(small_scan_dir).regions
    assert truth is not None
    ids = truth.ids
    # the proposal: the same rooms, the first two names swapped, the last room left out
    swapped = {ids[0]: truth[ids[1]].label, ids[1]: truth[ids[0]].label}
    regions = [r for r in truth if r.id != ids[-1]]
    import dataclasses

    proposed = RegionLayout(
        [dataclasses.replace(r, label=swapped.get(r.id, r.label)) for r in regions]
    )
    ev = evaluate_layout(proposed, truth)
    assert ev["matched"] == len(ids) - 1 and ev["missed"] == 1
    assert ev["name_accuracy"] == pytest.approx((len(ids) - 3) / (len(ids) - 1), abs=1e-4)
    relabeled = relabel_truth(truth, proposed, ev["pairs"])
    assert relabeled.ids == ids
    assert [relabeled[i].label for i in ids] == [
        *(swapped.get(i, truth[i].label) for i in ids[:-1]),
        truth[ids[-1]].label,
    ]


def test_build_without_answers_then_eval_against_the_truth(
    small_scan_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from topofield.cli import main

    bare = tmp_path / "bare"
    assert main(["scan", "withhold", str(small_scan_dir), str(bare)]) == 0
    assert "--truth" in capsys.readouterr().out
    store = str(tmp_path / "store")
    args = ["build", str(bare), "--scene-id", "bare", "--store", store, "--quiet"]
    assert main([*args, "--max-seconds", "8"]) == 0
    out = capsys.readouterr().out
    assert "detector geometric" in out and "proposed" in out
    # the copy has no ground truth: eval says what it can (nothing about rooms or objects)
    assert main(["eval", "bare", "--store", store, "--json"]) == 0
    alone = json.loads(capsys.readouterr().out)
    assert "layout" not in alone and "objects" not in alone and "topomap" not in alone
    assert main(["eval", "bare", "--store", store, "--json", "--truth", str(small_scan_dir)]) == 0
    ev = json.loads(capsys.readouterr().out)
    lay = ev["layout"]
    assert lay["rooms_true"] == 4 and lay["matched"] >= 3 and lay["extra"] <= 1, lay
    assert lay["mean_iou"] >= 0.6, lay
    assert ev["region_points"] > 1000
    accuracy = ev["region_accuracy"]  # after the matching: proposed names on the true rooms
    assert ev["objects"]["objects"] > 0 and ev["objects"]["boxes"] > 0
    assert 0.0 <= ev["objects"]["recall"] <= 1.0
    assert {"entrance_recall", "plan_success_rate"} <= set(ev["topomap"])
    # the table says it was measured after the matching
    assert main(["eval", "bare", "--store", store, "--truth", str(small_scan_dir)]) == 0
    table = capsys.readouterr().out
    assert "Rooms proposed from the depth" in table and "class-agnostic" in table
    # a truth that is another scan is refused
    other = tmp_path / "other"
    from topofield.scan.synthetic import SyntheticConfig, write_synthetic_scan

    write_synthetic_scan(other, SyntheticConfig(seed=3, rooms=4, frames=12, width=64, height=48))
    assert main(["eval", "bare", "--store", store, "--truth", str(other)]) == 2
    assert "frames" in capsys.readouterr().err
    # a floor the field must reach: twice the 1 in 4 of guessing among the four rooms (0.89
    # measured on an idle 2-core machine). The build has a time budget, so a heavily loaded
    # machine trains fewer steps (0.27 was seen with five other jobs on the two cores): the
    # budget is 8 s, twice what the field needs here.
    assert accuracy >= 0.5, ev.get("per_region")
