"""A frame on screen: the PNG a notebook shows, and the passes tiled with matplotlib.

A Jupyter cell that ends in a :class:`~raycaster.film.Frame` shows its beauty
(:meth:`Frame._repr_png_`, the very PNG :func:`raycaster.write_image` writes:
exposure, clamp, OIIO's sRGB encoding, 8 bits). :func:`show` lays several
passes side by side, each labelled, as :func:`raycaster.film.pass_image` shows
them (``--pass`` in the CLI). matplotlib is needed for :func:`show` only
(``pip install 'raycaster[display]'``).
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Sequence
from pathlib import Path

from .film import PASSES, Frame, pass_image, write_png

#: What :func:`show` tiles by default: the beauty, the lecture's three terms, then the data passes.
DEFAULT_PASSES = ("beauty", "ambient", "diffuse", "specular", "normal", "depth")

__all__ = ["DEFAULT_PASSES", "png_bytes", "show"]


def png_bytes(frame: Frame, *, exposure: float = 0.0, pass_name: str = "beauty") -> bytes:
    """The bytes of the PNG :func:`raycaster.write_image` writes for ``frame`` (8-bit sRGB, the frame's size).

    Written to a temporary file and read back, so that it is that PNG, byte for
    byte, however OpenImageIO encodes it.
    """
    with tempfile.TemporaryDirectory(prefix="raycaster-png-") as folder:
        # A folder of its own: write_png, write_image's PNG without its temporary file and rename.
        path = write_png(frame, Path(folder) / "frame.png", exposure=exposure, pass_name=pass_name)
        return path.read_bytes()


def show(
    frame: Frame,
    passes: Sequence[str] | None = None,
    *,
    exposure: float = 0.0,
    columns: int = 3,
    size: float = 3.0,
):
    """Tile passes of ``frame`` in one matplotlib figure, each titled with its name.

    Parameters
    ----------
    frame : Frame
    passes : sequence of str, optional
        Names from :data:`raycaster.film.PASSES`; default :data:`DEFAULT_PASSES`.
    exposure : float
        EV for the colour passes, as ``--exposure``.
    columns : int
        Tiles per row (fewer when there are fewer passes).
    size : float
        Height of one tile, inches.

    Returns
    -------
    matplotlib.figure.Figure
        Drawn with pyplot, so a notebook shows it under the cell.

    Examples
    --------
    >>> frame = raycaster.render(raycaster.load_scene("scenes/lecture.toml"))  # doctest: +SKIP
    >>> frame.show(["beauty", "diffuse", "specular"])  # doctest: +SKIP
    """
    try:
        import matplotlib.pyplot as plt
    except ImportError:
        raise ImportError("Frame.show needs matplotlib: pip install 'raycaster[display]'") from None
    names = list(DEFAULT_PASSES if passes is None else passes)
    unknown = [name for name in names if name not in PASSES]
    if unknown or not names:
        raise ValueError(f"passes: expected names from {', '.join(PASSES)}, got {names!r}")
    cols = max(1, min(int(columns), len(names)))
    rows = math.ceil(len(names) / cols)
    aspect = frame.width / frame.height
    fig, axes = plt.subplots(rows, cols, figsize=(cols * size * aspect, rows * (size + 0.3)), squeeze=False)
    for ax in axes.ravel():
        ax.set_axis_off()
    for ax, name in zip(axes.ravel(), names, strict=False):
        ax.imshow(pass_image(frame, name, exposure), interpolation="nearest")
        ax.set_title(name)
    fig.tight_layout()
    return fig
