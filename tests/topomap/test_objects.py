"""Object instances from detections: back-projection, merging across frames, no reliance on
detector instance ids."""

from __future__ import annotations

import numpy as np
import pytest

from topofield.perception import Detection, get_detector
from topofield.perception.geometric import UNLABELLED
from topofield.topomap import MapConfig, ObjectObservation, ObjectTracker
from topofield.topomap.mapping import track_objects
from topofield.topomap.objects import observe_detection


class WithoutIds:
    """An annotation detector that hides its instance ids (like an open-vocabulary one)."""

    name = "no-ids"
    min_score = 0.6

    def __init__(self) -> None:
        self.inner = get_detector("annotations", min_score=0.6)

    def detect(self, frame, instance_table=None):
        return [
            Detection(d.mask, d.bbox, d.label, d.score, instance_id=None)
            for d in self.inner.detect(frame, instance_table)
        ]


def test_observation_box_matches_ground_truth(apartment) -> None:
    scan, gt = apartment.scan, apartment.gt
    det = get_detector("annotations", min_score=0.6)
    cfg = MapConfig()
    errors = []
    for frame in scan.frames(range(0, len(scan), 4)):
        for d in det.detect(frame, scan.instance_table):
            obs = observe_detection(frame, d, cfg, scan.depth_range)
            if obs is None:
                continue
            info = gt.instances[d.instance_id]
            lo, hi = np.array(info.bbox_min), np.array(info.bbox_max)
            # the observed part lies inside the true box (a few cm of slack)
            assert np.all(obs.lo >= lo - 0.08) and np.all(obs.hi <= hi + 0.08), (
                info.label,
                obs.lo,
                obs.hi,
                lo,
                hi,
            )
            errors.append(np.linalg.norm((obs.lo + obs.hi) / 2 - (lo + hi) / 2))
    assert errors and np.median(errors) < 0.3


def test_tracks_do_not_need_instance_ids(apartment) -> None:
    scan = apartment.scan
    cfg = MapConfig()
    frames = range(len(scan))
    with_ids, _ = track_objects(scan, frames, get_detector("annotations", min_score=0.6), cfg)
    without, _ = track_objects(scan, frames, WithoutIds(), cfg)

    def summary(tracker):
        kept = [t for t in tracker.tracks if t.observations >= cfg.min_observations]
        return sorted((t.label, tuple(np.round(t.center[:2], 0))) for t in kept)

    assert summary(with_ids) == summary(without)
    # each kept track is one object: a single instance id dominates it
    for t in with_ids.tracks:
        if t.observations >= cfg.min_observations:
            assert t.hints.most_common(1)[0][1] >= 0.8 * sum(t.hints.values())


def _obs(label: str, center, frame: int, instance_id=None, size: float = 0.4) -> ObjectObservation:
    rng = np.random.default_rng(frame)
    pts = np.asarray(center) + rng.uniform(-size / 2, size / 2, (200, 3))
    return ObjectObservation(
        label, 0.9, frame, pts.astype(np.float32), pts.min(0), pts.max(0), instance_id
    )


def test_tracker_merges_views_and_separates_neighbours() -> None:
    tracker = ObjectTracker(MapConfig())
    for f in range(4):
        tracker.add(_obs("chair", (1.0 + 0.02 * f, 1.0, 0.4), f))
        tracker.add(_obs("chair", (2.0, 1.0, 0.4), f))  # another chair 0.6 m away
        tracker.add(_obs("table", (1.0, 1.0, 0.4), f))  # same place, other class
    tracker.consolidate()
    assert sorted((t.label, t.observations) for t in tracker.tracks) == [
        ("chair", 4),
        ("chair", 4),
        ("table", 4),
    ]


def test_instance_id_only_breaks_ties() -> None:
    cfg = MapConfig()
    tracker = ObjectTracker(cfg)
    a = tracker.add(_obs("cup", (1.0, 1.0, 1.0), 0, instance_id=7, size=0.3))
    b = tracker.add(_obs("cup", (1.6, 1.0, 1.0), 1, instance_id=9, size=0.3))
    assert a is not b
    # an id never outweighs geometry: a view on a, with b's id, is a
    assert tracker.match(_obs("cup", (1.0, 1.0, 1.0), 3, instance_id=9, size=0.3)) is a
    # two equally good candidates (a duplicate of a with b's id): the id decides
    twin = ObjectTracker(cfg).add(_obs("cup", (1.0, 1.0, 1.0), 0, instance_id=9, size=0.3))
    tracker.tracks.append(twin)
    view = _obs("cup", (1.0, 1.0, 1.0), 4, instance_id=9, size=0.3)
    assert tracker.match(view) is twin
    view.instance_id = 7
    assert tracker.match(view) is a


def test_partial_view_fragment_joins_its_object() -> None:
    cfg = MapConfig()
    tracker = ObjectTracker(cfg)
    for f in range(3):
        tracker.add(_obs("sofa", (1.0, 1.0, 0.4), f))
    tracker.add(_obs("sofa", (1.43, 1.0, 0.4), 10))  # the end of the sofa, seen once, touching
    assert len(tracker.tracks) == 2
    tracker.consolidate()
    (sofa,) = tracker.tracks
    assert sofa.observations == 4 and sofa.hi[0] > 1.55


def test_flat_object_box_is_centred_on_its_surface() -> None:
    """A picture seen from its front is one flat sheet of points: its box spans one voxel
    across the sheet, centred on it (not all on one side, whichever way it faces)."""
    cfg = MapConfig()
    ys, zs = np.meshgrid(np.linspace(1.0, 1.6, 16), np.linspace(1.4, 1.8, 12))
    sheet = np.stack([np.full(ys.size, 2.0), ys.ravel(), zs.ravel()], axis=1).astype(np.float32)
    tracker = ObjectTracker(cfg)
    for f in range(3):
        tracker.add(
            ObjectObservation("picture", 0.9, f, sheet, sheet.min(axis=0), sheet.max(axis=0))
        )
    (track,) = tracker.tracks
    assert track.hi[0] - track.lo[0] == pytest.approx(cfg.object_voxel, rel=1e-6)
    assert (track.lo[0] + track.hi[0]) / 2 == pytest.approx(2.0, abs=1e-3)
    assert track.hi[1] - track.lo[1] > 0.5  # the sheet's own extent is untouched


@pytest.mark.parametrize("label", [UNLABELLED, "cabinet"])
def test_class_agnostic_neighbours_told_apart_stay_apart(label: str) -> None:
    """Two touching cabinets the detector tells apart in every frame (ids 1 and 2): without a
    class to part them, the tracker keeps them two tracks because they were two detections in
    one frame; named ones merge by point overlap as before (their class is what parts
    neighbours of different kinds)."""
    tracker = ObjectTracker(MapConfig())
    for f in range(4):
        tracker.add(_obs(label, (1.0, 1.0, 0.4), f, instance_id=1, size=0.3))
        tracker.add(_obs(label, (1.26, 1.0, 0.4), f, instance_id=2, size=0.3))
    tracker.consolidate()
    expected = [4, 4] if label == UNLABELLED else [4]
    assert sorted(t.observations for t in tracker.tracks) == expected
    if label == UNLABELLED:
        assert {t.hint for t in tracker.tracks} == {1, 2}


def test_class_agnostic_views_of_one_object_still_merge() -> None:
    """The rule parts only what one frame told apart: the same object under one id per frame
    (its id may change between frames) is one track."""
    tracker = ObjectTracker(MapConfig())
    for f in range(4):
        tracker.add(_obs(UNLABELLED, (1.0 + 0.02 * f, 1.0, 0.4), f, instance_id=f % 2 + 1))
    tracker.consolidate()
    assert [t.observations for t in tracker.tracks] == [4]
