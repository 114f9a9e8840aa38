"""The targets' budget (issue 27 item 4): a stratified reservoir per region and per object."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from topofield.perception import get_detector, get_image_encoder, get_text_encoder
from topofield.scan.formats import read_native
from topofield.scan.synthetic import SyntheticConfig
from topofield.targets import TargetConfig
from topofield.targets.budget import SampleReservoir, water_level
from topofield.targets.build import Encoders, build_targets


@pytest.fixture(scope="module")
def encoders() -> Encoders:
    text = get_text_encoder("sbert")
    return Encoders(
        text=text,
        image=get_image_encoder("appearance"),
        region_text=text,
        detector=get_detector("annotations", min_score=0.3),
    )


def test_water_level_is_the_max_min_fair_cut() -> None:
    assert water_level(np.array([1, 5, 10]), 9) == 4  # 1 + 4 + 4
    assert water_level(np.array([1, 5, 10]), 15) == 9  # 1 + 5 + 9
    assert water_level(np.array([1, 5, 10]), 16) is None  # everything fits
    assert water_level(np.array([7, 7]), 0) == 0
    rng = np.random.default_rng(3)
    for _ in range(50):
        counts = rng.integers(0, 500, rng.integers(1, 12))
        budget = int(rng.integers(0, counts.sum() + 1))
        q = water_level(counts, budget)
        if q is None:
            assert counts.sum() <= budget
            continue
        assert np.minimum(counts, q).sum() <= budget < np.minimum(counts, q + 1).sum()


def _stream(
    chunks: list[tuple[np.ndarray, np.ndarray]], budget: int, floor: int, compact_always: bool
) -> tuple[np.ndarray, SampleReservoir]:
    """The ids of the samples a reservoir keeps, compacting after every chunk or at the end."""
    res = SampleReservoir(budget, floor, seed=4)
    ids: list[np.ndarray] = []
    start = 0
    for rid, iid in chunks:
        res.offer(rid, iid)
        ids.append(np.arange(start, start + len(rid)))
        start += len(rid)
        if compact_always:
            keep = res.keep()
            if keep is not None:
                ids = [np.concatenate(ids)[keep]]
    keep = res.keep()
    kept = np.concatenate(ids)
    return (kept if keep is None else kept[keep]), res


def test_the_kept_set_does_not_depend_on_when_it_compacts() -> None:
    rng = np.random.default_rng(8)
    chunks = []
    for f in range(40):  # region 0 in every frame, region 3 in a few late ones
        rid = np.where(rng.random(500) < 0.9, 0, 1 if f % 2 else 2)
        if f in (33, 34):
            rid[:60] = 3
        iid = np.where(rng.random(500) < 0.2, rng.integers(1, 6, 500), 0)
        if f == 20:
            iid[:5] = 9  # an object seen in one frame only
        chunks.append((rid.astype(np.int64), iid.astype(np.int64)))
    once, res = _stream(chunks, 3000, 4, compact_always=False)
    often, _ = _stream(chunks, 3000, 4, compact_always=True)
    np.testing.assert_array_equal(once, often)
    assert len(once) <= 3000
    rid_all = np.concatenate([c[0] for c in chunks])
    iid_all = np.concatenate([c[1] for c in chunks])
    kept_rid, kept_iid = rid_all[once], iid_all[once]
    # the room seen in two frames keeps all its samples; the lingering room is cut
    assert (kept_rid == 3).sum() == (rid_all == 3).sum() == 120
    assert (kept_rid == 0).sum() < (rid_all == 0).sum()
    # the object seen once keeps its floor of samples
    assert (kept_iid == 9).sum() >= 4
    report = res.report(kept_rid)
    assert report.sampled == len(rid_all) and report.kept == len(once)
    assert report.per_region[3] == (120, 120)
    assert "kept" in report.to_text()


def test_no_budget_keeps_everything() -> None:
    res = SampleReservoir(None)
    res.offer(np.zeros(10, np.int64), np.zeros(10, np.int64))
    assert not res.due() and res.keep() is None and res.sampled == 10
    with pytest.raises(ValueError, match="max_points"):
        TargetConfig(max_points=0)


def test_the_default_budget_keeps_the_default_apartment_whole() -> None:
    """Every pixel the default apartment's targets may sample fits the default budget (with
    the next test: its targets are those of an unbounded build, unchanged)."""
    syn, cfg = SyntheticConfig(), TargetConfig()
    train = len(range(0, syn.frames, cfg.frame_step))
    most = train * syn.width * syn.height * cfg.pixel_probability
    assert cfg.max_points is not None and most * 1.2 < cfg.max_points


def test_targets_within_the_budget_are_unchanged(tiny_scan_dir: Path, encoders: Encoders) -> None:
    scan = read_native(tiny_scan_dir)
    base = dict(frame_step=2, holdout_every=0, pixel_probability=0.5)
    t = build_targets(scan, TargetConfig(**base), encoders)  # type: ignore[arg-type]
    u = build_targets(scan, TargetConfig(**base, max_points=None), encoders)  # type: ignore[arg-type]
    assert t.kept is not None and t.kept.complete and t.kept.sampled == len(t)
    np.testing.assert_array_equal(t.xyz, u.xyz)
    np.testing.assert_array_equal(t.frame_index, u.frame_index)
    for name, head in t.heads.items():
        np.testing.assert_array_equal(head.table, u.heads[name].table)
        np.testing.assert_array_equal(head.index, u.heads[name].index)
        np.testing.assert_array_equal(head.weight, u.heads[name].weight)


def test_a_budget_keeps_every_region_and_object(tiny_scan_dir: Path, encoders: Encoders) -> None:
    scan = read_native(tiny_scan_dir)
    base = dict(frame_step=2, holdout_every=0, pixel_probability=0.5)
    full = build_targets(scan, TargetConfig(**base), encoders)  # type: ignore[arg-type]
    budget = len(full) // 4
    cut = build_targets(
        scan,
        TargetConfig(**base, max_points=budget, min_object_points=8),  # type: ignore[arg-type]
        encoders,
    )
    assert cut.kept is not None and not cut.kept.complete
    assert len(cut) <= budget and cut.kept.sampled == len(full)
    # the same pixels were sampled (the budget has its own random stream): a subset of them
    rows = {tuple(p) for p in full.xyz.tolist()}
    assert all(tuple(p) in rows for p in cut.xyz[:200].tolist())
    assert set(np.unique(cut.region_id)) == set(np.unique(full.region_id))
    # every kept sample's fields stay together: its point lies in its region, its region and
    # semantic targets name that region
    assert scan.regions is not None
    np.testing.assert_array_equal(scan.regions.region_of(cut.xyz), cut.region_id)
    region_label = np.array([scan.regions[int(r)].label for r in cut.region_id])
    reg, sem = cut.heads["region"], cut.heads["semantic"]
    np.testing.assert_array_equal(np.array(reg.texts)[reg.index], region_label)
    bg = cut.instance_id == 0
    np.testing.assert_array_equal(np.array(sem.texts)[sem.index][bg], region_label[bg])
    ids, counts = np.unique(full.instance_id[full.instance_id > 0], return_counts=True)
    kept_ids, kept_counts = np.unique(cut.instance_id[cut.instance_id > 0], return_counts=True)
    np.testing.assert_array_equal(ids, kept_ids)
    assert np.all(kept_counts >= np.minimum(counts, 8))
    # the visual table holds only the rows the kept samples use, labels follow the rows
    vis = cut.heads["visual"]
    assert len(np.unique(vis.index)) == len(vis.table)
    np.testing.assert_array_equal(vis.label, vis.index)
    per_region = cut.kept.to_dict(scan.regions.names() if scan.regions else None)["per_region"]
    assert sum(v["kept"] for v in per_region.values()) == len(cut)


def test_a_build_says_what_its_targets_kept(scene_store: Path) -> None:
    from topofield.store import SceneStore, read_manifest

    manifest = read_manifest(SceneStore(scene_store).open("small"))
    targets = manifest.metrics["targets"]
    kept = targets["kept"]
    assert kept["max_points"] == TargetConfig().max_points
    assert kept["kept"] == targets["points"] <= kept["sampled"]
    per_region = kept["per_region"]
    assert per_region and sum(v["kept"] for v in per_region.values()) == kept["kept"]
    assert all(0 < v["kept"] <= v["sampled"] for v in per_region.values())
