"""A contact sheet: a sequence's frames tiled on one PNG, each labelled with its values (drawn with Pillow).

EXR frames are shown as their beauty composited over the scene's background
(``raycaster:background`` in the header) and sRGB-encoded, as ``--pass beauty``
would write a PNG; PNG frames as they are. Pillow is in the ``sheet`` extra.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .film import AtomicOutput, OutputError, encode_srgb

__all__ = ["read_display", "write_contact_sheet"]


def read_display(path: str | os.PathLike) -> np.ndarray:
    """A frame file as an (H, W, 3) uint8 sRGB image: a PNG as stored, an EXR's beauty over its background."""
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise OutputError(f"{path}: cannot read the frame for the contact sheet: {oiio.geterror()}")
    try:
        spec = inp.spec()
        if Path(path).suffix.lower() == ".png":
            data = inp.read_image(0, 0, 0, 3, oiio.UINT8)
            return np.asarray(data, np.uint8).reshape(spec.height, spec.width, 3)
        names = list(spec.channelnames)
        pixels = np.asarray(inp.read_image(oiio.FLOAT), np.float32).reshape(spec.height, spec.width, len(names))
        rgb = pixels[..., [names.index(c) for c in "RGB"]]
        alpha = pixels[..., names.index("A")] if "A" in names else np.ones(rgb.shape[:2], np.float32)
        bg = spec.getattribute("raycaster:background")
        bg = np.zeros(3, np.float32) if bg is None else np.asarray(bg, np.float32).reshape(3)
        rgb = rgb + (1.0 - alpha[..., None]) * bg  # premultiplied over nothing, so put the background back
        return np.round(encode_srgb(rgb) * 255.0).astype(np.uint8)
    finally:
        inp.close()


def write_contact_sheet(
    path: str | os.PathLike,
    frames: Sequence[str | os.PathLike],
    labels: Sequence[str],
    *,
    columns: int | None = None,
    tile_width: int = 240,
    pass_name: str = "beauty",
) -> Path:
    """Tile ``frames`` on one PNG at ``path``, each with its label underneath.

    Parameters
    ----------
    path : path-like
        The ``.png`` to write (atomically).
    frames : sequence of path-like
        The frame files, in order.
    labels : sequence of str
        One caption per frame.
    columns : int, optional
        Default: one row for up to 6 frames, else about square (``ceil(sqrt(n))``).
    tile_width : int
        Pixels across one frame on the sheet (its height keeps the aspect ratio).
    pass_name : str
        Unused for EXR (the beauty is shown); kept so a PNG sequence of one pass says which in the title.

    Returns
    -------
    Path
    """
    from PIL import Image, ImageDraw, ImageFont

    images = [Image.fromarray(read_display(f)) for f in frames]
    n = len(images)
    # A short series (the lecture's five shininess values) reads best as one row.
    cols = columns or (n if n <= 6 else math.ceil(math.sqrt(n)))
    rows = math.ceil(n / cols)
    w0, h0 = images[0].size
    tw = min(tile_width, w0) if w0 > 0 else tile_width
    th = max(1, round(h0 * tw / w0))
    font = ImageFont.load_default(size=12)
    caption = 18
    pad = 4
    sheet = Image.new("RGB", (cols * (tw + pad) + pad, rows * (th + caption + pad) + pad), (32, 32, 32))
    draw = ImageDraw.Draw(sheet)
    for k, (img, label) in enumerate(zip(images, labels, strict=True)):
        r, c = divmod(k, cols)
        x = pad + c * (tw + pad)
        y = pad + r * (th + caption + pad)
        sheet.paste(img.resize((tw, th), Image.Resampling.LANCZOS), (x, y))
        text = label
        while text and draw.textlength(text, font=font) > tw:
            text = text[:-2] + "…" if len(text) > 2 else ""
        draw.text((x + 2, y + th + 2), text, fill=(230, 230, 230), font=font)
    final = Path(path)
    with AtomicOutput(final) as tmp:
        sheet.save(tmp, format="PNG")
    return final
