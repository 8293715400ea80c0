"""Accuracy benchmarks: each script runs the command line as a user would and records
``benchmarks/results/<name>.json`` and a Markdown table next to it."""
