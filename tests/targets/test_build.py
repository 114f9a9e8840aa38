"""LOP targets on a real synthetic scan with the real encoders."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from topofield.perception import get_detector, get_image_encoder, get_text_encoder
from topofield.scan.formats import read_native
from topofield.targets import Head, TargetConfig, load_targets, save_targets
from topofield.targets.build import Encoders, build_targets, voxel_merge


@pytest.fixture(scope="module")
def encoders() -> Encoders:
    text = get_text_encoder("sbert")
    return Encoders(
        text=text,
        image=get_image_encoder("appearance"),
        region_text=text,
        detector=get_detector("annotations", min_score=0.3),
    )


def test_topofield_targets_follow_the_method(tiny_scan_dir: Path, encoders: Encoders) -> None:
    scan = read_native(tiny_scan_dir)
    cfg = TargetConfig(frame_step=2, holdout_every=0, pixel_probability=0.5)
    t = build_targets(scan, cfg, encoders)
    assert len(t) > 1000 and set(t.heads) == {"visual", "semantic", "region"}
    assert set(np.unique(t.frame_index)) <= set(range(0, len(scan), 2))
    # every point lies in the region it is labelled with
    np.testing.assert_array_equal(scan.regions.region_of(t.xyz), t.region_id)
    sem, reg, vis = t.heads[Head.SEMANTIC], t.heads[Head.REGION], t.heads[Head.VISUAL]
    texts = np.array(sem.texts)[sem.index]
    region_label = np.array([scan.regions[int(r)].label for r in t.region_id])
    obj = t.instance_id > 0
    assert obj.any() and (~obj).any()
    obj_label = np.array([scan.instance_table.label(int(i)) or "" for i in t.instance_id])
    # object pixels: "<label> in the <region>" with the region of that pixel's point
    expect = np.char.add(np.char.add(obj_label[obj], " in the "), region_label[obj])
    np.testing.assert_array_equal(texts[obj], expect)
    # background pixels: the region name, in the semantic and the region head
    np.testing.assert_array_equal(texts[~obj], region_label[~obj])
    np.testing.assert_array_equal(np.array(reg.texts)[reg.index], region_label)
    # label ids mask exactly the same target
    np.testing.assert_array_equal(sem.label, sem.index)
    np.testing.assert_array_equal(reg.label, reg.index)
    # unique text rows, unit norm
    assert len(set(sem.texts)) == len(sem.texts)
    np.testing.assert_allclose(np.linalg.norm(sem.table, axis=1), 1.0, atol=1e-5)
    # visual weight = exp(-0.5 * distance to the camera); semantic weight = confidence (1.0)
    cams = scan.poses[t.frame_index, :3, 3]
    np.testing.assert_allclose(
        vis.weight, np.exp(-0.5 * np.linalg.norm(t.xyz - cams, axis=1)), rtol=1e-4
    )
    np.testing.assert_allclose(sem.weight, 1.0)
    # object pixels of one detection share one crop row, which is not the view's row
    for iid in np.unique(t.instance_id[obj])[:5]:
        for f in np.unique(t.frame_index[t.instance_id == iid])[:2]:
            rows = np.unique(vis.index[(t.instance_id == iid) & (t.frame_index == f)])
            view = np.unique(vis.index[(t.instance_id == 0) & (t.frame_index == f)])
            assert len(rows) == 1 and rows[0] not in view


def test_clipfield_mode_drops_the_layout(tiny_scan_dir: Path, encoders: Encoders) -> None:
    scan = read_native(tiny_scan_dir)
    t = build_targets(scan, TargetConfig(mode="clipfield", pixel_probability=0.3), encoders)
    assert set(t.heads) == {"visual", "semantic"}
    sem = t.heads[Head.SEMANTIC]
    texts = np.array(sem.texts)[sem.index]
    obj = t.instance_id > 0
    assert not any(" in the " in s for s in texts[obj])
    np.testing.assert_array_equal(sem.weight[~obj], 0.0)  # background carries no semantic text
    # points outside the layout are kept (Topo-Field mode drops them): the same pixels are
    # drawn in both modes (one seeded draw per frame), so the baseline holds Topo-Field's
    # targets plus the points that fall outside every region
    outside = t.region_id == -1
    assert outside.any()
    topo = build_targets(scan, TargetConfig(mode="topofield", pixel_probability=0.3), encoders)
    assert (topo.region_id >= 0).all()
    assert len(t) == len(topo) + int(outside.sum())
    np.testing.assert_array_equal(t.region_id[~outside], topo.region_id)
    np.testing.assert_array_equal(t.xyz[~outside], topo.xyz)


def test_pixel_probability_and_voxel_merge(tiny_scan_dir: Path, encoders: Encoders) -> None:
    scan = read_native(tiny_scan_dir)
    few = build_targets(
        scan, TargetConfig(pixel_probability=0.1, frame_step=4, holdout_every=0), encoders
    )
    many = build_targets(
        scan, TargetConfig(pixel_probability=0.4, frame_step=4, holdout_every=0), encoders
    )
    assert 3.0 < len(many) / len(few) < 5.0
    merged = voxel_merge(many, 0.1)
    assert len(merged) < len(many) / 2

    # merging never mixes targets: each merged sample's (voxel, visual, semantic, region) key
    # is the key of some source sample, and merged positions stay in their voxel
    def keys(t, vox):
        heads = [t.heads[h].index for h in ("visual", "semantic", "region")]
        return {(*v, a, b, c) for v, a, b, c in zip(map(tuple, vox), *heads, strict=True)}

    src_vox = np.floor(many.xyz / 0.1).astype(int)
    merged_vox = np.floor(merged.xyz / 0.1 + 1e-6).astype(int)
    assert keys(merged, merged_vox) <= keys(many, src_vox)
    assert len(keys(merged, merged_vox)) == len(merged)


def test_save_load_round_trip(tiny_scan_dir: Path, encoders: Encoders, tmp_path: Path) -> None:
    scan = read_native(tiny_scan_dir)
    t = build_targets(scan, TargetConfig(pixel_probability=0.1), encoders)
    save_targets(t, tmp_path / "t.safetensors")
    u = load_targets(tmp_path / "t.safetensors")
    np.testing.assert_array_equal(u.xyz, t.xyz)
    assert u.heads["semantic"].texts == t.heads["semantic"].texts and u.mode == t.mode
    np.testing.assert_array_equal(u.heads["visual"].table, t.heads["visual"].table)
    # one row per distinct target, not a 384-d copy per point
    assert t.nbytes() < len(t) * 384 * 4 / 4


def test_topofield_mode_needs_a_layout(tiny_scan_dir: Path, encoders: Encoders) -> None:
    scan = read_native(tiny_scan_dir)
    scan.regions = None
    with pytest.raises(ValueError, match="no region layout"):
        build_targets(scan, TargetConfig(), encoders)
