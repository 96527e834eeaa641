"""Benchmark scripts: `make bench` runs `python -m bench.report`, which
imports the others (fit, render, lod, polygonize) and writes docs/benchmarks.md."""
