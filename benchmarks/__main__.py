"""``python -m benchmarks [--quick] [--results DIR]``: the performance suite (benchmarks.performance).
The paper-accuracy study is separate: ``python -m benchmarks.paper_accuracy``."""

import sys

from .performance import main

sys.exit(main())
