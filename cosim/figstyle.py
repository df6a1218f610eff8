"""One style for every figure the project draws (runs, sweeps, studies, benchmark scripts).

A page-wide figure is ``WIDTH`` inches wide and saved at ``DPI``, with the same fonts, so the
figures of a report sit side by side at the same scale.  Use::

    with figure_style() as plt:
        fig, ax = plt.subplots(figsize=(WIDTH, 3.0))
        ...
        save(fig, path)
"""

from __future__ import annotations

import contextlib
from pathlib import Path

WIDTH = 7.0  # inches: a page-wide figure
DPI = 200

RC = {
    "font.size": 9,
    "axes.titlesize": 9.5,
    "axes.labelsize": 9,
    "legend.fontsize": 7.5,
    "xtick.labelsize": 8,
    "ytick.labelsize": 8,
    "figure.titlesize": 10,
    "lines.linewidth": 1.0,
    "axes.grid": True,
    "grid.linewidth": 0.3,
    "grid.alpha": 0.6,
    "legend.framealpha": 0.9,
    "savefig.dpi": DPI,
    "hatch.color": "0.75",
    "hatch.linewidth": 0.6,
}


@contextlib.contextmanager
def figure_style():
    """matplotlib.pyplot on the Agg backend, with :data:`RC` in force inside the block."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with plt.rc_context(RC):
        yield plt


def use_style():
    """matplotlib.pyplot on the Agg backend with :data:`RC` set for the rest of the process (for
    scripts that draw one figure and exit); prefer :func:`figure_style` in library code."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update(RC)
    return plt


def save(fig, path: str | Path) -> Path:
    """Save at :data:`DPI` (white background, tight box) and close the figure."""
    import matplotlib.pyplot as plt

    path = Path(path)
    fig.savefig(path, dpi=DPI, facecolor="white")
    plt.close(fig)
    return path
