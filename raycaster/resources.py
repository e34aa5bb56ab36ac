"""How much memory a render needs, and refusing one this machine cannot hold.

A render that runs out of memory half way is the worst answer to a typo such as
``width = 640000``: the machine swaps, the kernel kills the process, and nothing
says why. :func:`check_render_memory` is called by :func:`raycaster.schedule.render`
before any work, and raises :class:`raycaster.errors.SceneError` with the
estimate and the limit when the request does not fit.

The estimate counts what grows with the request, not the fixed cost of the
libraries or the scene's geometry (tessellation is capped per primitive; a mesh
file's size is the user's to see):

* the frame: :data:`FRAME_BYTES_PER_PIXEL` for the 19 float32 channels of
  :class:`raycaster.film.Frame`, and as much again for the contiguous copy the
  EXR writer hands to OpenImageIO. A render that allocates no whole frame (a
  streamed EXR or PNG, or a render into a frame the caller already holds)
  passes ``streaming=True``, and this term becomes the streaming EXR writer's
  chunk of rows (:func:`raycaster.film.chunk_rows`), a small overestimate for
  the other two;
* the bands in flight: each worker thread holds one band of rays and its
  float64 working arrays, :data:`BYTES_PER_RAY` per ray.
"""

from __future__ import annotations

import math
import os
import re
from pathlib import Path

from .errors import SceneError
from .film import FRAME_CHANNELS, chunk_rows

#: float32 bytes per pixel of a :class:`raycaster.film.Frame` (colour 3, alpha,
#: depth, normal 3, ambient 3, diffuse 3, specular 3, uv 2: 19 channels).
FRAME_BYTES_PER_PIXEL = FRAME_CHANNELS * 4
#: The EXR writer's copy of the frame as one (H, W, 19) array; when streaming,
#: the same per pixel of its chunk of rows (:func:`raycaster.film.chunk_rows`).
OUTPUT_BYTES_PER_PIXEL = FRAME_CHANNELS * 4
#: Working set per ray in flight: the ray, Embree's hit record and the float64
#: surface and shading arrays, with room to spare (measured peaks are lower).
BYTES_PER_RAY = 512
#: Peak bytes per triangle while a mesh is loaded, validated and its normals
#: computed (float64 positions, normals and working arrays; the Stanford bunny
#: peaks at about 710 bytes per triangle through trimesh), with room to spare.
BYTES_PER_TRIANGLE = 1024
#: The environment variable that caps the memory a render may plan to use, in
#: bytes or with a K, M, G or T suffix (powers of 1024), e.g. ``2G``.
LIMIT_VARIABLE = "RAYCASTER_MEMORY_LIMIT"

_SUFFIX = {"": 1, "K": 2**10, "M": 2**20, "G": 2**30, "T": 2**40}


def estimate_render_bytes(
    width: int,
    height: int,
    samples: int,
    *,
    threads: int = 1,
    streaming: bool = False,
    band_pixels: int = 16384,
) -> int:
    """Bytes a render of this size needs beyond the fixed cost of the libraries.

    Parameters
    ----------
    width, height, samples : int
        The image size in pixels and the samples per pixel.
    threads : int
        Worker threads, each holding one band of rays.
    streaming : bool
        True when no whole frame is allocated: finished bands go to the file
        through the streaming writer's chunk (counted), or into a frame the
        caller already holds.
    band_pixels : int
        Rays a band aims at (``RenderOptions.band_pixels``); a band is at
        least one whole row of ``width * samples`` rays.

    Examples
    --------
    >>> estimate_render_bytes(640, 480, 1) // 2**20
    52
    >>> estimate_render_bytes(640, 16, 1, streaming=True) // 2**10  # 16 rows: at most one chunk
    5880
    """
    rays_per_row = width * samples
    band_rows = min(height, max(1, band_pixels // max(1, rays_per_row)))
    band_rays = band_rows * rays_per_row
    in_flight = min(threads, math.ceil(height / band_rows)) * band_rays
    if streaming:
        frame = min(height, chunk_rows(width)) * width * OUTPUT_BYTES_PER_PIXEL
    else:
        frame = width * height * (FRAME_BYTES_PER_PIXEL + OUTPUT_BYTES_PER_PIXEL)
    return frame + in_flight * BYTES_PER_RAY


def available_memory() -> tuple[int | None, str]:
    """The memory a render may use, in bytes, and where that figure comes from.

    The smallest of: :data:`LIMIT_VARIABLE` if set, the cgroup's limit less its
    usage net of reclaimable page cache (containers), and the kernel's
    ``MemAvailable``. ``(None, reason)`` when none of them can be read (not
    Linux), in which case nothing is refused.
    """
    candidates: list[tuple[int, str]] = []
    setting = os.environ.get(LIMIT_VARIABLE, "").strip()
    if setting:
        candidates.append((parse_size(setting), f"the {LIMIT_VARIABLE} setting"))
    cgroup = _cgroup_headroom()
    if cgroup is not None:
        candidates.append((cgroup, "this container's memory limit"))
    meminfo = _meminfo_available()
    if meminfo is not None:
        candidates.append((meminfo, "available memory"))
    if not candidates:
        return None, "unknown"
    return min(candidates)


def check_render_memory(
    width: int,
    height: int,
    samples: int,
    *,
    threads: int = 1,
    streaming: bool = False,
    band_pixels: int = 16384,
) -> None:
    """Raise :class:`SceneError` if a render of this size would not fit in memory.

    The message gives the estimate and the limit, e.g. ``image: 100000 x 100000
    pixels at 1 sample per pixel need about 1.2 TiB of memory, more than the
    21.8 GiB of available memory; lower the width, height or samples``.
    """
    need = estimate_render_bytes(width, height, samples, threads=threads, streaming=streaming, band_pixels=band_pixels)
    limit, source = available_memory()
    if limit is not None and need > limit:
        per = "sample" if samples == 1 else "samples"
        raise TooLargeError(
            f"{width} x {height} pixels at {samples} {per} per pixel need about "
            f"{format_bytes(need)} of memory, more than the {format_bytes(limit)} of {source}; "
            "lower the width, height or samples"
        )


class TooLargeError(SceneError):
    """A render or a mesh that would not fit in memory.

    ``str()`` is ``f"{where}: {detail}"``: ``where`` is ``image`` for a render
    (the CLI replaces it with the scene file and the keys or flags the size came
    from, using :attr:`detail`), and the file and accessor or key for geometry.
    """

    def __init__(self, detail: str, where: str = "image") -> None:
        super().__init__(f"{where}: {detail}")
        self.detail = detail
        self.where = where


def check_geometry_memory(triangles: int, where: str) -> None:
    """Raise :class:`TooLargeError` if ``triangles`` would not fit in memory, before they are expanded.

    A glTF accessor states its count in a few bytes of JSON, so a small file can
    claim millions of triangles; they are counted against the same limit as a
    render (:func:`available_memory`), at :data:`BYTES_PER_TRIANGLE` each.

    Parameters
    ----------
    triangles : int
        The triangles the geometry would hold once expanded.
    where : str
        The file and accessor or key, for the message.
    """
    _refuse_over_limit(int(triangles) * BYTES_PER_TRIANGLE, f"{triangles} triangles", "load", where)


def _refuse_over_limit(need: int, what: str, step: str, where: str) -> None:
    """Raise :class:`TooLargeError` (``"<what> need about N of memory to <step>, more than ..."``) over the limit."""
    limit, source = available_memory()
    if limit is not None and need > limit:
        raise TooLargeError(
            f"{what} need about {format_bytes(need)} of memory to {step}, "
            f"more than the {format_bytes(limit)} of {source}",
            where,
        )


def check_texture_memory(width: int, height: int, channels: int, where: str) -> None:
    """Raise :class:`TooLargeError` if a texture of this size would not fit in memory, before it is decoded.

    A PNG of a few kilobytes can claim 100,000 x 100,000 pixels. Counted against
    the same limit as a render (:func:`available_memory`), at
    :data:`raycaster.textures.BYTES_PER_TEXEL` a texel.

    Parameters
    ----------
    width, height, channels : int
        The image's size as its header states it.
    where : str
        The file and key naming the texture, for the message.
    """
    from .textures import BYTES_PER_TEXEL

    _refuse_over_limit(int(width) * int(height) * BYTES_PER_TEXEL, f"{width} x {height} texels", "decode", where)


def parse_size(text: str) -> int:
    """``"2G"`` -> 2147483648; plain digits are bytes."""
    m = re.fullmatch(r"\s*(\d+(?:\.\d+)?)\s*([KMGT]?)i?B?\s*", text, re.IGNORECASE)
    if m is None:
        raise SceneError(f"{LIMIT_VARIABLE}: expected a size such as 2G or 500M, got {text!r}")
    return int(float(m.group(1)) * _SUFFIX[m.group(2).upper()])


def format_bytes(n: int) -> str:
    """``1536`` -> ``"1.5 KiB"``."""
    value = float(n)
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if value < 1024 or unit == "PiB":
            return f"{value:.0f} {unit}" if unit == "B" else f"{value:.1f} {unit}"
        value /= 1024
    raise AssertionError("unreachable")


def _meminfo_available() -> int | None:
    try:
        text = Path("/proc/meminfo").read_text()
    except OSError:
        return None
    m = re.search(r"^MemAvailable:\s+(\d+) kB", text, re.MULTILINE)
    return int(m.group(1)) * 1024 if m else None


def _cgroup_headroom(root: Path = Path("/sys/fs/cgroup")) -> int | None:
    """cgroup v2 ``memory.max - memory.current`` (or v1's limit less usage); None if unlimited.

    The charge includes page cache, which the kernel reclaims before it kills a
    process: the inactive part of it (``inactive_file`` in ``memory.stat``,
    v1's ``total_inactive_file``) counts as free, as container runtimes count a
    working set. Otherwise a container that had just read large files would
    refuse renders that fit.
    """
    for limit_file, usage_file, stat_file, cache_key in (
        ("memory.max", "memory.current", "memory.stat", "inactive_file"),
        ("memory/memory.limit_in_bytes", "memory/memory.usage_in_bytes", "memory/memory.stat", "total_inactive_file"),
    ):
        try:
            limit_text = (root / limit_file).read_text().strip()
            usage = int((root / usage_file).read_text().strip())
        except (OSError, ValueError):
            continue
        if limit_text == "max":
            return None
        try:
            limit = int(limit_text)
        except ValueError:
            continue
        if limit >= 2**60:  # v1 writes "no limit" as a page-rounded 2**63 - 1
            return None
        return max(0, limit - usage + _stat_value(root / stat_file, cache_key))
    return None


def _stat_value(path: Path, key: str) -> int:
    """The value of ``key`` in a cgroup ``memory.stat`` file; 0 if absent or unreadable."""
    try:
        text = path.read_text()
    except OSError:
        return 0
    m = re.search(rf"^{key} (\d+)$", text, re.MULTILINE)
    return int(m.group(1)) if m else 0
