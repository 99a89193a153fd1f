"""Benchmarks: each runs as `python -m bench.NAME`, measures ours next to a peer in the same run and writes
its envelope to `bench/results/NAME.json` (`bench.results`); `python -m bench.report` renders BENCHMARKS.md."""
