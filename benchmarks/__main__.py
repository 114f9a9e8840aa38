"""Run benchmarks: ``python -m benchmarks`` (all) or ``python -m benchmarks NAME [args]``."""

from __future__ import annotations

import importlib
import pkgutil
import sys
import time
from pathlib import Path


def available() -> list[str]:
    here = Path(__file__).parent
    return sorted(
        m.name[len("bench_") :]
        for m in pkgutil.iter_modules([str(here)])
        if m.name.startswith("bench_")
    )


def main(argv: list[str]) -> int:
    # as the `topofield` CLI (and so `topofield serve`) does, before numpy loads: OpenBLAS's
    # workers otherwise spin ~50 ms after every call, stealing the other process's cores in the
    # benchmarks that time a service beside the in-process call
    from topofield.threads import configure_threads

    configure_threads()
    names = available()
    if argv and argv[0] in ("-h", "--help"):
        print(f"usage: python -m benchmarks [NAME [args...]]; names: {', '.join(names)}")
        return 0
    if argv:
        if argv[0] not in names:
            print(f"unknown benchmark {argv[0]!r}; known: {', '.join(names)}", file=sys.stderr)
            return 2
        module = importlib.import_module(f"benchmarks.bench_{argv[0]}")
        if any(a in ("-h", "--help") for a in argv[1:]):
            # each benchmark's docstring names its options; `--help` must never start a run
            print(module.__doc__ or f"python -m benchmarks {argv[0]}: no help")
            return 0
        module.run(argv[1:])
        return 0
    for name in names:
        t0 = time.perf_counter()
        print(f"\n## {name}\n", flush=True)
        importlib.import_module(f"benchmarks.bench_{name}").run([])
        print(f"\n({name}: {time.perf_counter() - t0:.1f} s)", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
