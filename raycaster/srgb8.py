"""The 8-bit sRGB display transform by table: the very bytes OpenImageIO's chain gives, in a fraction of its time.

The PNG path of :mod:`raycaster.film` turns a linear colour pass into 8-bit
codes in three steps: exposure and a clamp to [0, 1] (giving a float32 ``x``),
OpenImageIO's ``colorconvert`` from ``lin_rec709`` to ``srgb_rec709_scene``
(OpenColorIO's approximate ``pow``; then a clamp to [0, 1] again), and the PNG
writer's float -> uint8 quantisation. The code of a channel is thus a function
of its float32 ``x`` alone (``colorconvert`` works channel by channel and does
not depend on where a value sits in the image; ``tests/test_srgb8.py`` holds
that), so 255 thresholds on ``x`` would give it, *if* the chain were monotone.

It is not quite: OpenColorIO's ``pow`` wobbles by a few float32 ulps, and the
quantisation rounds an exact half (``255 y == k + 0.5``) up in OpenImageIO's
scalar loop and to even in its SIMD loop, whose split over a buffer depends on
its length and OpenImageIO's thread count, so such a value's code depends on
its place. So the table holds, for each code ``k``, the *window* of float32 bit
patterns around its threshold where the code is not settled: from the first
``x`` whose code (by any of the rounding rules) is ``k`` or more to the last
whose code is below ``k`` (a few ulps, often none). Below a window the code is
below ``k``, above it ``k`` or more. A value inside a window is converted by
OpenImageIO's own ``colorconvert`` and quantised. If the rounding rules
disagree on one (an exact half), :func:`encode_srgb8` returns a float image
instead, ``code / 255`` (which every rule rounds back to the code) with the
converted values in place, and the writer rounds those where they lie, as it
always did; so the bytes are the old path's in every case.

The table is found once per process, lazily (:func:`table`: a bisection on the
float32 bit patterns of ``x`` through OpenImageIO's conversion, then every
pattern within a margin of each crossing; 15-45 ms), and holds only if the
windows are narrow and far apart (checked as it is built; if not, the fast path
is off and :func:`encode_srgb8` returns None: the caller takes the float path).
``tests/test_srgb8.py`` sweeps every 64th float32 in [0, 1] against
OpenImageIO's PNG (every one with ``RAYCASTER_SRGB8_SWEEP=1``), and the ulps
around every window, NaN, inf, negatives and exposures.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

__all__ = ["SRGB8Table", "encode_srgb8", "oiio_srgb", "table", "table_codes"]

# OIIO names of the colour spaces converted between (as raycaster.film).
_LINEAR = "lin_rec709"
_SRGB = "srgb_rec709_scene"
#: The float32 bit pattern of 1.0: every x in [0, 1] has a pattern in 0 .. _ONE.
_ONE = int(np.float32(1.0).view(np.int32))
#: Bit patterns per bucket of the look-up: 2**_SHIFT. Thresholds are at least
#: millions of patterns apart but for the top codes (about 150 000 there), so a
#: bucket of 65 536 holds at most one (checked as the table is built).
_SHIFT = 16
#: Patterns examined on each side of a crossing before the window is trusted:
#: a settled run of half as many must lie beyond each end of the window found
#: (else the margin grows, fourfold at a time).
_MARGIN = 256
#: Values in a window the compiled look-up lists (a frame has a handful); past that the numpy path finds them.
_LISTED = 4096


def oiio_srgb(x: np.ndarray) -> np.ndarray:
    """OpenImageIO's ``colorconvert`` of float32 values in [0, 1], then the clamp to [0, 1]: what film's chain does.

    Parameters
    ----------
    x : (N,) float32

    Returns
    -------
    (N,) float32
    """
    import OpenImageIO as oiio

    x = np.ascontiguousarray(x, np.float32).reshape(1, -1, 1)
    n = x.shape[1]
    if n == 0:
        return np.empty(0, np.float32)
    buf = oiio.ImageBuf(oiio.ImageSpec(n, 1, 1, oiio.FLOAT))
    buf.set_pixels(oiio.ROI(0, n, 0, 1, 0, 1, 0, 1), x)
    out = oiio.ImageBufAlgo.colorconvert(buf, _LINEAR, _SRGB)
    if out.has_error:
        raise RuntimeError(f"OpenImageIO colour conversion failed: {out.geterror()}")
    return np.clip(out.get_pixels(oiio.FLOAT).reshape(-1), 0.0, 1.0)


def _codes(y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The lowest and highest code any of OpenImageIO's roundings can give ``y`` (float32 in [0, 1]).

    Its scalar loop computes ``(uint8)(255 y + 0.5)`` in float32 (so
    ``255 y = 0.49999997`` gives 1), its SIMD loop rounds ``255 y`` to the
    nearest, halves to even; both clamp to 0 .. 255.
    """
    p = y.astype(np.float32) * np.float32(255)
    up32 = np.trunc(p + np.float32(0.5))  # the float32 sum, as the scalar loop
    up = np.floor(p.astype(np.float64) + 0.5)
    even = np.rint(p)
    lo = np.minimum(np.minimum(up32, up), even)
    hi = np.maximum(np.maximum(up32, up), even)
    return np.clip(lo, 0, 255).astype(np.int64), np.clip(hi, 0, 255).astype(np.int64)


@dataclass(frozen=True)
class SRGB8Table:
    """The look-up of :func:`encode_srgb8`, by bucket of float32 bit patterns (``bits >> 16``).

    Attributes
    ----------
    base : (B,) uint8
        The code at the bucket's first pattern (outside any window).
    step : (B,) int32
        The first pattern of a window in the bucket (the code is ``base + 1``
        from there on), or a pattern past ``_ONE`` where none starts.
    unsure_lo, unsure_hi : (B,) int32
        The part of a window that lies in the bucket, inclusive (``lo > hi``: none).
    starts, ends : (255,) int64
        Each code's window, inclusive bit patterns (``starts[k - 1]`` is the
        first pattern with a code ``k`` or more; ``ends[k - 1]`` the last below ``k``,
        ``starts - 1`` where the threshold is clean).
    """

    base: np.ndarray
    step: np.ndarray
    unsure_lo: np.ndarray
    unsure_hi: np.ndarray
    starts: np.ndarray
    ends: np.ndarray


_lock = threading.Lock()
_table: SRGB8Table | None = None
_built = False


def table() -> SRGB8Table | None:
    """The table, built on the first call (15-45 ms), or None when OpenImageIO's chain does not fit one."""
    global _table, _built
    with _lock:
        if not _built:
            _table = _build()
            _built = True
        return _table


def _build() -> SRGB8Table | None:
    k = np.arange(1, 256)
    zero_one = _codes(oiio_srgb(np.array([0.0, 1.0], np.float32)))
    if zero_one[0].tolist() != [0, 255] or zero_one[1].tolist() != [0, 255]:
        return None
    # Bisection on bit patterns, all codes at once: a crossing of each code.
    lo = np.zeros(255, np.int64)
    hi = np.full(255, _ONE, np.int64)
    while (hi - lo > 1).any():
        mid = (lo + hi) // 2
        up = _codes(oiio_srgb(mid.astype(np.int32).view(np.float32)))[1] >= k
        hi, lo = np.where(up, mid, hi), np.where(up, lo, mid)
    # The window about each crossing: every pattern within the margin, by every rounding.
    starts, ends = np.empty(255, np.int64), np.empty(255, np.int64)
    todo, margin = np.arange(255), _MARGIN
    while todo.size:
        if margin > 1 << 16:
            return None  # windows this wide are no longer a wobble: trust nothing
        offsets = np.arange(-margin, margin + 1)
        bits = np.clip(hi[todo, None] + offsets, 0, _ONE)
        low, high = _codes(oiio_srgb(bits.ravel().astype(np.int32).view(np.float32)))
        low, high = low.reshape(bits.shape), high.reshape(bits.shape)
        again = []
        for row, i in enumerate(todo):
            at_least = np.nonzero(high[row] >= i + 1)[0]
            below = np.nonzero(low[row] < i + 1)[0]
            if not (at_least.size and below.size):
                again.append(i)
                continue
            first, last = bits[row, at_least[0]], bits[row, below[-1]]
            # Trusted when a settled run of half the margin lies beyond each end
            # (or the range reaches x = 0 or x = 1 on that side).
            lower = bits[row, 0] == 0 or first - bits[row, 0] >= margin // 2
            upper = bits[row, -1] == _ONE or bits[row, -1] - last >= margin // 2
            if not (lower and upper):
                again.append(i)
                continue
            starts[i], ends[i] = first, last
        todo, margin = np.array(again, np.int64), margin * 4
    if (starts[1:] <= ends[:-1] + 1).any():
        return None  # windows touching: the thresholds are not in order
    return _buckets(starts, ends)


def _buckets(starts: np.ndarray, ends: np.ndarray) -> SRGB8Table | None:
    count = (_ONE >> _SHIFT) + 1
    first = np.arange(count, dtype=np.int64) << _SHIFT
    base = np.searchsorted(starts, first, side="left").astype(np.uint8)  # the starts before the bucket
    step = np.full(count, _ONE + 1, np.int64)
    unsure_lo = np.full(count, _ONE + 1, np.int64)
    unsure_hi = np.full(count, -1, np.int64)
    for a, b in zip(starts, ends, strict=True):
        ja, jb = a >> _SHIFT, max(a, b) >> _SHIFT
        if step[ja] <= _ONE or (b >= a and (unsure_hi[ja : jb + 1] >= 0).any()):
            return None  # two thresholds in one bucket
        step[ja] = a
        if b >= a:
            for j in range(ja, jb + 1):
                unsure_lo[j] = max(a, j << _SHIFT)
                unsure_hi[j] = min(b, ((j + 1) << _SHIFT) - 1)
    return SRGB8Table(
        base=base,
        step=step.astype(np.int32),
        unsure_lo=unsure_lo.astype(np.int32),
        unsure_hi=unsure_hi.astype(np.int32),
        starts=starts,
        ends=ends,
    )


def _exposed(linear: np.ndarray, exposure: float) -> np.ndarray:
    """``linear * 2**exposure`` as contiguous float32, unclamped (``linear`` itself at gain 1 if float32)."""
    gain = 2.0 ** min(max(float(exposure), -1000.0), 1000.0)
    if gain == 1.0 and linear.dtype == np.float32:
        return np.ascontiguousarray(linear)
    with np.errstate(over="ignore", invalid="ignore"):
        return (np.asarray(linear, np.float64) * gain).astype(np.float32)


def _patterns(linear: np.ndarray, exposure: float) -> np.ndarray:
    """Each channel's exposed value as its float32 bit pattern in 0 .. _ONE: what the colour conversion is given.

    As :func:`raycaster.film.encode_srgb`: ``linear * 2**exposure`` in float64
    (unless the gain is 1 and the pass float32, when that is the value itself),
    NaN as 0, clamped to [0, 1], as float32. Patterns order as the values do for
    non-negative floats; a negative one (-0.0 too) is negative as an int32, and
    anything over 1 (inf) above ``_ONE``, so a clamp on the patterns is the clamp.
    """
    bits = _exposed(linear, exposure).view(np.int32)
    # A NaN with its sign bit clear is above inf's pattern; one with it set is negative (clamped to 0 anyway).
    bits = np.where(bits > 0x7F800000, 0, bits)
    return np.clip(bits, 0, _ONE, out=bits)


def table_codes(tab: SRGB8Table, bits: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The table's codes of clamped bit patterns (:func:`_patterns`), and where a window holds one (numpy).

    Parameters
    ----------
    tab : SRGB8Table
    bits : int32 array, values in 0 .. the pattern of 1.0

    Returns
    -------
    codes : uint8 array, shaped as ``bits``
        The code below a window's start, ``k`` from it on (so provisional inside one).
    unsure : bool array, shaped as ``bits``
        True inside a window, where only OpenImageIO's conversion tells the code.
    """
    bucket = bits >> _SHIFT
    codes = tab.base[bucket]
    codes += bits >= tab.step[bucket]
    return codes, (bits >= tab.unsure_lo[bucket]) & (bits <= tab.unsure_hi[bucket])


def encode_srgb8(linear: np.ndarray, exposure: float = 0.0) -> np.ndarray | None:
    """What to hand OpenImageIO's PNG writer for a linear pass so that it writes film's bytes, fast.

    Parameters
    ----------
    linear : (H, W, C) float array
        A colour pass (any finite or non-finite values).
    exposure : float
        EV, as :func:`raycaster.film.encode_srgb`.

    Returns
    -------
    (H, W, C) uint8, (H, W, C) float32 or None
        The 8-bit codes OpenImageIO's ``colorconvert`` and its PNG writer's
        quantisation give, byte for byte. Where some value's code depends on
        its place in the buffer (an exact half after the conversion), a
        float32 image instead, for the writer to quantise as it always has:
        ``k / 255`` where the code ``k`` is known (which every rounding gives
        back as ``k``) and the converted value itself at the values in a window.
        Written with the same call and layout as :func:`raycaster.film.pass_image`'s
        image, it gives the same bytes. None only when the table cannot be built
        here: then use :func:`raycaster.film.pass_image`.
    """
    tab = table()
    if tab is None:
        return None
    linear = np.asarray(linear)
    compiled = _compiled()
    unsure = None
    if compiled is not None:
        x = _exposed(linear, exposure).reshape(-1)
        codes = np.empty(x.shape, np.uint8)
        listed = np.empty(_LISTED, np.int64)
        n = compiled.lookup(x.view(np.int32), _SHIFT, tab.base, tab.step, tab.unsure_lo, tab.unsure_hi, codes, listed)
        codes = codes.reshape(linear.shape)
        if n > _LISTED:
            compiled = None  # more than listed: find them as the numpy path does
        elif n:
            unsure = np.unravel_index(listed[:n], linear.shape)
            bits = x.view(np.int32)[listed[:n]]
    if compiled is None:
        bits = _patterns(linear, exposure)
        codes, mask = table_codes(tab, bits)
        unsure = np.nonzero(mask)
        bits = bits[unsure]
        if not bits.size:
            unsure = None
    if unsure is not None:
        bits = np.clip(np.where(bits > 0x7F800000, 0, bits), 0, _ONE)
        y = oiio_srgb(bits.view(np.float32))
        low, high = _codes(y)
        if (low != high).any():
            # Let the writer round these where they lie, as it rounded them before.
            return _carrier(codes, unsure, y)
        codes[unsure] = low
    return codes


def _carrier(codes: np.ndarray, where: tuple, y: np.ndarray) -> np.ndarray:
    """``codes / 255`` as float32 (every rounding of the PNG writer takes it back to the code), ``y`` at ``where``."""
    carrier = codes.astype(np.float32)
    carrier /= np.float32(255)  # in place, in float32: a third of the time of a table look-up
    carrier[where] = y
    return carrier


_numba_lock = threading.Lock()
_numba_tried = False
_numba = None


def _compiled():
    """:mod:`raycaster.srgb8_numba`, or None without numba or with the compiled path off (``RAYCASTER_NUMBA=0``)."""
    global _numba, _numba_tried
    from . import kernels

    if not kernels.enabled(None):
        return None
    with _numba_lock:
        if not _numba_tried:
            try:
                from . import srgb8_numba as _numba
            except ImportError:  # numba is not installed
                _numba = None
            _numba_tried = True
    return _numba
