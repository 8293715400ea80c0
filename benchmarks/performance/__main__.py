"""``python -m benchmarks.performance [--quick] [--results DIR]``: the performance suite."""

import sys

from .suite import main

sys.exit(main())
