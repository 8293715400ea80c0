"""``python -m benchmarks [--quick] [--results DIR]``: the performance suite
(benchmarks.performance).  The accuracy benchmarks are separate: ``python -m
benchmarks.accuracy.paper_accuracy``, ``... .convergence`` and so on."""

import sys

from .performance.suite import main

sys.exit(main())
