"""scan -> targets -> field -> query index -> topometric map -> scene bundle.

``build_scene`` runs the whole path of the method for one scan and writes the scene bundle
atomically; ``topofield build`` and the service's build jobs call it.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from topofield.query import IndexConfig, QueryConfig, QueryIndex, SceneQuery, Vocabulary
from topofield.query.inference import region_scores
from topofield.scan.occupancy import OccupancyGrid
from topofield.scan.scan import Scan
from topofield.scene import DEFAULT_POOL, EncoderPool, embed_fn, vocab_to_bytes
from topofield.store import SceneBundle, SceneStore, validate_scene_id
from topofield.targets.config import TargetConfig

__all__ = ["BuildConfig", "BuildResult", "build_scene", "occupancy_from_scan"]

log = logging.getLogger(__name__)

Progress = Callable[[str, float], bool | None]
"""``progress(stage, fraction)``; returning False cancels the build."""


class BuildCancelled(Exception):
    """Raised inside :func:`build_scene` when the progress callback asks to stop."""


@dataclass
class BuildConfig:
    """Everything that decides how a scene is built."""

    preset: str = "cpu"
    """Field + training preset: "cpu" (small, minutes on 2 cores) or "paper"."""
    targets: TargetConfig = field(default_factory=TargetConfig)
    """LOP target processing (mode, encoders, sampling)."""
    field_overrides: dict[str, Any] = field(default_factory=dict)
    """Overrides of the preset's FieldConfig / TrainConfig fields (e.g. ``{"max_seconds": 20}``)."""
    index: IndexConfig = field(default_factory=IndexConfig)
    query: QueryConfig = field(default_factory=QueryConfig)
    map_options: dict[str, Any] = field(default_factory=dict)
    """Overrides of :class:`topofield.topomap.MapConfig` fields."""
    validator: str = "prior"
    """Edge validator: "prior" (offline) or "llm" (needs ``llm_url`` and ``llm_model``)."""
    llm_url: str | None = None
    """Base URL of an OpenAI-compatible chat-completions server (e.g. http://localhost:8080/v1)."""
    llm_model: str | None = None
    llm_api_key: str | None = None
    occupancy_resolution: float = 0.05
    """Cell size of the occupancy grid built from the scan (metres)."""
    evaluate: bool = True
    """Measure the metrics the scan's ground truth supports and store them in the manifest."""
    device: str = "cpu"

    @property
    def mode(self) -> str:
        return self.targets.mode

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d.pop("llm_api_key", None)
        return d


@dataclass
class BuildResult:
    bundle: SceneBundle
    metrics: dict[str, Any]
    timings: dict[str, float]


def occupancy_from_scan(
    scan: Scan, frames: list[int], resolution: float = 0.05, stride: int = 2
) -> OccupancyGrid:
    """Occupancy at robot height from the back-projected depth of ``frames``.

    ``stride`` 2 (every other pixel in each direction): sparser sampling leaves thin walls
    with gaps that the grid's hole closing turns into free space, and entrances then appear
    where there are none (measured: entrance recall 0.25 at stride 4, 1.0 at stride 2 on a
    128x96 scan).
    """
    pts = []
    for frame in scan.frames(frames):
        p, valid, _ = frame.points(stride, *scan.depth_range)
        pts.append(p[valid])
    return OccupancyGrid.from_points(np.concatenate(pts), resolution=resolution)


def _validator(config: BuildConfig, text_encoder: Any) -> Any:
    from topofield.topomap.validators import LLMValidator, PriorValidator

    prior = PriorValidator(text_encoder)
    if config.validator == "prior":
        return prior
    if config.validator == "llm":
        if not config.llm_url or not config.llm_model:
            raise ValueError("validator 'llm' needs llm_url and llm_model")
        return LLMValidator(
            config.llm_url, config.llm_model, api_key=config.llm_api_key, fallback=prior
        )
    raise ValueError(f"unknown validator {config.validator!r}; known: prior, llm")


def build_scene(
    scan: Scan,
    scene_id: str,
    store: SceneStore,
    config: BuildConfig | None = None,
    progress: Progress | None = None,
    pool: EncoderPool | None = None,
) -> BuildResult:
    """Build a scene from a scan and write its bundle (replacing an older one atomically)."""
    from topofield.field.model import TopoFieldModel
    from topofield.field.train import Trainer, get_preset
    from topofield.targets.build import build_targets
    from topofield.topomap.config import MapConfig
    from topofield.topomap.mapping import build_topomap

    validate_scene_id(scene_id)
    config = config or BuildConfig()
    pool = pool or DEFAULT_POOL
    timings: dict[str, float] = {}
    t_all = time.perf_counter()

    def report(stage: str, frac: float) -> None:
        if progress is not None and progress(stage, frac) is False:
            raise BuildCancelled(f"build of {scene_id} cancelled during {stage}")

    report("encoders", 0.0)
    t0 = time.perf_counter()
    enc = pool.encoders(config.targets, config.device)
    timings["encoders"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    train_frames, test_frames = scan.split(config.targets.frame_step, config.targets.holdout_every)
    targets = build_targets(
        scan,
        config.targets,
        enc,
        train_frames,
        progress=lambda f: report("targets", 0.02 + 0.23 * f),
    )
    timings["targets"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    fc, tc = get_preset(config.preset)
    fkeys = {f.name for f in dataclasses.fields(fc)}
    tkeys = {f.name for f in dataclasses.fields(tc)}
    unknown = set(config.field_overrides) - fkeys - tkeys
    if unknown:
        raise ValueError(f"unknown field/training options {sorted(unknown)}")
    fc = dataclasses.replace(fc, **{k: v for k, v in config.field_overrides.items() if k in fkeys})
    tc = dataclasses.replace(
        tc, **{k: v for k, v in config.field_overrides.items() if k in tkeys}, progress=False
    )
    lo, hi = targets.xyz.min(axis=0), targets.xyz.max(axis=0)
    model = TopoFieldModel(fc, targets.head_dims(), (lo, hi), device=config.device, seed=tc.seed)
    trainer = Trainer(model, targets, tc, config.device)

    def on_step(p: Any) -> bool:
        frac = p.step / max(1, p.total_steps)
        if tc.max_seconds:
            frac = max(frac, min(1.0, p.elapsed_s / tc.max_seconds))
        report("train", 0.25 + 0.55 * frac)
        return True

    result = trainer.fit(progress_callback=on_step)
    model.eval()
    timings["train"] = time.perf_counter() - t0

    report("index", 0.8)
    t0 = time.perf_counter()
    embed = embed_fn(model)
    vocab = Vocabulary.build(
        targets.region_labels,
        targets.object_labels,
        enc.text,
        enc.region_text if "region" in targets.heads else None,
        enc.image if getattr(enc.image, "supports_text", False) else None,
        model.head_names,
        prompt=config.targets.prompt,
    )
    index = QueryIndex.build(
        embed,
        targets.xyz,
        config.index,
        region_fn=lambda feats: region_scores(feats, vocab, config.query.inference).index,
        device=config.device,
        model=model,
    )
    query = SceneQuery(embed, index, vocab, enc.text, enc.image, config.query)
    timings["index"] = time.perf_counter() - t0

    report("map", 0.85)
    t0 = time.perf_counter()
    occupancy = occupancy_from_scan(scan, train_frames, config.occupancy_resolution)
    map_config = dataclasses.replace(MapConfig(), **config.map_options)
    validator = _validator(config, enc.text)
    topomap = build_topomap(
        scan,
        query,
        occupancy,
        enc.text,
        validator,
        map_config,
        detector=enc.detector,
        frame_indices=train_frames,
    )
    timings["map"] = time.perf_counter() - t0

    metrics: dict[str, Any] = {
        "train": {
            "steps": result.steps,
            "samples": result.samples,
            "seconds": round(result.seconds, 2),
            "samples_per_second": round(result.samples_per_second, 1),
            "final_loss": result.final_loss,
            "stop_reason": result.stop_reason,
        },
        "targets": {"points": len(targets), "megabytes": round(targets.nbytes() / 1e6, 2)},
        "index": {"points": len(index), "megabytes": round(index.nbytes / 1e6, 2)},
        "topomap": topomap.counts(),
    }
    if config.evaluate:
        report("evaluate", 0.93)
        t0 = time.perf_counter()
        from topofield.evaluation.report import evaluate_scene
        from topofield.topomap.planning import Planner

        planner = Planner(topomap, occupancy, query, enc.text)
        ev = evaluate_scene(query, scan, train_frames, test_frames, topomap, planner)
        metrics["evaluation"] = ev
        timings["evaluate"] = time.perf_counter() - t0
    timings["total"] = time.perf_counter() - t_all
    build_seconds = timings["total"] - timings.get("evaluate", 0.0)

    report("write", 0.98)
    files: dict[str, Any] = {
        "field.safetensors": lambda p: model.save(p),
        "index.safetensors": index.to_bytes(),
        "vocab.safetensors": vocab_to_bytes(vocab),
        "topomap.json": topomap.to_json().encode(),
        "occupancy.png": occupancy.to_png_bytes(),
        "occupancy.json": json.dumps(occupancy.meta(), indent=1).encode(),
    }
    manifest = {
        "mode": config.mode,
        "preset": config.preset,
        "encoders": enc.describe(),
        "heads": model.head_dims,
        "config": {
            "build": {
                k: v for k, v in config.to_dict().items() if k not in ("targets", "index", "query")
            },
            "targets": config.targets.to_dict(),
            "field": fc.to_dict(),
            "train": tc.to_dict(),
            "index": dataclasses.asdict(config.index),
            "query": dataclasses.asdict(config.query),
            "map": dataclasses.asdict(map_config),
        },
        "scan": {
            "name": scan.name,
            "source": str(Path(scan.source).resolve()) if scan.source else None,
            "format": scan.format,
            "frames": len(scan),
            "train_frames": train_frames,
            "test_frames": test_frames,
            "bounds": [lo.tolist(), hi.tolist()],
        },
        "region_labels": targets.region_labels,
        "object_labels": targets.object_labels,
        "metrics": metrics,
        "build_seconds": round(build_seconds, 2),
        "timings": {k: round(v, 2) for k, v in timings.items()},
    }
    bundle = store.write(scene_id, files, manifest)
    report("done", 1.0)
    log.info("built scene %s in %.1f s", scene_id, timings["total"])
    return BuildResult(bundle, metrics, timings)
