"""The matplotlib entry of the package: figures without pyplot, saving to files or bytes, shared colours."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

from primitives import FailsafeError, import_extra

PICTURE_FORMATS = ("png", "svg")
STATUS_COLORS = {
    "collision_free": "tab:green",
    "impact_minimized": "tab:orange",
    "no_solution": "tab:purple",
    "error": "tab:red",
}


def require_matplotlib(feature: str) -> Any:
    """Return the ``matplotlib`` module, or raise :class:`~primitives.MissingExtraError` naming the ``plot`` extra.

    Parameters
    ----------
    feature : str
        What needs it, for the message (``"--plot"``, ``"the plan picture"``).
    """
    import_extra("matplotlib.figure", "plot", feature)
    return import_extra("matplotlib", "plot", feature)


def new_figure(feature: str, *, figsize: tuple[float, float], dpi: int) -> Any:
    """Return a :class:`matplotlib.figure.Figure` of ``figsize`` [inch] at ``dpi`` (no pyplot, no global state)."""
    figure = import_extra("matplotlib.figure", "plot", feature)
    return figure.Figure(figsize=figsize, dpi=dpi)


def colormap(name: str, feature: str) -> Any:
    """Return the matplotlib colormap ``name``."""
    return require_matplotlib(feature).colormaps[name]


def save(fig: Any, target: Path | str | None, *, format: str | None = None) -> bytes | None:
    """Write ``fig`` to the file ``target``, or return its bytes when ``target`` is None.

    The format is the file's suffix unless given (required without a file: "png" or "svg").
    """
    fig.tight_layout()
    if target is None:
        if format not in PICTURE_FORMATS:
            raise FailsafeError(
                f"format must be one of {', '.join(PICTURE_FORMATS)}, got {format!r}",
                field="format",
                limit=list(PICTURE_FORMATS),
                value=format,
            )
        buffer = io.BytesIO()
        fig.savefig(buffer, format=format)
        return buffer.getvalue()
    fig.savefig(target, format=format)
    return None
