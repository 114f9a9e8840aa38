"""The GPU check: on a CUDA machine, the library's device paths, training throughput and one build.

``python -m benchmarks gpu [--device cuda] [--quick] [--paper-seconds 60] [--out FILE]``.

One script, within 8 minutes on one GPU, for the day a GPU is lent:

1. **environment**: torch, CUDA, the device's name and memory, whether tiny-cuda-nn imports;
2. **training step**: the ``cpu`` preset's trainer on synthetic LOP targets on the device
   (finite, falling loss), and the trained field's head outputs on the device against a CPU copy
   of it (float32 on both: the largest difference is printed, and must stay below 1e-3);
3. **tcnn**: the same steps through the tiny-cuda-nn hash grid, when ``tinycudann`` installs
   (else the reason it does not);
4. **throughput**: training samples/s of the ``cpu`` preset (20 s) and of the ``paper`` preset
   (60 s) on synthetic targets shaped like the default apartment (aims on one H100: >= 1M and
   >= 200k samples/s);
5. **build**: the default apartment (6 rooms, 150 frames, 320x240) rendered and built with the
   ``cpu`` preset on the device — region and text accuracy, build time — then the scene loaded
   on the device and on the CPU: region inference of 10k points and a text localization must
   agree (index build and queries on the device).

Each step's outcome goes into one table at the end (and, with ``--out``, a JSON file); a step
that fails is reported and the next one still runs. Without CUDA the script says so and stops
unless ``--device cpu`` is given: then every step runs on the CPU at a small size (``--quick``),
which is how the test suite checks that the script itself works.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

from benchmarks.common import table

AIMS = {"cpu": 1_000_000, "paper": 200_000}
"""Training samples/s aimed at on one H100 (issue 16)."""


class Steps:
    """Runs named steps, keeps their outcomes, never lets one failure stop the rest."""

    def __init__(self) -> None:
        self.rows: list[dict[str, Any]] = []

    def run(self, name: str, fn: Callable[[], dict[str, Any]]) -> dict[str, Any] | None:
        print(f"\n### {name}", flush=True)
        t0 = time.perf_counter()
        try:
            res = fn()
        except Exception as exc:  # a failed step is a result, not the end of the check
            traceback.print_exc()
            res, ok = {"error": f"{type(exc).__name__}: {exc}"}, False
        else:
            ok = bool(res.pop("ok", True))
        seconds = time.perf_counter() - t0
        self.rows.append({"step": name, "ok": ok, "seconds": round(seconds, 1), **res})
        print(json.dumps(self.rows[-1], default=str), flush=True)
        return res if ok else None


def _environment(device: str) -> dict[str, Any]:
    import torch

    from topofield.field.tcnn import tcnn_unavailable_reason
    from topofield.field.train import resolve_bf16

    dev = torch.device(device)
    out: dict[str, Any] = {
        "torch": torch.__version__,
        "cuda": torch.version.cuda,
        "device": device,
        "bf16": resolve_bf16(dev),
        "tcnn": tcnn_unavailable_reason(dev) or "available",
    }
    if dev.type == "cuda":
        props = torch.cuda.get_device_properties(dev)
        out["name"] = props.name
        out["memory_gib"] = round(props.total_memory / 2**30, 1)
    return out


def _trainer(preset: str, device: str, points: int, **field: Any):  # type: ignore[no-untyped-def]
    import dataclasses

    from benchmarks.bench_train import synthetic_targets
    from topofield.field import TopoFieldModel, Trainer, get_preset

    fc, tc = get_preset(preset)
    fc = dataclasses.replace(fc, **field)
    tc = dataclasses.replace(tc, progress=False, log_every=0, max_seconds=None)
    targets = synthetic_targets(points)
    model = TopoFieldModel(fc, targets.head_dims(), (targets.xyz.min(0), targets.xyz.max(0)))
    return Trainer(model, targets, tc, device=device), targets


def _training_step(device: str, steps: int, **field: Any) -> dict[str, Any]:
    import numpy as np
    import torch

    torch.manual_seed(0)  # a fixed start: the falling-loss check does not depend on luck
    trainer, targets = _trainer("cpu", device, 200_000, **field)
    losses = [trainer.train_step()[0] for _ in range(steps)]
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    first, last = float(np.mean(losses[:3])), float(np.mean(losses[-3:]))
    model = trainer.model.eval()
    pts = targets.xyz[:4096]
    with torch.no_grad():
        here = {k: v.float().cpu() for k, v in model.embed(pts, normalise=False).items()}
    out: dict[str, Any] = {
        "steps": steps,
        "loss_first": round(first, 4),
        "loss_last": round(last, 4),
    }
    ok = bool(np.isfinite(losses).all() and last < first)
    if field.get("implementation") != "tcnn":  # a CPU copy exists only for the torch grid
        import copy

        cpu_model = copy.deepcopy(model).to("cpu")
        with torch.no_grad():
            there = cpu_model.embed(pts, normalise=False)
        diff = max(float((here[k] - there[k].float()).abs().max()) for k in here)
        out["max_abs_diff_vs_cpu"] = diff
        ok = ok and diff < 1e-3
    out["ok"] = ok
    return out


def _throughput(
    preset: str, device: str, seconds: float, points: int, **field: Any
) -> dict[str, Any]:
    import torch

    trainer, _ = _trainer(preset, device, points, **field)
    sync = torch.cuda.synchronize if device.startswith("cuda") else (lambda: None)
    for _ in range(3):
        trainer.train_step()
    sync()
    steps, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        trainer.train_step()
        steps += 1
    sync()
    elapsed = time.perf_counter() - t0
    rate = steps * trainer.config.batch_size / elapsed
    return {
        "preset": preset,
        "batch": trainer.config.batch_size,
        "steps": steps,
        "samples_per_s": round(rate),
        "aim_on_h100": AIMS[preset],
        "bf16": trainer.bf16,
        **({"field_overrides": field} if field else {}),
    }


def _build(device: str, quick: bool, workdir: Path) -> dict[str, Any]:
    import numpy as np

    from topofield.pipeline import BuildConfig, build_scene
    from topofield.scan.formats import read_native
    from topofield.scan.synthetic import SyntheticConfig, write_synthetic_scan
    from topofield.scene import Scene
    from topofield.store import SceneStore

    cfg = SyntheticConfig(seed=101)
    if quick:
        cfg = SyntheticConfig(seed=3, rooms=4, frames=40, width=128, height=96)
    t0 = time.perf_counter()
    scan_dir = write_synthetic_scan(workdir / "apartment", cfg)
    render_s = time.perf_counter() - t0
    store = SceneStore(workdir / "store")
    config = BuildConfig(device=device).with_max_seconds(3.0 if quick else None)
    res = build_scene(read_native(scan_dir), "apartment", store, config)
    ev = res.metrics.get("evaluation", {})
    on_device = Scene.load(store, "apartment", device=device)
    on_cpu = Scene.load(store, "apartment", device="cpu")
    lo, hi = (np.array(b) for b in on_cpu.manifest.scan.bounds)
    pts = np.random.default_rng(0).uniform(lo, hi, size=(10_000, 3))
    a, b = on_device.query.regions(pts), on_cpu.query.regions(pts)
    agree = float((a.index == b.index).mean())
    prob_diff = float(np.abs(a.probabilities - b.probabilities).max())
    text = "sofa in the living room"
    la, lb = on_device.query.localize_text(text), on_cpu.query.localize_text(text)
    top_a = la.clusters[0].region if la.clusters else None
    top_b = lb.clusters[0].region if lb.clusters else None
    return {
        "render_s": round(render_s, 1),
        "build_s": round(res.timings.get("total", sum(res.timings.values())), 1),
        "timings": {k: round(v, 1) for k, v in res.timings.items()},
        "train_samples_per_s": res.metrics.get("train", {}).get("samples_per_second"),
        "region_accuracy": ev.get("region_accuracy"),
        "text_accuracy": ev.get("text_accuracy"),
        "regions_agree_device_vs_cpu": agree,
        "max_prob_diff_device_vs_cpu": prob_diff,
        "localize_top_region": [top_a, top_b],
        "ok": agree >= 0.999 and prob_diff < 1e-3 and top_a == top_b,
    }


def run(argv: list[str]) -> None:
    ap = argparse.ArgumentParser(prog="python -m benchmarks gpu", description=__doc__)
    ap.add_argument("--device", default=None, help="cuda (default when available) or cpu")
    ap.add_argument("--quick", action="store_true", help="small sizes (the CPU self-check)")
    ap.add_argument("--paper-seconds", type=float, default=None, help="paper preset training")
    ap.add_argument("--skip-build", action="store_true", help="leave out the apartment build")
    ap.add_argument("--out", default=None, help="write the results as JSON here")
    args = ap.parse_args(argv)

    import torch

    device = args.device or ("cuda" if torch.cuda.is_available() else None)
    if device is None:
        print(
            "no CUDA device here (torch.cuda.is_available() is False): nothing to check. "
            "Run it on a GPU machine, or pass --device cpu --quick to run its steps on the CPU."
        )
        raise SystemExit(2)
    if device.startswith("cuda") and not torch.cuda.is_available():
        print(f"--device {device}: CUDA is not available in this torch build ({torch.__version__})")
        raise SystemExit(2)
    quick = args.quick
    paper_s = args.paper_seconds if args.paper_seconds is not None else (2.0 if quick else 60.0)
    cpu_s = 2.0 if quick else 20.0
    points = 200_000 if quick else 1_000_000
    steps = Steps()
    t0 = time.perf_counter()
    steps.run("environment", lambda: _environment(device))
    steps.run("training step", lambda: _training_step(device, 10 if quick else 50))
    from topofield.field.tcnn import tcnn_unavailable_reason

    reason = tcnn_unavailable_reason(torch.device(device))
    if reason is None:
        steps.run("tcnn training step", lambda: _training_step(device, 50, implementation="tcnn"))
    else:
        steps.rows.append({"step": "tcnn training step", "ok": None, "skipped": reason})
        print(f"\n### tcnn training step\nskipped: {reason}")
    steps.run("throughput cpu preset", lambda: _throughput("cpu", device, cpu_s, points))
    # --quick (the CPU self-check) shrinks the paper preset's 18 x 2^20-row table, which with
    # Adam's state needs ~2.4 GB; its rate is then not the paper preset's (the row says so)
    small = {"log2_hashmap_size": 14} if quick else {}
    steps.run(
        "throughput paper preset", lambda: _throughput("paper", device, paper_s, points, **small)
    )
    if not args.skip_build:
        with tempfile.TemporaryDirectory(prefix="bench-gpu-") as tmp:
            steps.run("build default apartment", lambda: _build(device, quick, Path(tmp)))
    total = time.perf_counter() - t0

    print()
    rows = []
    for r in steps.rows:
        detail = {k: v for k, v in r.items() if k not in ("step", "ok", "seconds")}
        ok = "skipped" if r["ok"] is None else ("ok" if r["ok"] else "FAILED")
        rows.append([r["step"], ok, r.get("seconds", ""), json.dumps(detail, default=str)[:160]])
    print(table(["step", "result", "seconds", "detail"], rows))
    print(f"\ntotal {total:.0f} s on {device}")
    if args.out:
        Path(args.out).write_text(json.dumps({"total_s": total, "steps": steps.rows}, indent=1))
    if any(r["ok"] is False for r in steps.rows):
        raise SystemExit(1)


if __name__ == "__main__":
    run(sys.argv[1:])
