"""The live scene's parts without a service: its targets equal the batch build's, its batches
favour the newest points, its settings and checkpoint folder round-trip (issue 26)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import torch

from topofield.live import LiveConfig, LiveScene, _LiveTrainer, assemble_targets
from topofield.perception.pool import DEFAULT_POOL
from topofield.scan.formats import read_native
from topofield.store import SceneStore
from topofield.targets.build import build_targets
from topofield.targets.config import TargetConfig
from topofield.targets.types import Head


def _rows(t: object) -> set[tuple[object, ...]]:
    """(position, semantic text, region label) of every point."""
    sem, reg = t.heads[Head.SEMANTIC.value], t.heads[Head.REGION.value]  # type: ignore[attr-defined]
    xyz = np.round(t.xyz.astype(np.float64), 4)  # type: ignore[attr-defined]
    return {
        (*p, sem.texts[i], reg.texts[j])
        for p, i, j in zip(
            map(tuple, xyz.tolist()), sem.index.tolist(), reg.index.tolist(), strict=True
        )
    }


def test_layout_free_samples_assemble_into_the_batch_targets(tiny_scan_dir: Path) -> None:
    scan = read_native(tiny_scan_dir)
    assert scan.regions is not None
    cfg = TargetConfig(detector="annotations", pixel_probability=0.2)
    enc = DEFAULT_POOL.encoders(cfg)
    frames = [0, 3, 7]
    batch = build_targets(scan, cfg, enc, frames)
    bare = dataclasses.replace(scan, regions=None)
    chunks = [
        build_targets(bare, dataclasses.replace(cfg, mode="clipfield"), enc, [f]) for f in frames
    ]
    # one frame per chunk: each chunk's sampler starts from the seed as the batch's did for
    # its first frame only; compare frame by frame
    for f, chunk in zip(frames, chunks, strict=True):
        one = build_targets(scan, cfg, enc, [f])
        live = assemble_targets([chunk], scan.regions, enc, cfg.prompt)
        assert len(live) == len(one) > 0
        assert _rows(live) == _rows(one)
        np.testing.assert_array_equal(np.sort(live.region_id), np.sort(one.region_id))
    together = assemble_targets(chunks, scan.regions, enc, cfg.prompt)
    assert set(together.frame_index.tolist()) == set(frames) == set(batch.frame_index.tolist())
    assert np.all(np.diff(together.frame_index) >= 0)  # in frame order: the newest last
    assert together.region_labels == batch.region_labels


def test_batches_draw_their_share_from_the_newest_points(
    tiny_scan_dir: Path, tmp_path: Path
) -> None:
    scan = read_native(tiny_scan_dir)
    live = LiveScene("t", SceneStore(tmp_path / "store"), LiveConfig())
    cfg = TargetConfig(detector="annotations", pixel_probability=0.1)
    enc = DEFAULT_POOL.encoders(cfg)
    assert scan.regions is not None
    targets = build_targets(scan, cfg, enc, [0, 1, 2, 3])
    trainer = live._make_trainer(targets)
    assert isinstance(trainer, _LiveTrainer)
    new_from = int(np.searchsorted(targets.frame_index, 3))
    trainer.set_targets(targets, new_from)
    trainer.new_share = 0.5
    xyz, _ = trainer.sample_batch()
    b = trainer.config.batch_size
    newest = torch.from_numpy(targets.xyz[new_from:])
    tail = xyz[b - round(b * 0.5) :]
    # every point of the batch's second half is one of frame 3's
    hits = (tail[:, None, :] == newest[None, :, :]).all(dim=2).any(dim=1)
    assert bool(hits.all())


def test_live_settings_and_checkpoint_round_trip(tiny_scan_dir: Path, tmp_path: Path) -> None:
    cfg = LiveConfig(steps_per_round=3, bounds=((0, 0, 0), (5, 5, 3)), threads=None)
    back = LiveConfig.from_dict(cfg.to_dict())
    assert back.to_dict() == cfg.to_dict()
    assert back.bounds == ((0, 0, 0), (5, 5, 3)) and back.build.field == cfg.build.field
    scan = read_native(tiny_scan_dir)
    store = SceneStore(tmp_path / "store")
    live = LiveScene("ck", store, cfg)
    labels = {i.id: i.label for i in scan.instance_table}
    live.add_frames([scan[0], scan[1]], labels)
    live.add_frames([scan[2]], labels)
    live.checkpoint()
    again = LiveScene.resume(live.workdir, store)
    assert again.frames_received == 3 and again.config.steps_per_round == 3
    again.ingest()
    for a, b in zip(again.frames, [scan[0], scan[1], scan[2]], strict=True):
        np.testing.assert_array_equal(a.rgb, b.rgb)
        np.testing.assert_array_equal(a.depth, b.depth)
        np.testing.assert_array_equal(a.pose, b.pose)
        assert a.instances is not None and b.instances is not None
        np.testing.assert_array_equal(a.instances, b.instances)
    assert {i.id: i.label for i in again.instance_table} == labels
