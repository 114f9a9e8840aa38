"""Open-vocabulary detectors on tiny random checkpoints (boxes -> depth-layer masks ->
detections -> targets), the vocabulary files, and the build's choice of detector."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np
import pytest

from topofield.errors import InputError, ModelNotFoundError
from topofield.perception import Detector, get_detector
from topofield.perception.choice import choose_detector
from topofield.perception.openvocab import (
    OpenVocabDetector,
    depth_layer_mask,
    save_random_detector,
)
from topofield.perception.vocabulary import default_vocabulary_path, load_vocabulary
from topofield.scan.camera import Intrinsics
from topofield.scan.frame import Frame

FAMILIES = ("owlv2", "owlvit", "grounding-dino")
VOCAB = ["chair", "table", "sofa", "washing machine"]
H, W = 48, 64


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("detectors")
    return {f: save_random_detector(root / f, f, seed=0) for f in FAMILIES}  # type: ignore[arg-type]


def _frame() -> Frame:
    """A wall 3 m away with a box 1.5 m away in front of it (rows 10-30, columns 20-44)."""
    depth = np.full((H, W), 3.0, np.float32)
    depth[10:30, 20:44] = 1.5
    depth[:, :3] = 0.0  # missing depth
    rng = np.random.default_rng(0)
    return Frame(
        index=0,
        name="000000",
        rgb=rng.integers(0, 256, (H, W, 3), dtype=np.uint8),
        depth=depth,
        pose=np.eye(4),
        intrinsics=Intrinsics(fx=50.0, fy=50.0, cx=W / 2, cy=H / 2, width=W, height=H),
    )


def test_depth_layer_is_the_object_not_the_box() -> None:
    frame = _frame()
    box = (15, 5, 50, 35)  # the object plus a rim of the wall behind it
    mask = depth_layer_mask(frame.depth, box)
    want = np.zeros((H, W), bool)
    want[10:30, 20:44] = True
    assert np.array_equal(mask, want)
    wall = depth_layer_mask(frame.depth, (45, 30, 64, 48))  # only wall in the box
    assert wall.sum() == 19 * 18 and not (wall & want).any()
    assert not depth_layer_mask(frame.depth, (0, 0, 3, 10)).any()  # no valid depth


@pytest.mark.parametrize("family", FAMILIES)
def test_tiny_model_end_to_end(family: str, checkpoints: dict[str, Path]) -> None:
    """A real checkpoint directory through the registry: every detection is a depth layer
    inside one of the model's boxes, labelled from the vocabulary."""
    det = get_detector(family, model=checkpoints[family], vocabulary=VOCAB, min_score=0.0)
    assert isinstance(det, Detector) and isinstance(det, OpenVocabDetector)
    assert det.name == f"{family}:{checkpoints[family].resolve()}"
    frame = _frame()
    boxes, scores, classes = det.boxes(frame.rgb)
    n = len(boxes)
    assert n > 0 and boxes.shape == (n, 4) and scores.shape == classes.shape == (n,)
    assert np.all((scores >= 0) & (scores <= 1)) and np.all((classes >= 0) & (classes < 4))
    assert np.all(boxes[:, 2] >= boxes[:, 0]) and np.all(boxes[:, [2]] <= W)
    dets = det.detect(frame)
    for d in dets:
        assert d.label in VOCAB and d.instance_id is None
        x0, y0, x1, y1 = d.bbox
        inside = [
            b
            for b in np.round(boxes).astype(int)
            if b[0] <= x0 and b[1] <= y0 and x1 <= b[2] and y1 <= b[3]
        ]
        assert inside, (d.bbox, boxes)
        depths = np.unique(frame.depth[d.mask])
        assert len(depths) == 1  # one depth layer: the object's or the wall's, never both
    # the same model twice in a process is loaded once
    again = get_detector(family, model=checkpoints[family], vocabulary=VOCAB, min_score=0.0)
    assert again._m is det._m  # type: ignore[attr-defined]
    # OWL scores each class on its own: queries in several chunks give the same boxes
    if family != "grounding-dino":
        chunked = OpenVocabDetector(family, checkpoints[family], vocabulary=VOCAB, max_queries=2)  # type: ignore[arg-type]
        b2, s2, _ = chunked.boxes(frame.rgb)
        assert len(b2) == 2 * n
        np.testing.assert_allclose(b2[:n], boxes, atol=1e-3)
        np.testing.assert_allclose(np.maximum(s2[:n], s2[n:]), scores, atol=1e-5)


def test_detections_become_targets(checkpoints: dict[str, Path], tiny_scan_dir: Path) -> None:
    """A tiny OWLv2 feeds the target builder: object pixels get "<label> in the <region>"."""
    from topofield.scan.formats import read_native
    from topofield.targets.build import Encoders, build_targets
    from topofield.targets.config import TargetConfig

    scan = read_native(tiny_scan_dir)
    det = get_detector("owlv2", model=checkpoints["owlv2"], vocabulary=VOCAB, min_score=0.0)
    text = get_text_encoder_cached()
    image = get_detector_image()
    enc = Encoders(text=text, image=image, region_text=text, detector=det)
    cfg = TargetConfig(pixel_probability=0.2, min_score=0.0)
    targets = build_targets(scan, cfg, enc, frames=[0, 4])
    assert targets.object_labels and set(targets.object_labels) <= set(VOCAB)
    texts = targets.heads["semantic"].texts
    assert any(" in the " in t and t.split(" in the ")[0] in VOCAB for t in texts)


def get_text_encoder_cached():
    from topofield.perception import get_text_encoder

    return get_text_encoder()


def get_detector_image():
    from topofield.perception import get_image_encoder

    return get_image_encoder("appearance")


def test_missing_model_is_one_clear_error(tmp_path: Path, checkpoints: dict[str, Path]) -> None:
    t0 = time.perf_counter()
    with pytest.raises(ModelNotFoundError, match=r"google/owlv2-base-patch16-ensemble"):
        get_detector("owlv2", vocabulary=VOCAB, cache_dir=tmp_path)  # empty hub cache
    assert time.perf_counter() - t0 < 5.0
    with pytest.raises(ModelNotFoundError, match="does not exist"):
        get_detector("owlvit", model=str(tmp_path / "nowhere" / "x" / "y"), vocabulary=VOCAB)
    with pytest.raises(ModelNotFoundError, match=r"no config\.json"):
        get_detector("grounding-dino", model=tmp_path, vocabulary=VOCAB)
    (tmp_path / "config.json").write_text("{}")
    with pytest.raises(ModelNotFoundError, match=r"preprocessor_config\.json"):
        get_detector("grounding-dino", model=tmp_path, vocabulary=VOCAB)


def test_vocabulary_files(tmp_path: Path) -> None:
    default = load_vocabulary("default")
    assert 200 <= len(default) <= 500 and len(set(default)) == len(default)
    for cls in ("bed", "sofa", "fridge", "washing machine", "chair", "toilet"):
        assert cls in default
    assert default_vocabulary_path().is_file()
    f = tmp_path / "v.txt"
    f.write_text("# mine\nChair\n\n  coffee   table # comment\nchair\n")
    assert load_vocabulary(f) == ["Chair", "coffee table"]
    f.write_text("# nothing\n\n")
    with pytest.raises(InputError, match="names no class"):
        load_vocabulary(f)
    f.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00")
    with pytest.raises(InputError, match="not text"):
        load_vocabulary(f)
    f.write_bytes(b"chair\n\xff\xfe table\n")
    with pytest.raises(InputError, match="UTF-8"):
        load_vocabulary(f)
    with pytest.raises(InputError, match="not found"):
        load_vocabulary(tmp_path / "missing.txt")


def test_auto_chooses_the_best_available(
    tiny_scan_dir: Path, checkpoints: dict[str, Path], tmp_path: Path
) -> None:
    from topofield.scan.formats import read_native

    scan = read_native(tiny_scan_dir)
    assert choose_detector(scan).name == "annotations"
    bare = dataclasses.replace(
        scan, loader=lambda i: dataclasses.replace(scan.loader(i), instances=None)
    )
    assert choose_detector(bare).name == "geometric"
    owl = choose_detector(bare, "auto", {"family": "owlv2", "model": str(checkpoints["owlv2"])})
    assert owl.name == "owlv2" and owl.options == {"model": str(checkpoints["owlv2"])}
    missing = choose_detector(bare, "auto", {"family": "owlvit", "cache_dir": str(tmp_path)})
    assert missing.name == "geometric" and "owlvit" in missing.reason
    assert choose_detector(bare, "none").record() == {
        "requested": "none",
        "chosen": "none",
        "reason": "asked for",
    }
    with pytest.raises(InputError, match="open-vocabulary"):
        choose_detector(bare, "auto", {"family": "annotations"})


def test_grounding_dino_splits_a_long_vocabulary(checkpoints: dict[str, Path]) -> None:
    """The default vocabulary does not fit one prompt of the tiny model's 128 tokens: the
    prompts are cut to fit and every class is asked for once."""
    det = get_detector("grounding-dino", model=checkpoints["grounding-dino"], min_score=0.0)
    chunks = det._chunks()  # type: ignore[attr-defined]
    assert len(chunks) > 1
    assert [c for _, chunk in chunks for c in chunk] == det.vocabulary  # type: ignore[attr-defined]
    assert [s for s, _ in chunks] == list(np.cumsum([0] + [len(c) for _, c in chunks[:-1]]))
