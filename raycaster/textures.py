"""Texture maps: decoding images to linear light, and looking texels up at a hit's UV.

A texture scales one reflection coefficient per hit, before the shading: ``rho_d
= Kd x texel`` (the MTL convention; glTF's ``baseColorFactor x baseColorTexture``
likewise), and so for ``rho_a`` and ``rho_s``. The lecture's model is then
evaluated as for any other point, by the one implementation of it
(``kernels_numba.shade_lane``, :func:`raycaster.shading.phong_model`), which
this module never repeats.

- **Decoding** (:func:`load_texture`): OpenImageIO reads the file, and its colour
  management (``ImageBufAlgo.colorconvert``) takes the pixels to linear Rec.709:
  an integer image (8- or 16-bit PNG, JPEG, ...) from the colour space OIIO
  names for it, sRGB where it names none; a float image (EXR, HDR) is already
  linear. Texels are clamped to [0, 1], the range of the coefficients they
  scale. A grey image is used for all three channels; alpha is dropped.
- **Sharing**: a loader keeps one :class:`TextureImage` per file
  (:class:`TextureCache`), however many materials name it.
- **Bad files**: a missing file, one that is not an image, a truncated one or a
  0 x 0 one gives one :class:`raycaster.errors.RaycasterWarning` naming it, and
  no texture: the material falls back to its own coefficient. A texture too
  large for memory is refused (:class:`raycaster.resources.TooLargeError`), as a
  too-large image is.
- **Lookup** (:func:`sample`): texel ``(i, j)`` covers ``[j, j + 1) x [i, i + 1)``
  of the image scaled to ``u W, v H``; bilinear filtering (the default) blends
  the four texels whose centres surround the point, ``nearest`` takes the texel
  it falls in. Wrap modes apply to texel indices: ``repeat``, ``clamp`` (to the
  edge texel) and ``mirror`` (glTF's ``MIRRORED_REPEAT``). OBJ's ``v`` points up
  (row 0 of the image is ``v = 1``), glTF's down (row 0 is ``v = 0``):
  :attr:`TextureMap.flip_v`.
"""

from __future__ import annotations

import os
import tempfile
import warnings
import weakref
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import RaycasterWarning

WRAPS = ("repeat", "clamp", "mirror")
FILTERS = ("bilinear", "nearest")
#: ``[image] texture_filter``: ``auto`` takes each texture's own (a glTF sampler's
#: ``magFilter``; bilinear where the file says nothing).
FILTER_CHOICES = ("auto", *FILTERS)
#: Bytes per texel while a texture is decoded: OIIO's float copy, the colour
#: converted copy and the float32 RGB kept, at most 4 channels each.
BYTES_PER_TEXEL = 3 * 4 * 4

# OIIO's names of the linear space textures are decoded to, and of sRGB.
_LINEAR = "lin_rec709"
_SRGB = "srgb_rec709_scene"
_LINEAR_NAMES = {"linear", "lin_rec709", "lin_srgb", "scene_linear", "lin_rec709_scene", "raw"}


@dataclass(eq=False)
class TextureImage:
    """One decoded image.

    Attributes
    ----------
    path : str
        Where it came from, for messages and the probe.
    data : (H, W, 3) float32
        Linear Rec.709 RGB, row 0 the top row of the file. Read-only.
    """

    path: str
    data: np.ndarray = field(repr=False)

    @property
    def width(self) -> int:
        return int(self.data.shape[1])

    @property
    def height(self) -> int:
        return int(self.data.shape[0])


@dataclass(eq=False)
class TextureMap:
    """A texture as one material uses it: the image, how it wraps and filters, which UV set.

    Attributes
    ----------
    image : TextureImage
    wrap_s, wrap_t : {"repeat", "clamp", "mirror"}
        Along ``u`` and ``v``.
    filter : {"bilinear", "nearest"}
    flip_v : bool
        True for OBJ (row 0 is ``v = 1``), False for glTF (row 0 is ``v = 0``).
    texcoord : int
        The mesh's UV set (glTF ``TEXCOORD_n``); OBJ has one, 0.
    factor : str
        What the texel multiplies, as the file names it (``Kd``,
        ``baseColorFactor``), for the probe.
    """

    image: TextureImage
    wrap_s: str = "repeat"
    wrap_t: str = "repeat"
    filter: str = "bilinear"
    flip_v: bool = True
    texcoord: int = 0
    factor: str = "factor"

    def __post_init__(self) -> None:
        for name in ("wrap_s", "wrap_t"):
            if getattr(self, name) not in WRAPS:
                raise ValueError(f"{name}: expected one of {', '.join(WRAPS)}, got {getattr(self, name)!r}")
        if self.filter not in FILTERS:
            raise ValueError(f"filter: expected one of {', '.join(FILTERS)}, got {self.filter!r}")


def _wrap(i: np.ndarray, n: int, mode: str) -> np.ndarray:
    """Integer texel indices ``i`` wrapped into ``0 .. n - 1``."""
    if mode == "clamp":
        return np.clip(i, 0, n - 1)
    if mode == "mirror":
        # Period 2n: 0 .. n-1 as they are, then n .. 2n-1 backwards.
        k = np.mod(i, 2 * n)
        return np.where(k >= n, 2 * n - 1 - k, k)
    return np.mod(i, n)


def sample(tex: TextureMap, uv: np.ndarray, filter: str | None = None) -> np.ndarray:
    """The texels of ``tex`` at UV coordinates.

    Parameters
    ----------
    tex : TextureMap
    uv : (m, 2) float64
    filter : {"bilinear", "nearest"}, optional
        Overrides the map's own filter.

    Returns
    -------
    (m, 3) float64
        Linear RGB. A non-finite UV gives the texel at (0, 0).
    """
    data = tex.image.data
    h, w = data.shape[:2]
    uv = np.asarray(uv, np.float64).reshape(-1, 2)
    u = np.nan_to_num(uv[:, 0], nan=0.0, posinf=0.0, neginf=0.0)
    v = np.nan_to_num(uv[:, 1], nan=0.0, posinf=0.0, neginf=0.0)
    # Image coordinates: x across the columns, y down the rows, in texel units.
    x = u * w
    y = (1.0 - v) * h if tex.flip_v else v * h
    # Far beyond any texture's size, floor() loses integer precision; fold
    # repeated and mirrored coordinates by whole periods first (exact in float64).
    x = _fold(x, w, tex.wrap_s)
    y = _fold(y, h, tex.wrap_t)
    if (filter or tex.filter) == "nearest":
        j = _wrap(np.floor(x).astype(np.int64), w, tex.wrap_s)
        i = _wrap(np.floor(y).astype(np.int64), h, tex.wrap_t)
        return data[i, j].astype(np.float64)
    # Bilinear: the four texels whose centres (index + 0.5) surround the point.
    x -= 0.5
    y -= 0.5
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    x0, y0 = x0.astype(np.int64), y0.astype(np.int64)
    j0, j1 = _wrap(x0, w, tex.wrap_s), _wrap(x0 + 1, w, tex.wrap_s)
    i0, i1 = _wrap(y0, h, tex.wrap_t), _wrap(y0 + 1, h, tex.wrap_t)
    d = data
    top = d[i0, j0].astype(np.float64) * (1.0 - fx) + d[i0, j1].astype(np.float64) * fx
    bottom = d[i1, j0].astype(np.float64) * (1.0 - fx) + d[i1, j1].astype(np.float64) * fx
    return top * (1.0 - fy) + bottom * fy


def _fold(x: np.ndarray, n: int, mode: str) -> np.ndarray:
    """``x`` moved by whole periods of the wrap (n texels, 2n mirrored) into ``[-period, 2 period)``."""
    if mode == "clamp":
        return np.clip(x, -1.0, n + 1.0)
    period = float(2 * n if mode == "mirror" else n)
    return x - np.floor(x / period) * period


# -- decoding ------------------------------------------------------------------------------


def _warn(where: str, what: str, fallback: str) -> None:
    warnings.warn(f"{where}: {what}; the material uses its {fallback} alone", RaycasterWarning, stacklevel=3)


_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _png_problem(path: Path) -> str | None:
    """What is wrong with a PNG's chunk structure (truncated, a failed CRC, a 0 x 0 header), or None.

    Checked before OpenImageIO sees the file: its PNG reader lets libpng print
    ``libpng error: ...`` on stderr for a truncated file, a second line beside
    the one warning. Not a PNG (by its signature): None, OIIO decides. The file
    is read a chunk at a time (and a long chunk a MiB at a time), never whole.
    """
    import struct
    import zlib

    try:
        f = open(path, "rb")  # closed by the with below, whatever happens
    except OSError:
        return None  # OIIO will say it cannot read it
    with f:
        if f.read(len(_PNG_SIGNATURE)) != _PNG_SIGNATURE:
            return None
        while True:
            head = f.read(8)
            if len(head) < 8:
                return "is truncated (it ends before its IEND chunk)"
            length, kind = struct.unpack(">I4s", head)
            name = kind.decode("latin-1")
            crc, left, first = zlib.crc32(kind), length, b""
            while left:
                piece = f.read(min(left, 2**20))
                if not piece:
                    break
                first = first or piece[:8]
                crc = zlib.crc32(piece, crc)
                left -= len(piece)
            stored = f.read(4)
            if left or len(stored) < 4:
                return f"is truncated (its {name!r} chunk runs past the end of the file)"
            if struct.unpack(">I", stored)[0] != crc:
                return f"is damaged (its {name!r} chunk fails its CRC)"
            if kind == b"IHDR" and len(first) >= 8:
                w, h = struct.unpack(">II", first)
                if w == 0 or h == 0:
                    return f"is {w} x {h} pixels, an empty image"
            if kind == b"IEND":
                return None


def decode_image(path: Path, where: str, *, srgb_default: bool = True) -> TextureImage | None:
    """Read and decode one texture file; None (after a warning) if it cannot be used.

    Parameters
    ----------
    path : Path
    where : str
        The file and key naming the texture, for messages (``a.mtl:3: map_Kd``).
    srgb_default : bool
        An integer image whose colour space OIIO does not know is taken as sRGB.

    Raises
    ------
    raycaster.resources.TooLargeError
        When the decoded texture would not fit in memory.
    """
    import OpenImageIO as oiio

    from .resources import check_texture_memory

    shown = str(path)
    try:
        regular = path.is_file()
    except (OSError, ValueError):
        regular = False
    if not regular:
        why = "does not exist" if not os.path.lexists(str(path)) else "is not a regular file"
        _warn(where, f"texture {shown} {why}", "colour")
        return None
    problem = _png_problem(path)
    if problem is not None:
        _warn(where, f"texture {shown} {problem}", "colour")
        return None
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        oiio.geterror()
        _warn(where, f"texture {shown} is not an image OpenImageIO can read", "colour")
        return None
    try:
        spec = inp.spec()
        w, h, c = int(spec.width), int(spec.height), int(spec.nchannels)
        if w <= 0 or h <= 0 or c <= 0:
            _warn(where, f"texture {shown} is {w} x {h} pixels, an empty image", "colour")
            return None
        check_texture_memory(w, h, c, f"{where}: texture {shown}")
        pixels = inp.read_image(0, 0, 0, min(c, 4), oiio.FLOAT)
        error = inp.geterror()
        colorspace = spec.get_string_attribute("oiio:ColorSpace", "")
        is_float = spec.format.basetype in (oiio.FLOAT, oiio.HALF, oiio.DOUBLE)
    finally:
        inp.close()
    if pixels is None or error or not isinstance(pixels, np.ndarray) or pixels.size != w * h * min(c, 4):
        detail = f": {error.strip().splitlines()[0]}" if error else ""
        _warn(where, f"texture {shown} cannot be decoded (truncated or damaged){detail}", "colour")
        return None
    pixels = np.asarray(pixels, np.float32).reshape(h, w, min(c, 4))
    rgb = np.repeat(pixels[..., :1], 3, axis=2) if pixels.shape[2] < 3 else pixels[..., :3]
    rgb = np.ascontiguousarray(rgb)
    source = colorspace if colorspace else (_LINEAR if is_float or not srgb_default else _SRGB)
    if not is_float and source.lower() not in _LINEAR_NAMES:
        buf = oiio.ImageBuf(oiio.ImageSpec(w, h, 3, oiio.FLOAT))
        buf.set_pixels(oiio.ROI(0, w, 0, h, 0, 1, 0, 3), rgb)
        out = oiio.ImageBufAlgo.colorconvert(buf, source, _LINEAR)
        if out.has_error:  # a colour space OIIO cannot convert from: sRGB, as 8-bit images are
            out = oiio.ImageBufAlgo.colorconvert(buf, _SRGB, _LINEAR)
        rgb = np.asarray(out.get_pixels(oiio.FLOAT), np.float32).reshape(h, w, 3)
    # A texel scales a coefficient the lecture keeps in [0, 1]: so is the texel.
    # (OCIO's sRGB curve takes the code 255 to 1.000024; an EXR may hold any value.)
    rgb = np.clip(np.nan_to_num(rgb, nan=0.0, posinf=1.0, neginf=0.0), 0.0, 1.0)
    rgb = np.ascontiguousarray(rgb, np.float32)
    rgb.flags.writeable = False
    return TextureImage(shown, rgb)


def decode_bytes(data: bytes, suffix: str, label: str, where: str) -> TextureImage | None:
    """:func:`decode_image` of an image held in memory (a glTF buffer view or data URI).

    OIIO reads files; the bytes go to a private temporary file first.
    """
    fd, name = tempfile.mkstemp(suffix=suffix, prefix="raycaster-texture-")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        image = decode_image(Path(name), where)
    finally:
        os.unlink(name)
    if image is not None:
        image.path = label
    return image


#: Every decoded file still in use anywhere in the process, by (resolved path,
#: modification time, size): two mesh files (or two loads of one scene) naming one
#: texture share its texels, and a file changed on disk is decoded afresh.
_LIVE: weakref.WeakValueDictionary = weakref.WeakValueDictionary()


@dataclass
class TextureCache:
    """One decoded image per file for one loader call: materials that share a file share its texels.

    A file that could not be used is remembered too, so its warning is given
    once per load. Images still held from an earlier load of the same unchanged
    file are shared, not decoded again.
    """

    images: dict = field(default_factory=dict)
    decodes: int = 0

    def get(self, path: Path, where: str) -> TextureImage | None:
        try:
            key = Path(path).resolve()
        except (OSError, RuntimeError, ValueError):
            key = Path(path)
        if key not in self.images:
            try:
                st = os.stat(key)
                live_key = (str(key), st.st_mtime_ns, st.st_size)
            except (OSError, ValueError):
                live_key = None
            image = _LIVE.get(live_key) if live_key is not None else None
            if image is None:
                self.decodes += 1
                image = decode_image(Path(path), where)
                if image is not None and live_key is not None:
                    _LIVE[live_key] = image
            self.images[key] = image
        return self.images[key]

    def get_bytes(self, key, data_fn, label: str, where: str) -> TextureImage | None:
        """An in-memory image by ``key`` (a glTF image index); ``data_fn()`` gives ``(bytes or None, suffix)``."""
        if key not in self.images:
            self.decodes += 1
            data, suffix = data_fn()
            self.images[key] = None if data is None else decode_bytes(data, suffix, label, where)
        return self.images[key]


# -- per-hit coefficients -----------------------------------------------------------------


def has_maps(material) -> bool:
    """Whether a material scales any coefficient by a texture."""
    return (
        getattr(material, "ambient_map", None) is not None
        or getattr(material, "diffuse_map", None) is not None
        or getattr(material, "specular_map", None) is not None
    )


_WRAP_CODES = {"repeat": 0, "clamp": 1, "mirror": 2}


def sample_into(tex: TextureMap, uv: np.ndarray, sel: np.ndarray, out: np.ndarray, filter: str | None, kern) -> None:
    """``out[sel] = sample(tex, uv[sel], filter)``, by the compiled loop ``kern.sample_texture`` when given."""
    if kern is None:
        out[sel] = sample(tex, uv[sel], filter)
        return
    kern.sample_texture(
        tex.image.data, uv, sel, _WRAP_CODES[tex.wrap_s], _WRAP_CODES[tex.wrap_t],
        (filter or tex.filter) == "nearest", tex.flip_v, out,
    )  # fmt: skip


def hit_coefficients(prep, material: np.ndarray, uv: np.ndarray, filter_choice: str = "auto", kern=None):
    """``rho_a, rho_d, rho_s`` at each hit: each material's coefficients times its textures' texels there.

    Parameters
    ----------
    prep : PreparedScene
        Its ``rho_a``, ``rho_d``, ``rho_s`` (K, 3) tables and ``materials``.
    material : (m,) int
        Each hit's material index.
    uv : (m, 2) float64
        Each hit's UV (the loader gives each triangle the UV set its material's
        textures name).
    filter_choice : {"auto", "bilinear", "nearest"}
    kern : the compiled kernels, optional
        Look the texels up with ``kern.sample_texture`` (the same numbers as
        :func:`sample`, without its temporaries).

    Returns
    -------
    rho_a, rho_d, rho_s : (m, 3) float64
    texels : dict of str to (m, 3) float64
        ``"ambient"``, ``"diffuse"``, ``"specular"``: the texel each hit took
        (1 where the material has no such map), for the probe.
    """
    material = np.asarray(material, np.int64)
    uv = np.ascontiguousarray(uv, np.float64).reshape(-1, 2)
    out = {}
    texels = {}
    override = None if filter_choice == "auto" else filter_choice
    looked_up: dict = {}  # (map, material) -> its texels: rho_a and rho_d often share one map
    for key, table, attr in (
        ("ambient", prep.rho_a, "ambient_map"),
        ("diffuse", prep.rho_d, "diffuse_map"),
        ("specular", prep.rho_s, "specular_map"),
    ):
        rho = table[material]
        texel = np.ones_like(rho)
        for q, m in enumerate(prep.materials):
            tex = getattr(m, attr, None)
            if tex is None:
                continue
            sel = np.flatnonzero(material == q)
            if sel.size == 0:
                continue
            done = looked_up.get((id(tex), q))
            if done is not None:
                texel[sel] = done[sel]
                continue
            sample_into(tex, uv, sel, texel, override, kern)
            looked_up[(id(tex), q)] = texel
        out[key] = rho * texel
        texels[key] = texel
    return out["ambient"], out["diffuse"], out["specular"], texels
