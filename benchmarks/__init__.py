"""Reproducible speed / scale measurements. Each ``bench_*.py`` module has ``run(argv) -> None``
that prints markdown tables; ``python -m benchmarks [NAME ...]`` runs them (all by default)."""

import topofield  # noqa: F401  (first: it tunes the BLAS threads before numpy loads)
