"""Writing a matplotlib figure as a file, with a bad path or image type as one line.

save_figure(fig, "fig4.png")        # UserError "cannot write plot ..." on failure
"""

from __future__ import annotations

from pathlib import Path

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from host.errors import UserError


def save_figure(fig: Figure, path: str | Path, dpi: int = 120) -> Path:
    """Render ``fig`` with Agg (no display needed) into ``path``; the path written."""
    p = Path(path)
    FigureCanvasAgg(fig)
    try:
        fig.savefig(p, dpi=dpi)
    except OSError as exc:
        raise UserError(f"cannot write plot {p}: {exc.strerror or exc}") from None
    except ValueError as exc:  # an extension matplotlib has no writer for
        raise UserError(f"cannot write plot {p}: {exc}") from None
    return p
