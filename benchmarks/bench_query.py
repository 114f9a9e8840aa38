"""Query latency: position inference through the field, and text / image localization over
indexes of 10k, 100k and 1M points, beside the memory-bound floor of one pass over the features.

``python -m benchmarks query [--quick]``. The field is the ``cpu`` preset at its real size with
random weights (latency does not depend on the weights); the index holds random unit vectors
of the real head widths (semantic 384, visual 350) in the index's "auto" dtype, or (the
``hidden`` layout the ``cpu`` preset gets) random hidden features with the model's heads.
``layout + field`` is the service's region answer (issue 25,
:class:`~topofield.query.free_space.RegionLocator`): six drawn rooms tiling the floor looked up
in a 2 cm raster (the exact polygon test in edge cells), the field only outside every room.
"""

from __future__ import annotations

import sys
import time

import numpy as np
import torch

from benchmarks.common import pct, table, time_calls


def _read_bandwidth_gbs(nbytes: int = 1 << 29) -> float:
    """Measured read bandwidth (bytes read per second by a sum over a large buffer), GB/s."""
    a = torch.ones(nbytes // 4, dtype=torch.float32)
    times = time_calls(lambda: a.sum(), repeat=7, warmup=2)
    return a.numel() * a.element_size() / float(np.min(times)) / 1e9


def _matmul_gflops(n: int = 2048) -> float:
    """Measured float32 matrix-multiply rate (an n x n x n product), GFLOP/s."""
    a, b = torch.randn(n, n), torch.randn(n, n)
    times = time_calls(lambda: a @ b, repeat=5, warmup=2)
    return 2 * n**3 / float(np.min(times)) / 1e9


def run(argv: list[str]) -> None:
    from topofield.field.model import TopoFieldModel
    from topofield.field.train import get_preset
    from topofield.perception import get_image_encoder, get_text_encoder
    from topofield.query import QueryIndex, SceneQuery, Vocabulary
    from topofield.query.index import LinearHead, resolve_dtype
    from topofield.query.localize import LocalizeConfig, localize

    quick = "--quick" in argv
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    threads = torch.get_num_threads()
    fc, _ = get_preset("cpu")
    dims = {"visual": 350, "region": 384, "semantic": 384}
    model = TopoFieldModel(fc, dims, (np.zeros(3), np.array([10.0, 8.0, 2.6])))
    model.eval()
    text = get_text_encoder("sbert")
    image = get_image_encoder("appearance")
    regions = ["kitchen", "bathroom", "bedroom", "living room", "hallway", "office"]
    vocab = Vocabulary.build(regions, ["sink", "bed"], text, text, None, list(dims))

    def embed(p: np.ndarray) -> dict[str, np.ndarray]:
        return {k: v.numpy() for k, v in model.embed(p).items()}

    bw = _read_bandwidth_gbs()
    dtype = resolve_dtype("auto")
    print(f"threads: {threads}; measured read bandwidth {bw:.1f} GB/s; index dtype {dtype}\n")

    # --- position inference ---------------------------------------------------------------
    small = QueryIndex(
        np.zeros((1, 3), np.float32), {"semantic": torch.zeros(1, 384, dtype=torch.bfloat16)}
    )
    by_heads = SceneQuery(embed, small, vocab, text, image)  # head outputs, then cosines
    by_hidden = SceneQuery(embed, small, vocab, text, image, model=model)  # the default
    gflops = _matmul_gflops()
    enc = model.encoding
    levels, feats = enc.levels, enc.features_per_level
    width = model.heads["semantic"].in_features
    mlp_in = levels * feats
    # multiply-adds per point: the MLP (input -> width per hidden layer) and the one product
    # of the hidden features with [R^T per compared head | W^T V for every label]
    n_heads = 2  # region + semantic (the default fusion)
    labels = len(regions) * n_heads
    macs = mlp_in * width + (fc.mlp_depth - 1) * width * width + width * (n_heads * width + labels)
    gather_bytes = levels * 8 * feats * 4  # the 8 corner rows of every level
    print(
        f"position inference floor per point: the {levels} levels x 8 corner rows "
        f"({gather_bytes} B of {feats} floats) gathered from the hash table at the rate this "
        "machine gathers those very rows (an unweighted embedding_bag over the points' real "
        "corner indices, in cache-sized chunks: random rows cost whole cache lines, so this is "
        "slower than the read bandwidth) + "
        f"{2 * macs / 1e3:.1f} kFLOP at the measured matmul rate {gflops:.0f} GFLOP/s\n"
    )

    def gather_seconds(x: torch.Tensor, reps: int) -> float:
        """p50 seconds of gathering (and summing, 8 rows at a time) the corner rows of x."""
        with torch.no_grad():
            idx = enc.corners(x.float().clamp(0, 1))[0].reshape(-1, 8)
        chunk = 16384 * levels

        def gather() -> None:
            for s in range(0, len(idx), chunk):
                torch.nn.functional.embedding_bag(idx[s : s + chunk], enc.table, mode="sum")

        return pct(time_calls(gather, repeat=reps, warmup=1), 50)

    # issue 25: the service's answer, a layout of six rooms tiling the 10 x 8 m floor (a 2 cm
    # lookup raster, the exact polygon test along edges) and the field outside it: the points
    # are uniform over the floor, so all but the edge cells answer by lookup
    from topofield.query.free_space import RegionLocator
    from topofield.scan.regions import RegionLayout

    layout = RegionLayout.from_boxes(
        [
            (r, 10 / 3 * (i % 3), 4.0 * (i // 3), 10 / 3 * (i % 3 + 1), 4.0 * (i // 3 + 1))
            for i, r in enumerate(regions)
        ]
    )
    locator = RegionLocator(by_hidden, layout, bounds=(np.zeros(3), np.array([10.0, 8.0, 2.6])))
    locator.raster()

    rows = []
    sizes = (1, 1000, 100_000) if quick else (1, 1000, 10_000, 100_000)
    for n in sizes:
        pts = rng.uniform([0, 0, 0], [10, 8, 2.6], size=(n, 3)).astype(np.float32)
        reps = 3 if quick else (7 if n >= 100_000 else 30 if n >= 10_000 else 200)
        unit = model.normalise(torch.from_numpy(pts))
        floor_ms = (gather_seconds(unit, reps) + n * 2 * macs / (gflops * 1e9)) * 1e3
        for name, fn in (
            ("head outputs", by_heads.regions),
            ("hidden features", by_hidden.regions),
            ("layout + field", locator.locate),
        ):
            t = time_calls(lambda pts=pts, fn=fn: fn(pts), repeat=reps, warmup=2)
            rows.append(
                [
                    "position -> region",
                    name,
                    f"{n:,}",
                    pct(t, 50) * 1e3,
                    pct(t, 99) * 1e3,
                    n / pct(t, 50),
                    floor_ms,
                    pct(t, 50) * 1e3 / floor_ms,
                ]
            )
        # where the time of the default path goes (largest size only)
        if n == sizes[-1]:
            x = torch.from_numpy(pts)
            with torch.no_grad():
                t_enc = time_calls(lambda x=x: enc(model.normalise(x)), repeat=reps)
                e = enc(model.normalise(x))
                t_mlp = time_calls(lambda e=e: model.mlp(e), repeat=reps)
    print(
        table(
            ["query", "path", "points", "p50 ms", "p99 ms", "points/s", "floor ms", "x floor"],
            rows,
        )
    )
    print(
        f"\nAt {sizes[-1]:,} points the hidden-feature path spends {pct(t_enc, 50) * 1e3:.1f} ms "
        f"in the hash-grid encoding and {pct(t_mlp, 50) * 1e3:.1f} ms in the MLP (p50); the rest "
        "is the label product, the softmax and the checks."
    )

    # --- localization ------------------------------------------------------------------------
    print()
    rows = []
    qvec = text.encode_texts(["sink in the bathroom"])[0]
    view = image.encode_images([rng.integers(0, 255, (240, 320, 3), dtype=np.uint8)])[0]
    t_text = time_calls(
        lambda: text.encode_texts([f"cup in the room {time.perf_counter()}"]), repeat=20
    )
    t_img = time_calls(
        lambda: image.encode_images([rng.integers(0, 255, (240, 320, 3), dtype=np.uint8)]),
        repeat=10,
    )
    sizes = (10_000, 100_000) if quick else (10_000, 100_000, 1_000_000)
    width = model.heads["semantic"].in_features
    # the default layout for this preset ("hidden": the field's last hidden features, fp32) at
    # every size; the per-head layout at 100k in the device's half dtype and in fp32 beside it
    runs = [(m, "hidden", torch.float32) for m in sizes]
    runs += [(100_000, "heads", dtype)] + (
        [(100_000, "heads", torch.float32)] if dtype != torch.float32 else []
    )
    for m, layout, dt in runs:
        pts = rng.uniform([0, 0, 0], [10, 8, 2.6], size=(m, 3)).astype(np.float32)
        reg = rng.integers(0, 6, m).astype(np.int16)
        if layout == "hidden":
            hidden = torch.relu(torch.randn(m, width))
            linear = {
                head: LinearHead(
                    model.heads[head].weight.detach().float(),
                    model.heads[head].bias.detach().float(),
                    torch.rand(m) + 0.5,
                )
                for head in ("semantic", "visual")
            }
            index = QueryIndex(pts, None, reg, hidden=hidden, linear=linear)
        else:
            feats = {
                head: torch.nn.functional.normalize(torch.randn(m, d), dim=1).to(dt)
                for head, d in (("semantic", 384), ("visual", 350))
            }
            index = QueryIndex(pts, feats, reg)
        cfg = LocalizeConfig()
        for kind, head, vec in (("text", "semantic", qvec), ("image", "visual", view)):
            if layout == "hidden":
                assert index.hidden_t is not None
                nbytes = index.hidden_t.numel() * index.hidden_t.element_size()
                what = f"hidden {width} x fp32"
            else:
                f = index.features[head]
                nbytes = f.numel() * f.element_size()
                what = f"{head} {f.shape[1]} x {str(dt).replace('torch.', '')}"
            floor_ms = nbytes / (bw * 1e9) * 1e3  # one read pass over what the query reads
            mv = time_calls(
                lambda index=index, head=head, vec=vec: index.similarity(head, vec),
                repeat=5 if quick else 20,
            )
            loc = time_calls(
                lambda index=index, head=head, vec=vec, cfg=cfg: localize(
                    index, {head: (1.0, vec)}, regions, cfg
                ),
                repeat=5 if quick else 20,
            )
            rows.append(
                [
                    f"{kind} localization",
                    f"{m:,}",
                    what,
                    f"{nbytes / 1e6:.0f}",
                    floor_ms,
                    pct(mv, 50) * 1e3,
                    pct(loc, 50) * 1e3,
                    pct(loc, 99) * 1e3,
                    pct(loc, 50) * 1e3 / floor_ms,
                ]
            )
    print(
        table(
            [
                "query",
                "indexed points",
                "matrix read",
                "MB",
                "floor ms",
                "matvec p50 ms",
                "localize p50 ms",
                "localize p99 ms",
                "ratio to floor",
            ],
            rows,
        )
    )
    print(
        f"\nquery encoding (not in the rows above): sentence encoder p50 {pct(t_text, 50) * 1e3:.1f} ms, appearance 320x240 p50 {pct(t_img, 50) * 1e3:.1f} ms"
    )


if __name__ == "__main__":
    run(sys.argv[1:])
