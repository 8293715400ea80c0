"""The figures' common ground: matplotlib without a display, and PNGs written atomically."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from . import output  # noqa: E402


def save_figure(fig, path) -> str:
    output.atomic(path, lambda p: fig.savefig(p, dpi=120, bbox_inches="tight", format="png"))
    plt.close(fig)
    return path.name
