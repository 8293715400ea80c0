"""The performance suite (``python -m benchmarks.performance``, also ``python -m benchmarks``)."""
