"""Save and load LOP targets (safetensors tensors + JSON metadata, no pickles)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from safetensors.numpy import load_file, save

from topofield.atomic_files import atomic_write_bytes
from topofield.errors import BundleError
from topofield.targets.types import HeadTargets, LOPTargets

__all__ = ["load_targets", "save_targets"]

_FIELDS = ("table", "index", "weight", "label")


def save_targets(targets: LOPTargets, path: str | Path) -> None:
    tensors: dict[str, np.ndarray] = {
        "xyz": targets.xyz,
        "region_id": targets.region_id,
        "instance_id": targets.instance_id,
        "frame_index": targets.frame_index,
    }
    texts: dict[str, list[str] | None] = {}
    for name, head in targets.heads.items():
        for f in _FIELDS:
            tensors[f"{name}.{f}"] = np.ascontiguousarray(getattr(head, f))
        texts[name] = head.texts
    meta = {
        "heads": json.dumps(list(targets.heads)),
        "texts": json.dumps(texts),
        "region_labels": json.dumps(targets.region_labels),
        "object_labels": json.dumps(targets.object_labels),
        "mode": targets.mode,
    }
    atomic_write_bytes(
        Path(path), save({k: np.ascontiguousarray(v) for k, v in tensors.items()}, metadata=meta)
    )


def load_targets(path: str | Path) -> LOPTargets:
    from safetensors import safe_open

    path = Path(path)
    try:
        with safe_open(str(path), framework="numpy") as fh:
            meta = fh.metadata() or {}
        arrays = load_file(str(path))
        heads = json.loads(meta["heads"])
        texts = json.loads(meta["texts"])
        return LOPTargets(
            xyz=arrays["xyz"],
            heads={
                # _FIELDS: the array fields, in HeadTargets' order (mypy cannot count a *generator)
                h: HeadTargets(*(arrays[f"{h}.{f}"] for f in _FIELDS), texts=texts.get(h))  # type: ignore[misc, arg-type]
                for h in heads
            },
            region_id=arrays["region_id"],
            instance_id=arrays["instance_id"],
            frame_index=arrays["frame_index"],
            region_labels=json.loads(meta["region_labels"]),
            object_labels=json.loads(meta["object_labels"]),
            mode=meta["mode"],
        )
    except FileNotFoundError as exc:
        raise BundleError(f"{path}: targets file not found") from exc
    except (KeyError, ValueError, OSError, json.JSONDecodeError) as exc:
        raise BundleError(f"{path}: cannot read targets ({exc})") from exc
