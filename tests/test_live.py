"""The live scene's parts without a service: its targets equal the batch build's, its batches
favour the newest points, its settings and checkpoint folder round-trip; its duty cycle,
its waits for queries, its skipped snapshots, its field made anew over larger bounds and its
niced thread (issue 26)."""

from __future__ import annotations

import dataclasses
import os
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
import torch

from topofield.live import (
    LiveConfig,
    LiveScene,
    _LiveTrainer,
    assemble_targets,
    lower_thread_priority,
)
from topofield.perception.pool import DEFAULT_POOL
from topofield.scan.formats import read_native
from topofield.scene import Scene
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


def test_new_live_settings_are_checked_and_round_trip() -> None:
    for bad in (
        {"train_share": 0.0},
        {"train_share": 1.5},
        {"refresh_steps": 0},
        {"nice": 20},
        {"nice": -1},
        {"yield_seconds": -0.1},
        {"grow_tolerance": -1.0},
        {"margin": -1.0},
    ):
        with pytest.raises(ValueError):
            LiveConfig(**bad)  # type: ignore[arg-type]
    cfg = LiveConfig(train_share=0.4, refresh_steps=7, nice=3, yield_seconds=0.1)
    back = LiveConfig.from_dict(cfg.to_dict())
    assert (back.train_share, back.refresh_steps, back.nice, back.yield_seconds) == (
        0.4,
        7,
        3,
        0.1,
    )


def test_the_duty_cycle_owes_rest_in_proportion_to_training(
    tiny_scan_dir: Path, tmp_path: Path
) -> None:
    scan = read_native(tiny_scan_dir)
    assert scan.regions is not None
    cfg = LiveConfig(train_share=0.25, steps_per_round=2, background_snapshots=False)
    live = LiveScene("duty", SceneStore(tmp_path / "store"), cfg, regions=scan.regions)
    assert live.rest_after(0.2) == pytest.approx(0.6) and live.rests == 1
    assert live.stage_seconds["rest"] == pytest.approx(0.6)
    live.pending_rest = 0.0
    labels = {i.id: i.label for i in scan.instance_table}
    live.add_frames([scan[0], scan[1]], labels)
    live.work()
    assert live.training_seconds > 0 and live.rests == 2
    # a quarter of the time training: three times as long resting
    assert live.pending_rest == pytest.approx(3 * live.training_seconds)
    full = LiveScene("full", SceneStore(tmp_path / "store"), LiveConfig())
    assert full.rest_after(0.2) == 0.0 and full.rests == 0


def test_training_steps_wait_for_running_queries(tmp_path: Path) -> None:
    live = LiveScene("q", SceneStore(tmp_path / "store"), LiveConfig(yield_seconds=0.02))
    assert live._yield_to_queries() == 0.0  # no service: nothing to wait for
    answers = iter([True, True, True, False])
    live.queries_running = lambda: next(answers)
    assert live._yield_to_queries() > 0 and live.yields == 1
    live.queries_running = lambda: False
    assert live._yield_to_queries() == 0.0 and live.yields == 1
    live.queries_running = lambda: True  # queries all the time: the wait is capped
    assert live._yield_to_queries() >= 0.02 and live.yields == 2


def test_a_due_snapshot_is_skipped_when_nothing_changed(
    tiny_scan_dir: Path, tmp_path: Path
) -> None:
    scan = read_native(tiny_scan_dir)
    assert scan.regions is not None
    cfg = LiveConfig(
        steps_per_round=2, snapshot_seconds=1e-6, refresh_steps=1000, background_snapshots=False
    )
    store = SceneStore(tmp_path / "store")
    live = LiveScene("snap", store, cfg, regions=scan.regions)
    labels = {i.id: i.label for i in scan.instance_table}
    live.add_frames([scan[0], scan[1]], labels)
    assert live.work() is not None and live.snapshots == 1
    assert live.work() is None  # trained on, but no new frame: not rebuilt
    assert live.snapshots == 1 and live.snapshots_skipped == 1
    live.add_frames([scan[2]], labels)
    assert live.work() is not None and live.snapshots == 2
    # the snapshot's scene, warmed: what its first queries would build is built
    scene = Scene.load(store, "snap")
    scene.warm()
    assert scene._locator is not None and scene._rooms is not None
    assert set(scene.query._cosines) == {"region", "object"}
    if scene.topomap is not None and scene.occupancy is not None:
        assert scene._planner is not None


def test_the_field_is_made_anew_when_points_pass_its_bounds(
    tiny_scan_dir: Path, tmp_path: Path
) -> None:
    scan = read_native(tiny_scan_dir)
    assert scan.regions is not None
    cfg = LiveConfig(steps_per_round=2, margin=0.0, grow_tolerance=0.05)
    store = SceneStore(tmp_path / "store")
    live = LiveScene("grow", store, cfg, regions=scan.regions)
    labels = {i.id: i.label for i in scan.instance_table}
    live.add_frames([scan[0]], labels)
    live.ingest()
    live.train_round()
    assert live.field_bounds is not None and live.regrows == 0
    lo0, hi0 = live.field_bounds
    live.add_frames([scan[i] for i in range(1, len(scan))], labels)
    live.ingest()
    targets = live._assemble()
    assert targets is not None
    far = (targets.xyz.min(axis=0) < lo0 - 0.05).any() or (
        targets.xyz.max(axis=0) > hi0 + 0.05
    ).any()
    assert far, "the scan's later frames should reach past the first frame's bounds"
    live.train_round()
    assert live.regrows == 1
    lo, hi = live.field_bounds
    assert np.all(lo <= targets.xyz.min(axis=0)) and np.all(hi >= targets.xyz.max(axis=0))
    assert np.all(lo <= lo0) and np.all(hi >= hi0)  # grown, never shrunk
    live.train_round()
    assert live.regrows == 1  # inside now: trained in place
    live.checkpoint()
    again = LiveScene.resume(live.workdir, store)
    assert again.field_bounds is not None
    np.testing.assert_allclose(again.field_bounds[0], lo)
    np.testing.assert_allclose(again.field_bounds[1], hi)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="per-thread niceness: Linux")
def test_the_trainer_thread_runs_niced_alone() -> None:
    seen: dict[str, int] = {}

    def trainer() -> None:
        tid = threading.get_native_id()
        before = os.getpriority(os.PRIO_PROCESS, tid)
        assert lower_thread_priority(3)
        seen["trainer"] = os.getpriority(os.PRIO_PROCESS, tid) - before
        child = threading.Thread(
            target=lambda: seen.__setitem__(
                "child", os.getpriority(os.PRIO_PROCESS, threading.get_native_id()) - before
            )
        )
        child.start()
        child.join()

    mine = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
    t = threading.Thread(target=trainer)
    t.start()
    t.join()
    assert seen == {"trainer": 3, "child": 3}  # its snapshot threads inherit it
    assert os.getpriority(os.PRIO_PROCESS, threading.get_native_id()) == mine
    assert not lower_thread_priority(0)


def test_snapshots_track_objects_on_from_the_last_ones(tiny_scan_dir: Path, tmp_path: Path) -> None:
    from topofield.topomap.mapping import track_objects

    scan = read_native(tiny_scan_dir)
    live = LiveScene("obj", SceneStore(tmp_path / "store"), LiveConfig(), regions=scan.regions)
    enc = live._encoders()
    cfg = live.config.build.map
    frames = list(range(len(scan)))
    live._track_objects(scan, frames[:5], enc)
    later, z = live._track_objects(scan, frames, enc)  # frames 5.. added to the kept tracks
    full, z_full = track_objects(scan, frames[:: cfg.frame_stride], enc.detector, cfg)

    def tracks(tracker: object) -> list[tuple[object, ...]]:
        return [
            (
                t.label,
                t.lo.round(6).tolist(),
                t.hi.round(6).tolist(),
                sorted(t.frames),
                len(t.points),
            )
            for t in tracker.tracks  # type: ignore[attr-defined]
        ]

    assert tracks(later) and tracks(later) == tracks(full)
    np.testing.assert_array_equal(z, z_full)
    # a list of frames that does not go on from the last: tracked anew, the same again
    again, _ = live._track_objects(scan, frames[1:], enc)
    assert tracks(again) == tracks(
        track_objects(scan, frames[1:][:: cfg.frame_stride], enc.detector, cfg)[0]
    )


def test_a_frame_without_its_mask_trains_with_no_objects(
    tiny_scan_dir: Path, tmp_path: Path
) -> None:
    """A stream's frame whose mask was lost (a robot's mask late or dropped on the wire) among
    frames with masks: the scene's annotations detector finds no objects in it instead of the
    whole live scene failing on it (seen in CI: a ROS 2 burst)."""
    import dataclasses

    scan = read_native(tiny_scan_dir)
    live = LiveScene("nomask", SceneStore(tmp_path / "store"), LiveConfig())
    labels = {i.id: i.label for i in scan.instance_table}
    bare = dataclasses.replace(scan[0], instances=None)
    live.add_frames([bare, scan[1]], labels)
    assert live.ingest() == 2
    assert live.frames[0].instances is not None and not live.frames[0].instances.any()
    assert scan[1].instances is not None
    np.testing.assert_array_equal(live.frames[1].instances, scan[1].instances)


def test_a_snapshot_without_objects_warms_and_answers_regions(
    tiny_scan_dir: Path, tmp_path: Path
) -> None:
    """Every frame of a stream without its mask (seen in CI: a ROS 2 burst whose masks came
    late): the snapshot has no object vocabulary; warming it builds the region side and does
    not fail the live scene; an object query is one clear error."""
    from topofield.errors import InputError

    scan = read_native(tiny_scan_dir)
    assert scan.regions is not None
    cfg = LiveConfig(
        steps_per_round=2, snapshot_seconds=1e-6, refresh_steps=1000, background_snapshots=False
    )
    store = SceneStore(tmp_path / "store")
    live = LiveScene("bare", store, cfg, regions=scan.regions)
    live.add_frames([dataclasses.replace(scan[i], instances=None) for i in range(3)], {})
    assert live.work() is not None
    scene = Scene.load(store, "bare")
    assert not scene.query.vocab.object_labels
    scene.warm()
    assert set(scene.query._cosines) == {"region"} and scene._locator is not None
    lo, hi = (np.asarray(b) for b in scene.manifest.scan.bounds)
    centre = ((lo + hi) / 2).reshape(1, 3)
    assert len(scene.query.label_cosines(centre, "region")) >= 1
    with pytest.raises(InputError, match="no object vocabulary"):
        scene.query.label_cosines(centre, "object")
