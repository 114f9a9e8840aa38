"""Field training throughput: samples/s and peak RSS per preset, batch size and optimisation.

Each configuration runs in its own process (so peak RSS is its own) on synthetic LOP targets shaped
like the default apartment (1M points; visual 512-d x 300 rows, region 384-d x 6, semantic 384-d
x 60); samples/s come from the best timed step (the least disturbed by other load on a shared
machine), the median step is shown beside it. For the small ``cpu`` preset the variants are also
run interleaved round-robin in one process, which gives robust ratios on a noisy machine. The
optimisations are switched on one after another, so each row shows what one adds:

- ``baseline``: dense B x B loss, plain-lookup table gradient, torch's default Adam, fp32;
- ``+grouped loss``: the exact loss over distinct (target, label) pairs;
- ``+buffered grad``: the hash table's gradient through a kept buffer (no 513 MB zero-fill);
- ``+fused Adam``: ``torch.optim.Adam(fused=True)``;
- ``+factored heads (auto)``: cosines in the heads' input space, where the MLP width is below the
  head dims (the ``cpu`` preset; a no-op for ``paper``, whose width 600 exceeds its head dims);
- ``+lazy table Adam``: only looked-up table rows updated (changes the optimizer; opt-in);
- ``+bf16``: bf16 autocast of the MLP/heads on top of the default optimisations.

Usage: ``python -m benchmarks train [--presets cpu,paper] [--steps N] [--quick]``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from typing import Any

VARIANTS: list[tuple[str, dict[str, Any]]] = [
    (
        "baseline",
        dict(
            loss_implementation="dense",
            backward="autograd",
            fused_adam=False,
            factored_heads=False,
            bf16=False,
        ),
    ),
    (
        "+grouped loss",
        dict(backward="autograd", fused_adam=False, factored_heads=False, bf16=False),
    ),
    ("+buffered grad", dict(fused_adam=False, factored_heads=False, bf16=False)),
    ("+fused Adam", dict(factored_heads=False, bf16=False)),
    ("+factored heads (auto)", dict(bf16=False)),
    ("+lazy table Adam", dict(bf16=False, lazy_table_adam=True)),
    ("+bf16", dict(bf16=True)),
]

# Batch sizes per preset: the preset's own plus one other.
BATCHES = {"cpu": [2048, 4096], "paper": [4096, 12544]}


def synthetic_targets(n: int, seed: int = 0):  # type: ignore[no-untyped-def]
    """Random LOP targets with the apartment's shapes (throughput only; nothing to learn)."""
    import numpy as np

    from topofield.targets.types import HeadTargets, LOPTargets

    rng = np.random.default_rng(seed)

    def head(rows: int, dim: int) -> HeadTargets:
        table = rng.standard_normal((rows, dim)).astype(np.float32)
        table /= np.linalg.norm(table, axis=1, keepdims=True)
        index = rng.integers(0, rows, n).astype(np.int32)
        weight = rng.uniform(0.2, 1.0, n).astype(np.float32)
        return HeadTargets(table, index, weight, index.astype(np.int64))

    xyz = (rng.random((n, 3)) * [10.0, 8.0, 2.6]).astype(np.float32)
    return LOPTargets(
        xyz=xyz,
        heads={"visual": head(300, 512), "region": head(6, 384), "semantic": head(60, 384)},
        region_id=rng.integers(0, 6, n),
        instance_id=np.zeros(n, np.int64),
        frame_index=np.zeros(n, np.int32),
    )


def _trainer(preset: str, batch: int, options: dict[str, Any], targets):  # type: ignore[no-untyped-def]
    import dataclasses

    from topofield.field import TopoFieldModel, Trainer, get_preset

    fc, tc = get_preset(preset)
    field_keys = {f.name for f in dataclasses.fields(fc)}
    fc = dataclasses.replace(fc, **{k: v for k, v in options.items() if k in field_keys})
    tc = dataclasses.replace(
        tc,
        batch_size=batch,
        progress=False,
        log_every=0,
        max_seconds=None,
        **{k: v for k, v in options.items() if k not in field_keys},
    )
    model = TopoFieldModel(fc, targets.head_dims(), (targets.xyz.min(0), targets.xyz.max(0)))
    return Trainer(model, targets, tc, device="cpu")


def measure(spec: dict[str, Any]) -> dict[str, Any]:
    """Time training steps in this process.

    ``spec["options"]`` holds one variant's options, or ``spec["variants"]`` a list of them: then
    all trainers are built and their steps interleaved round-robin, so that other load on a shared
    machine hits every variant alike (peak RSS is then that of all of them together).
    """
    import numpy as np
    import torch

    from benchmarks.common import peak_rss_mb

    if spec.get("threads"):
        torch.set_num_threads(int(spec["threads"]))
    targets = synthetic_targets(spec["points"])
    variants = spec["variants"] if "variants" in spec else [spec["options"]]
    trainers = [_trainer(spec["preset"], spec["batch"], opts, targets) for opts in variants]
    for trainer in trainers:
        for _ in range(spec["warmup"]):
            trainer.train_step()
    times: list[list[float]] = [[] for _ in trainers]
    for _ in range(spec["steps"]):
        for i, trainer in enumerate(trainers):
            t0 = time.perf_counter()
            trainer.train_step()
            times[i].append(time.perf_counter() - t0)
    results = []
    for trainer, ts in zip(trainers, times, strict=True):
        best, median = float(np.min(ts)), float(np.median(ts))
        results.append(
            {
                "samples_s": spec["batch"] / best,
                "step_ms": best * 1000,
                "median_ms": median * 1000,
                "rss_mb": peak_rss_mb(),
                "params_m": trainer.model.num_parameters / 1e6,
                "threads": torch.get_num_threads(),
                "bf16": trainer.bf16,
            }
        )
    return {"results": results} if "variants" in spec else results[0]


def _run_child(spec: dict[str, Any], timeout: float) -> dict[str, Any] | str:
    cmd = [sys.executable, "-m", "benchmarks.bench_train", "--child", json.dumps(spec)]
    try:
        proc = subprocess.run(
            cmd, capture_output=True, text=True, timeout=timeout, env=os.environ.copy()
        )
    except subprocess.TimeoutExpired:
        return f"timeout > {timeout:.0f} s"
    if proc.returncode != 0:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:] or ["?"]
        return f"failed: {tail[0][:80]}"
    for line in reversed(proc.stdout.splitlines()):
        if line.startswith("{"):
            return json.loads(line)
    return "no result"


def _row(preset: str, batch: int, name: str, res: dict[str, Any] | str, rss: bool) -> list[object]:
    if isinstance(res, str):
        return [preset, batch, name, res, "", ""] + (["", ""] if rss else [])
    row: list[object] = [
        preset,
        batch,
        name,
        f"{res['samples_s']:,.0f}",
        f"{res['step_ms']:.0f}",
        f"{res['median_ms']:.0f}",
    ]
    if rss:
        row += [f"{res['rss_mb']:,.0f}", f"{res['params_m']:.1f}"]
    return row


def run(argv: list[str]) -> None:
    from benchmarks.common import table

    ap = argparse.ArgumentParser(
        prog="python -m benchmarks train", description=__doc__.split("\n")[0]
    )
    ap.add_argument("--presets", default="cpu,paper", help="comma-separated preset names")
    ap.add_argument(
        "--batches", default=None, help="comma-separated batch sizes (default: per preset)"
    )
    ap.add_argument(
        "--steps", type=int, default=None, help="timed steps (default: cpu 10, paper 4)"
    )
    ap.add_argument("--points", type=int, default=1_000_000, help="synthetic target points")
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    ap.add_argument("--variants", default=None, help="comma-separated variant names (default: all)")
    ap.add_argument("--quick", action="store_true", help="cpu preset, its batch size, 3 steps")
    ap.add_argument(
        "--interleave", default="cpu", help="presets also run interleaved ('' for none)"
    )
    ap.add_argument("--timeout", type=float, default=600.0, help="seconds per configuration")
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)

    if args.child is not None:
        print(json.dumps(measure(json.loads(args.child))), flush=True)
        return

    presets = ["cpu"] if args.quick else [p.strip() for p in args.presets.split(",") if p.strip()]
    wanted = None if args.variants is None else {v.strip() for v in args.variants.split(",")}
    chosen = [(n, o) for n, o in VARIANTS if wanted is None or n in wanted]

    def batches_of(preset: str) -> list[int]:
        if args.batches:
            return [int(b) for b in args.batches.split(",")]
        default = BATCHES.get(preset, [4096])
        return default[-1:] if args.quick else default

    rows: list[list[object]] = []
    for preset in presets:
        steps = args.steps or (3 if args.quick else 4 if preset == "paper" else 10)
        for batch in batches_of(preset):
            for name, options in chosen:
                # The dense B x B loss at the paper's batch costs ~10 GB and a minute per step.
                huge = name == "baseline" and batch > 8192
                spec = dict(
                    preset=preset,
                    batch=batch,
                    options=options,
                    steps=1 if huge else steps,
                    warmup=0 if huge else 1,
                    points=args.points,
                    threads=args.threads,
                )
                rows.append(_row(preset, batch, name, _run_child(spec, args.timeout), rss=True))
                print(" | ".join(str(v) for v in rows[-1]), file=sys.stderr, flush=True)

    headers = ["preset", "batch", "variant", "samples/s", "ms/step (best)", "ms/step (median)"]
    print(table([*headers, "peak RSS MB", "params M"], rows))

    interleaved = [p.strip() for p in args.interleave.split(",") if p.strip() in presets]
    irows: list[list[object]] = []
    for preset in interleaved:
        for batch in batches_of(preset):
            spec = dict(
                preset=preset,
                batch=batch,
                variants=[o for _, o in chosen],
                steps=args.steps or (3 if args.quick else 10),
                warmup=1,
                points=args.points,
                threads=args.threads,
            )
            res = _run_child(spec, args.timeout * len(chosen))
            for k, (name, _) in enumerate(chosen):
                irows.append(
                    _row(
                        preset,
                        batch,
                        name,
                        res if isinstance(res, str) else res["results"][k],
                        rss=False,
                    )
                )
    if irows:
        print("\nThe same variants interleaved round-robin in one process:\n")
        print(table(headers, irows))

    import torch

    from topofield.field.train import bf16_supported, resolve_bf16

    print(
        f"\nbf16: native on this CPU {'yes' if bf16_supported('cpu') else 'no'}; the trainer's "
        f"default (bf16=None) is {'on' if resolve_bf16('cpu') else 'off'} here."
    )
    print(
        f"{os.cpu_count()} CPUs ({torch.backends.cpu.get_cpu_capability()}), torch {torch.__version__}, "
        f"{args.threads or torch.get_num_threads()} threads; {args.points:,} target points. "
        "Variants are cumulative top to bottom, except +bf16, which adds bf16 autocast to the "
        "default settings (lazy table Adam off)."
    )


if __name__ == "__main__":
    run(sys.argv[1:])
