"""Benchmarks and recorded studies; results go to benchmarks/results/<name>.json and .md."""
