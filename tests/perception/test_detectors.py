"""The annotation detector on a hand-made frame, and the Detection record."""

from __future__ import annotations

import numpy as np
import pytest

from topofield.errors import InputError
from topofield.perception import (
    AnnotationDetector,
    Detection,
    Detector,
    filter_detections,
    get_detector,
    mask_bbox,
)
from topofield.scan.camera import Intrinsics
from topofield.scan.frame import Frame
from topofield.scan.instances import InstanceInfo, InstanceTable

H, W = 30, 40


def _frame(instances: np.ndarray | None) -> Frame:
    rgb = np.zeros((H, W, 3), np.uint8)
    rgb[..., 0] = np.arange(W, dtype=np.uint8)[None, :]  # column index in red, to check crops
    return Frame(
        index=0,
        name="000000",
        rgb=rgb,
        depth=np.full((H, W), 2.0, np.float32),
        pose=np.eye(4),
        intrinsics=Intrinsics(fx=30.0, fy=30.0, cx=W / 2, cy=H / 2, width=W, height=H),
        instances=instances,
    )


@pytest.fixture
def frame() -> Frame:
    inst = np.zeros((H, W), np.int32)
    inst[5:15, 10:30] = 1  # sink: 10 x 20 = 200 px
    inst[20:22, 2:4] = 2  # cup: 4 px, tiny
    inst[18:28, 25:38] = 7  # not in the table
    return _frame(inst)


@pytest.fixture
def table() -> InstanceTable:
    return InstanceTable({1: InstanceInfo(1, "sink"), 2: InstanceInfo(2, "cup")})


def test_annotations_become_detections(frame: Frame, table: InstanceTable) -> None:
    det = get_detector("annotations", min_pixels=10)
    assert isinstance(det, Detector) and det.min_score == 0.6
    (sink,) = det.detect(frame, table)  # cup is tiny, id 7 is not in the table
    assert sink.label == "sink" and sink.instance_id == 1 and sink.score == 1.0
    assert sink.bbox == (10, 5, 30, 15)
    assert sink.area == 200 and sink.mask.dtype == np.bool_
    assert np.array_equal(sink.mask, frame.instances == 1)


def test_min_pixels_and_order(frame: Frame, table: InstanceTable) -> None:
    dets = AnnotationDetector(table, min_pixels=1).detect(frame)
    assert [d.label for d in dets] == ["sink", "cup"]  # largest first
    assert dets[1].bbox == (2, 20, 4, 22)


def test_min_score_is_honoured(frame: Frame, table: InstanceTable) -> None:
    assert AnnotationDetector(table, score=0.5, min_score=0.6).detect(frame) == []
    assert len(AnnotationDetector(table, score=0.7, min_score=0.6).detect(frame)) == 1


def test_table_from_call_overrides_constructor(frame: Frame, table: InstanceTable) -> None:
    other = InstanceTable({7: InstanceInfo(7, "sofa")})
    (sofa,) = AnnotationDetector(table).detect(frame, other)
    assert sofa.label == "sofa" and sofa.bbox == (25, 18, 38, 28)


def test_refuses_without_masks_or_table(frame: Frame, table: InstanceTable) -> None:
    with pytest.raises(InputError, match="instance table"):
        AnnotationDetector().detect(frame)
    with pytest.raises(InputError, match="no instance mask"):
        AnnotationDetector(table).detect(_frame(None))
    with pytest.raises(InputError, match="min_pixels"):
        AnnotationDetector(min_pixels=0)


def test_detection_record_and_crop(frame: Frame, table: InstanceTable) -> None:
    (sink,) = AnnotationDetector(table).detect(frame)
    crop = sink.crop(frame.rgb)
    assert crop.shape == (10, 20, 3) and crop[0, 0, 0] == 10
    padded = sink.crop(frame.rgb, pad=0.5)  # 10 px each side in x, 5 in y; clipped to the image
    assert padded.shape == (20, 40, 3)
    with pytest.raises(InputError, match="bbox"):
        Detection(sink.mask, (5, 5, 5, 9), "x", 1.0)
    with pytest.raises(InputError, match="score"):
        Detection(sink.mask, sink.bbox, "x", 1.5)
    with pytest.raises(InputError, match="bool"):
        Detection(sink.mask.astype(np.uint8), sink.bbox, "x", 1.0)


def test_filter_and_bbox_helpers() -> None:
    m = np.zeros((4, 4), bool)
    m[1:3, 2] = True
    assert mask_bbox(m) == (2, 1, 3, 3)
    with pytest.raises(InputError, match="mask is empty"):
        mask_bbox(np.zeros((4, 4), bool))
    low = Detection(m, (2, 1, 3, 3), "a", 0.3)
    high = Detection(m, (2, 1, 3, 3), "b", 0.9)
    assert filter_detections([low, high], 0.6) == [high]
