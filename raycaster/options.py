"""How a render runs, as opposed to what it shows: one frozen, picklable record.

pbrt-v4's ``options.h`` keeps every setting of the renderer itself (as opposed
to the scene) in one struct handed to whatever needs it; :class:`RenderOptions`
is that struct here. It replaces the module globals the renderer used to read
(``render.BAND_PIXELS``, ``render.CULL_TO_BOUNDS``) so that a setting reaches a
worker thread or process with the call that uses it, and two renders with
different settings can run side by side.

None of these settings changes a pixel, bar ``robust`` and ``recenter``
(which exist to show what they buy): the tests hold images bit-identical across
band sizes, thread counts, the cull and the compiled and numpy paths.

The one environment variable kept is ``RAYCASTER_NUMBA``: a user without a
working numba (or chasing a suspected compiler fault) needs to turn the
compiled path off for a whole process, command line included, without editing
code. It is read when ``numba`` is left at None.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace
from typing import Literal

from .errors import SceneError

Backend = Literal["auto", "embree", "embreex"]

#: Spellings of "off" for ``RAYCASTER_NUMBA``.
_OFF = ("0", "false", "no", "off")


def default_threads() -> int:
    """The cores this process may run on (its CPU affinity, where the system reports one)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def numba_wanted_by_environment() -> bool:
    """Whether ``RAYCASTER_NUMBA`` leaves the compiled path on (any spelling of off turns it off)."""
    return os.environ.get("RAYCASTER_NUMBA", "1").strip().lower() not in _OFF


@dataclass(frozen=True)
class RenderOptions:
    """Settings of the renderer, passed explicitly to :func:`raycaster.render` and friends.

    Parameters
    ----------
    threads : int or None
        Worker threads; None is every core this process may run on. Capped at
        the number of bands, the most that can work at once.
    band_pixels : int
        Rays per band, the unit of work of a thread. Small enough that Ctrl-C is
        honoured within a band's time and the working set stays in cache; large
        enough that each stage's per-call cost is spread over many rays.
    cull : bool
        On the compiled path, shoot rays only for the pixels that can hit an
        object's bounds (``kernels_numba.ray_spans``). The image is the same
        either way, bit for bit; the switch is there to measure what it saves.
    cull_max_objects : int
        Above this many objects, one box and sphere around all of them is tested
        instead of one each (each test costs a few ns per culled pixel).
    fuse : bool
        On the compiled path, run surface, shading and film as one loop per band
        where the scene allows (no hit to refine onto a quadric). False runs the
        separate stages, the ones :func:`raycaster.shade_ray` explains; the image
        is the same to the bit (tested), so this is for tests and profiles.
    backend : {"auto", "embree", "embreex"}
        Who builds the BVHs and answers ray queries (:mod:`raycaster.accel`).
        ``embree`` calls the Embree 4 library that the embreex wheel ships
        through its C API (one BVH per shape, placed by instances; zero-copy
        builds); ``embreex`` goes through embreex's Python API (one flattened
        BVH, rebuilt when the camera moves). ``auto`` is ``embree`` when the
        library and numba are there, else ``embreex``.
    build_quality : {"auto", "low", "medium", "high"}
        Embree's BVH build quality on the ``embree`` backend. ``auto``: LOW for
        a shape of a million triangles or more, where building at MEDIUM costs
        more than it saves in a single frame, MEDIUM below
        (:data:`raycaster.accel.embree.LOW_QUALITY_FROM`; ``docs/performance.md``).
    robust : bool
        Embree's ``RTC_SCENE_FLAG_ROBUST``: watertight traversal, so that rays
        through shared edges and vertices of a closed mesh cannot slip through.
    recenter : bool
        Trace relative to the eye (the default, and the precise choice). False
        keeps world coordinates, only to show what recentring buys.
    numba : bool or None
        The compiled kernels (:mod:`raycaster.kernels`); None follows
        ``RAYCASTER_NUMBA`` (on unless it says off) and numba being installed.
    """

    threads: int | None = None
    band_pixels: int = 16384
    cull: bool = True
    cull_max_objects: int = 16
    fuse: bool = True
    backend: Backend = "auto"
    build_quality: Literal["auto", "low", "medium", "high"] = "auto"
    robust: bool = True
    recenter: bool = True
    numba: bool | None = None

    def __post_init__(self) -> None:
        if self.threads is not None and (isinstance(self.threads, bool) or int(self.threads) != self.threads):
            raise SceneError(f"threads: must be a whole number, got {self.threads!r}")
        if self.threads is not None and self.threads < 1:
            raise SceneError(f"threads: must be at least 1, got {self.threads}")
        if isinstance(self.band_pixels, bool) or int(self.band_pixels) != self.band_pixels or self.band_pixels < 1:
            raise SceneError(f"band_pixels: must be a whole number of at least 1, got {self.band_pixels!r}")
        if self.backend not in ("auto", "embree", "embreex"):
            raise SceneError(f"backend: must be one of auto, embree, embreex, got {self.backend!r}")
        if self.build_quality not in ("auto", "low", "medium", "high"):
            raise SceneError(f"build_quality: must be one of auto, low, medium, high, got {self.build_quality!r}")

    def with_(self, **changes) -> RenderOptions:
        """A copy with ``changes`` (the record is frozen)."""
        return replace(self, **changes)

    @property
    def use_numba(self) -> bool:
        """Whether the compiled path is asked for (:func:`raycaster.kernels.get` says whether it is there)."""
        return numba_wanted_by_environment() if self.numba is None else bool(self.numba)


#: The options of a call that gives none.
DEFAULT = RenderOptions()


def resolve(options: RenderOptions | None, **overrides) -> RenderOptions:
    """``options`` (default :data:`DEFAULT`) with the keyword arguments that are not None applied."""
    options = DEFAULT if options is None else options
    changes = {k: v for k, v in overrides.items() if v is not None}
    return replace(options, **changes) if changes else options
