"""The compiled look-up of :func:`raycaster.srgb8.encode_srgb8` (numba); imported by :mod:`raycaster.srgb8` only.

One pass over the pass's values, where the numpy path makes ten: the bit
pattern's clamp (NaN to 0), the bucket, the code, and whether it falls in a
window. Serial and ``nogil``: a frame's 0.9 million values take about a
millisecond, and a request thread of the viewer or a band of the CLI's streamed
PNG runs it while other threads render.
"""

from __future__ import annotations

import numpy as np
from numba import njit

#: As raycaster.srgb8: the pattern of 1.0, and patterns per bucket (2**SHIFT).
_ONE = np.int32(np.float32(1.0).view(np.int32))


@njit(nogil=True, cache=True, error_model="numpy")
def lookup(bits, shift, base, step, unsure_lo, unsure_hi, codes, unsure):  # pragma: no cover - compiled
    """Codes of float32 bit patterns (raw, any value), and where a window holds one.

    Parameters
    ----------
    bits : (N,) int32
        The exposed values' float32 patterns, unclamped.
    shift : int
    base, step, unsure_lo, unsure_hi : (B,) arrays
        :class:`raycaster.srgb8.SRGB8Table`.
    codes : (N,) uint8
        Written: the code of each value (a provisional one in a window).
    unsure : (M,) int64
        Written: the indices of the first M values that lie in a window.

    Returns
    -------
    int
        How many values lie in a window (more than M: only the first M are listed).
    """
    count = 0
    for i in range(bits.size):
        b = bits[i]
        # A NaN with its sign bit clear is above inf's pattern; negative values (and -0.0) are negative ints.
        if b > 0x7F800000 or b < 0:
            b = 0
        elif b > _ONE:
            b = _ONE
        j = b >> shift
        codes[i] = base[j] + (1 if b >= step[j] else 0)
        if b >= unsure_lo[j] and b <= unsure_hi[j]:
            if count < unsure.size:
                unsure[count] = i
            count += 1
    return count
