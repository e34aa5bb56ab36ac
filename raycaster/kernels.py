"""Compiled inner loops of the render path (numba), one loop per stage.

numpy spends most of a render making and re-reading temporary arrays: each
``a * b + c`` over half a million hit lanes is a full pass through memory. These
kernels do each stage in one loop that keeps a lane's values in registers:

- ``camera_rays``/``centre_rays``: the camera's rays through sample positions
  or pixel centres, computed in float64 as
  :meth:`raycaster.camera.Camera.generate_rays` does, then rounded once to the
  float32 that Embree traces;
- ``surface``: the surface record of the lanes that hit (what
  :func:`raycaster.integrator.trace` returns), in float64;
- ``shade``: the lecture's model (:func:`raycaster.shading.phong_model`),
  per lane and light, in float64;
- ``film``: the box filter of a band's samples into its pixels;
- ``render_band``: the last three fused into one call per band, for scenes with no
  curved primitive parts to refine;
- ``ray_spans``: per band row, the span of columns whose rays can meet an
  object's bounds (the cull, ``RenderOptions.cull``);
- ``crease_fans``: not a render stage but mesh loading's costliest step, the
  crease-preserving smooth normals of a mesh file without normals
  (:func:`raycaster.triangles._smooth_normals`), and its stages (``face_normals``,
  ``soft_edges``, ``join_fans``, ``corner_angles``, ``fan_normals_of``), which
  ``triangles._crease_fans`` shares out between two threads; ``edge_order``, its sort;
  ``position_ids`` and ``keep_triangles``, the grouping of vertex positions and
  the degenerate and duplicate triangle checks (:func:`raycaster.triangles.validate_triangles`);
  ``kept_order``, the sort done ahead of the checks cut to the faces they keep;
  ``unit_rows``, normals normalised in one pass;
  ``orient_to_normals``, a mesh's triangles turned to agree with its file normals.

The loops themselves are in :mod:`raycaster.kernels_numba`.

They are optional. Without numba installed (or with ``RenderOptions(numba=False)``,
or ``RAYCASTER_NUMBA=0`` in the environment) :func:`get` returns None and the
renderer runs the numpy code that these loops transcribe;
``tests/test_performance_paths.py`` checks the two agree. numba is imported only
when a render first needs it, and compiled kernels are cached on disk, so only
the first render on a machine pays the compilation (a few seconds).
"""

from __future__ import annotations

import threading

import numpy as np

from .lights import TYPE_CODE
from .options import RenderOptions, resolve

_lock = threading.Lock()
_kernels = None
_tried = False


def enabled(options: RenderOptions | None = None) -> bool:
    """Whether the compiled path is wanted: ``options.numba``, else ``RAYCASTER_NUMBA`` (``0`` turns it off)."""
    return resolve(options).use_numba


def get(options: RenderOptions | None = None):
    """The compiled kernels as a namespace, or None when numba is absent or not wanted (:func:`enabled`).

    The first call imports :mod:`raycaster.kernels_numba` (and numba) under a
    lock. numba compiles each kernel, or loads it from the on-disk cache, on the
    kernel's own first call, under numba's global compiler lock: worker threads
    that first call a kernel at once wait for one compilation, they do not race.
    """
    global _kernels, _tried
    if not enabled(options):
        return None
    if _tried:
        return _kernels
    with _lock:
        if not _tried:
            try:
                from . import kernels_numba as _kernels
            except ImportError:  # numba is not installed
                _kernels = None
            _tried = True
    return _kernels


def warm_up() -> threading.Thread | None:
    """numba's once-a-process set-up, started on a thread of its own; None when the compiled path is off.

    The first call of any compiled kernel in a process, cached or not, spends
    0.25-0.45 s (on a 2-core machine of this project's kind) filling numba's
    typing and lowering registries, which import ``scipy.linalg``. The command
    line starts this before it reads the scene and its mesh files, so that the
    set-up overlaps the reading (file reads and numpy's casts release the GIL)
    instead of delaying the first check of a large mesh.
    """
    kern = get()
    if kern is None:
        return None

    def first_call() -> None:
        rows = np.zeros((1, 3))
        kern.unit_rows(rows, rows)

    thread = threading.Thread(target=first_call, name="raycaster-numba-warm-up", daemon=True)
    thread.start()
    return thread


def pack_lights(lights) -> tuple[np.ndarray, np.ndarray]:
    """The lights as two tables the shading kernel can read.

    Returns
    -------
    codes : (L,) int64
        ``lights.POINT``, ``SPOT``, ``DIRECTIONAL`` or ``AMBIENT``.
    table : (L, 19) float64
        Per light: position (3), direction (3), ``I_d`` (3), ``I_s`` (3),
        attenuation ``kc, kl, kq`` (3), ``cutoff_deg``, ``exponent``, ``penumbra_deg``,
        and 1 if ``I_s`` is non-zero, else 0.
    """
    codes = np.array([TYPE_CODE[light.type] for light in lights], np.int64)
    table = np.zeros((len(lights), 19))
    for i, light in enumerate(lights):
        table[i, 0:3] = light.position
        table[i, 3:6] = light.direction
        table[i, 6:9] = light.diffuse
        table[i, 9:12] = light.specular
        table[i, 12:15] = light.attenuation
        table[i, 15] = light.cutoff_deg
        table[i, 16] = light.exponent
        table[i, 17] = light.penumbra_deg
        table[i, 18] = float(np.any(light.specular != 0))
    return codes, table
