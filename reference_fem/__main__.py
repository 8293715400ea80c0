"""Entry point: ``python -m reference_fem CASE ...`` (see :mod:`reference_fem.cli`)."""

import sys

from .cli import main

sys.exit(main())
