"""Encoder throughput: ``python -m benchmarks encoders [--quick] [--no-clip] [--device cpu]``.

- the bundled sentence encoder (all-MiniLM-L6-v2), sentences/s at batch 1 and 32, each cold
  (every sentence new: a forward pass) and cached (:class:`CachedTextEncoder`, all hits);
- the appearance descriptor, images/s for 320x240 full views, 64x64 crops and 8x8 / 640x480;
- a randomly initialised CLIP with ViT-B/32's layer sizes, built from its config and loaded
  through :class:`ClipEncoder` (no download), images/s and texts/s: the compute cost of the
  paper's CLIP on this machine, not its quality.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from collections.abc import Callable

import numpy as np

from benchmarks.common import peak_rss_mb, table

LABELS = [
    "sink", "bed", "chair", "table", "lamp", "sofa", "towel", "mirror", "oven", "fridge",
    "toilet", "shelf", "desk", "plant", "rug", "door", "window", "cabinet", "tv", "pillow",
]  # fmt: skip
REGIONS = ["kitchen", "bathroom", "bedroom", "living room", "office", "hallway", "dining room"]


def _sentences(n: int) -> list[str]:
    out = [f"{a} in the {r}" for r in REGIONS for a in LABELS]
    out += [f"a {a} next to the {b} in the {r}" for r in REGIONS for a in LABELS for b in LABELS]
    if n > len(out):
        raise ValueError(f"at most {len(out)} distinct sentences")
    return out[:n]


def _rate(fn: Callable[[], object], items: int, repeat: int) -> float:
    """Items per second of the best of ``repeat`` timed calls (after one warm-up)."""
    fn()
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return items / best


def _text_rows(quick: bool, device: str) -> list[list[object]]:
    from topofield.perception import CachedTextEncoder, SbertTextEncoder

    t0 = time.perf_counter()
    enc = SbertTextEncoder(device=device, batch_size=32)
    load_s = time.perf_counter() - t0
    n1, n32 = (16, 64) if quick else (40, 160)
    pool = iter(_sentences(3 * (n1 + n32) + 64))
    enc.encode_texts(["warm up"])

    def cold(n: int, batch: int, repeat: int = 3) -> float:
        """Best of ``repeat`` runs, each over ``n`` sentences never seen (a forward pass each)."""
        best = 0.0
        for _ in range(repeat):
            texts = [next(pool) for _ in range(n)]
            t = time.perf_counter()
            for i in range(0, n, batch):
                enc.encode_texts(texts[i : i + batch])
            best = max(best, n / (time.perf_counter() - t))
        return best

    cached = CachedTextEncoder(enc)
    warm = _sentences(n32)
    cached.encode_texts(warm)

    def hits(batch: int) -> Callable[[], None]:
        def run() -> None:
            for i in range(0, len(warm), batch):
                cached.encode_texts(warm[i : i + batch])

        return run

    rows: list[list[object]] = [
        [
            "sbert all-MiniLM-L6-v2 (384-d)",
            "load (import + sha256 + weights)",
            "-",
            f"{load_s:.2f} s",
        ],
        ["sbert", "sentences/s, batch 1, cold", 1, cold(n1, 1)],
        ["sbert", "sentences/s, batch 32, cold", 32, cold(n32, 32)],
        ["sbert", "sentences/s, batch 1, cached", 1, _rate(hits(1), len(warm), 3)],
        ["sbert", "sentences/s, batch 32, cached", 32, _rate(hits(32), len(warm), 3)],
    ]
    return rows


def _appearance_rows(quick: bool) -> list[list[object]]:
    from topofield.perception import AppearanceEncoder

    enc = AppearanceEncoder()
    rng = np.random.default_rng(0)
    rows: list[list[object]] = []
    for label, shape, n in [
        ("320x240 full view", (240, 320), 20 if quick else 100),
        ("64x64 crop", (64, 64), 50 if quick else 300),
        ("8x8 crop", (8, 8), 50 if quick else 300),
        ("640x480 full view", (480, 640), 10 if quick else 50),
    ]:
        images = list(rng.integers(0, 256, (n, *shape, 3), dtype=np.uint8))
        rows.append(
            [
                "appearance (350-d)",
                f"images/s, {label}",
                n,
                _rate(lambda im=images: enc.encode_images(im), n, 3),
            ]
        )
    return rows


def _clip_rows(quick: bool, device: str) -> list[list[object]]:
    from topofield.perception import ClipEncoder, save_random_clip

    rng = np.random.default_rng(1)
    rows: list[list[object]] = []
    with tempfile.TemporaryDirectory(prefix="bench-clip-") as tmp:
        t0 = time.perf_counter()
        save_random_clip(os.path.join(tmp, "vit-b-32"), size="vit-b-32")
        t1 = time.perf_counter()
        enc = ClipEncoder(os.path.join(tmp, "vit-b-32"), device=device, batch_size=8)
        load_s = time.perf_counter() - t1
        what = "random CLIP ViT-B/32-sized (512-d), cost estimate only"
        rows.append([what, "build + save / load", "-", f"{t1 - t0:.1f} s / {load_s:.1f} s"])
        views = list(rng.integers(0, 256, (8, 240, 320, 3), dtype=np.uint8))
        repeat = 1 if quick else 3
        rows.append(
            [
                what,
                "images/s, batch 1, 320x240",
                1,
                _rate(lambda: enc.encode_images(views[:1]), 1, repeat),
            ]
        )
        rows.append(
            [
                what,
                "images/s, batch 8, 320x240",
                8,
                _rate(lambda: enc.encode_images(views), 8, repeat),
            ]
        )
        texts = _sentences(32)
        rows.append(
            [
                what,
                "texts/s, batch 32 (byte tokens)",
                32,
                _rate(lambda: enc.encode_texts(texts), 32, repeat),
            ]
        )
    return rows


def run(argv: list[str]) -> None:
    """Print a markdown table of encoder throughput on this machine."""
    parser = argparse.ArgumentParser(prog="python -m benchmarks encoders", description=__doc__)
    parser.add_argument("--quick", action="store_true", help="fewer items and repeats")
    parser.add_argument("--no-clip", action="store_true", help="skip the ViT-B/32-sized CLIP")
    parser.add_argument("--device", default="cpu", help="torch device for sbert and CLIP")
    args = parser.parse_args(argv)
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")

    import torch

    rows = _text_rows(args.quick, args.device) + _appearance_rows(args.quick)
    if not args.no_clip:
        rows += _clip_rows(args.quick, args.device)
    print(table(["encoder", "measure", "batch", "value"], rows))
    print(
        f"\n{os.cpu_count()} CPU cores, torch {torch.__version__} with {torch.get_num_threads()} "
        f"threads, device {args.device}; peak RSS {peak_rss_mb():.0f} MiB. Rates are the best of "
        "a few timed runs (sbert cold: each run on new sentences). The CLIP rows use random "
        "weights and a byte-level tokenizer (longer token sequences than the real BPE): they "
        "estimate the real ViT-B/32's compute cost, nothing about its embeddings."
    )
