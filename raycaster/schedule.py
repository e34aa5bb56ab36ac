"""Scheduling: a render's bands on a thread pool, in order, cancellable, streamed.

:func:`render` fills a whole :class:`~raycaster.film.Frame`; :func:`render_to_file`
streams finished bands to an EXR or PNG in order, so memory does not grow with
the image. Both prepare the scene first (:func:`raycaster.geometry.prepare`,
which takes what it can from the scene's cache) and then run
:func:`raycaster.integrator._render_band` over the bands of
:func:`_bands` on ``threads`` threads (Embree, numpy and the compiled kernels
release the GIL). A set cancel event (the CLI's Ctrl-C) stops new bands and
raises :class:`KeyboardInterrupt`.
"""

from __future__ import annotations

import numbers
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from concurrent.futures import TimeoutError as FutureTimeout
from pathlib import Path

import numpy as np

from .diagnostics import ImageStats, render_warnings, warn
from .errors import SceneError
from .film import PASS_CHANNELS, Frame
from .geometry import PreparedScene, prepare, scene_cache
from .integrator import _context, _render_band
from .options import RenderOptions, default_threads, resolve
from .resources import check_render_memory
from .scene import Scene

#: The passes a PNG shows with exposure, which can clip to white.
_COLOUR_PASSES = ("beauty", "ambient", "diffuse", "specular")


def frame_metadata(prep: PreparedScene, samples: int, threads: int, seconds: float) -> dict:
    """The EXR header: camera matrices and the settings that made the image."""
    scene = prep.scene
    return {
        "worldtocamera": scene.camera.world_to_camera(),
        "worldtoscreen": scene.camera.world_to_screen(prep.width, prep.height),
        "Software": "raycaster",
        "raycaster:scene": str(scene.path) if scene.path else "(built in Python)",
        "raycaster:samples": samples,
        "raycaster:threads": threads,
        "raycaster:camera": scene.camera.type,
        # What Frame.color holds where nothing was hit; the EXR's R, G, B leave it
        # out (premultiplied over nothing), and a compositor puts it back from here.
        "raycaster:background": tuple(float(x) for x in scene.image.background),
        "raycaster:tessellation_tolerance_px": scene.image.tessellation_tolerance,
        "raycaster:triangles": prep.triangle_count,
        "raycaster:render_seconds": round(seconds, 6),
    }


def render(
    scene: Scene,
    width: int | None = None,
    height: int | None = None,
    samples: int | None = None,
    threads: int | None = None,
    *,
    options: RenderOptions | None = None,
    prepared: PreparedScene | None = None,
    progress: Callable[[int, int], None] | None = None,
    cancel: threading.Event | None = None,
    out: Frame | None = None,
) -> Frame:
    """Render a scene to a :class:`Frame` with every pass.

    Parameters
    ----------
    scene : Scene
    width, height, samples : int, optional
        Override the scene's ``[image]`` settings.
    threads : int, optional
        Worker threads; default ``options.threads``, else all the cores
        available. The image does not depend on it (bit for bit).
    options : RenderOptions, optional
        How to render (band size, cull, backend...); see :mod:`raycaster.options`.
    prepared : PreparedScene, optional
        Not needed: the scene keeps its geometry between renders and rebuilds
        only what an edit touched (:mod:`raycaster.geometry`). Still accepted,
        for the size and options it was prepared with; the scene is prepared
        again from its cache all the same, so an edit made since is never lost.
    progress : callable, optional
        Called as ``progress(rows_done, rows_total)`` from the calling thread.
    cancel : threading.Event, optional
        Set it (e.g. from a signal handler) to stop the render; bands not yet
        started are skipped and :class:`KeyboardInterrupt` is raised.
    out : Frame, optional
        A frame of this size to render into (every pixel of every pass is
        overwritten, the metadata replaced), e.g. a previous render's. Repeated
        renders (an animation, a parameter sweep) then reuse its memory instead
        of page-faulting 68 bytes per pixel afresh: about 8-12 ms per Mpix on the
        benchmark machine (``docs/performance.md``). Its passes must be C-contiguous float32.

    Returns
    -------
    Frame
        ``out`` when given, else a new frame.

    Examples
    --------
    >>> import raycaster
    >>> scene = raycaster.load_scene("scenes/lecture.toml")  # doctest: +SKIP
    >>> frame = raycaster.render(scene, width=64, height=48)  # doctest: +SKIP
    >>> frame.color.shape  # doctest: +SKIP
    (48, 64, 3)
    """
    return _render(scene, width, height, samples, threads, options, prepared, progress, cancel, out, exposure=0.0)


def _render(scene, width, height, samples, threads, options, prepared, progress, cancel, out, *, exposure):
    """:func:`render`, whose saturation warning is for a picture shown at ``exposure`` (None: no picture)."""
    start = time.perf_counter()
    options = options_for(options, prepared)
    width, height, samples, threads = render_settings(scene, prepared, width, height, samples, threads, options)
    if out is not None:
        _check_out(out, height, width)
    # Before any work; a given frame needs no room, only the bands do (as when streaming).
    check_render_memory(
        width, height, samples, threads=threads, band_pixels=options.band_pixels, streaming=out is not None
    )
    prepared = prepare(scene, width, height, options=options)
    # Every pixel is written by its band, so the passes need no filling first,
    # but for uv, which only a textured scene writes (a given frame may hold one's).
    frame = scene_cache(scene).film.allocate(height, width) if out is None else out
    if out is not None and not prepared.textured:
        out.uv[:] = 0.0
    bands = _bands(width, height, samples, options.band_pixels)
    cancel = cancel or threading.Event()
    ctx = _context(prepared)
    seed = scene.image.seed

    def work(i: int) -> int:
        if not cancel.is_set():
            _render_band(prepared, frame, *bands[i], samples, seed, ctx=ctx)
        return bands[i][1] - bands[i][0]

    done = 0
    # render() says exposure 0: how write_image's PNG and a notebook (Frame._repr_png_) show it.
    stats = ImageStats(clipped=exposure == 0.0)

    def finished(i: int, rows: int) -> None:
        nonlocal done
        done += rows
        stats.add(frame.rows(*bands[i]))  # on this thread, while the pool renders the next bands
        if progress:
            progress(done, height)

    _run_in_order(len(bands), work, finished, threads, cancel, ahead=len(bands))
    frame.metadata = frame_metadata(prepared, samples, threads, time.perf_counter() - start)
    warn(render_warnings(prepared, stats), stacklevel=3)  # the caller of render (or render_to_file)
    return frame


def options_for(options: RenderOptions | None, prepared: PreparedScene | None) -> RenderOptions:
    """The options of a render: as given, else those ``prepared`` was made with, else the defaults."""
    if options is not None:
        return options
    return prepared.options if prepared is not None else resolve(None)


def render_settings(
    scene: Scene, prepared, width, height, samples, threads, options: RenderOptions | None = None
) -> tuple[int, int, int, int]:
    """Width, height, samples and threads of a render: as given, or (None) the defaults.

    The defaults are the prepared scene's size, else the scene's ``[image]``, and
    ``options.threads``, else all the cores. A width or a height alone gives the
    other side from that size's aspect ratio (rounded, at least 1). 0 is not
    "the default": it is an error, as any value below 1.
    Threads are capped at the number of bands, the most that can work at once,
    so that the EXR header and the CLI report the threads a render used.
    """
    base_w, base_h = (prepared.width, prepared.height) if prepared else (scene.image.width, scene.image.height)
    # One side alone keeps the scene's aspect, as for glTF and mesh files: the
    # window is fixed by the camera (an orthographic window, a perspective fov
    # across the height), so a changed aspect would crop or stretch the picture.
    if width is not None and height is None:
        height = max(1, round(_whole("width", width) * base_h / base_w))
    elif height is not None and width is None:
        width = max(1, round(_whole("height", height) * base_w / base_h))
    width = base_w if width is None else width
    height = base_h if height is None else height
    if samples is None:
        samples = scene.image.samples
    options = options or resolve(None)
    if threads is None:
        threads = options.threads
    if threads is None:
        threads = default_threads()
    # As the command line: whole numbers only. int() would take "8", 2.9 (as 2)
    # and True (as 1) without a word.
    width, height = _whole("width", width), _whole("height", height)
    samples, threads = _whole("samples", samples), _whole("threads", threads)
    if width < 1 or height < 1 or samples < 1:
        raise SceneError(f"image: width, height and samples must be at least 1, got {width}, {height}, {samples}")
    if threads < 1:
        raise SceneError(f"threads: must be at least 1, got {threads}")
    return width, height, samples, min(threads, _band_count(width, height, samples, options.band_pixels))


def _whole(name: str, value) -> int:
    """``value`` as an int if it is a whole number (an int, or an integral numpy integer), else SceneError."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise SceneError(f"{name}: expected a whole number, got {value!r}")
    return int(value)


def _check_out(frame: Frame, height: int, width: int) -> None:
    """Raise ValueError, naming the pass, unless the bands can write into ``frame``'s passes in place."""
    for name, channels in PASS_CHANNELS:
        a = getattr(frame, name)
        shape = (height, width) if channels == 1 else (height, width, channels)
        if not isinstance(a, np.ndarray) or a.shape != shape or a.dtype != np.float32:
            got = f"{a.dtype} {a.shape}" if isinstance(a, np.ndarray) else type(a).__name__
            raise ValueError(f"out.{name}: must be float32 of shape {shape} for this render, got {got}")
        if not (a.flags.c_contiguous and a.flags.writeable):
            raise ValueError(f"out.{name}: must be a writeable C-contiguous array (the bands write into it in place)")


def _band_rows(width: int, samples: int, band_pixels: int) -> int:
    return max(1, band_pixels // (width * samples))


def _bands(width: int, height: int, samples: int, band_pixels: int) -> list[tuple[int, int]]:
    """Whole-row bands of about ``band_pixels`` rays, top to bottom."""
    band_rows = _band_rows(width, samples, band_pixels)
    return [(r, min(r + band_rows, height)) for r in range(0, height, band_rows)]


def _band_count(width: int, height: int, samples: int, band_pixels: int) -> int:
    """``len(_bands(...))``, without making the list (sizes are not yet checked)."""
    return -(-height // _band_rows(width, samples, band_pixels))


def _run_in_order(
    count: int,
    work: Callable[[int], object],
    finished: Callable[[int, object], None],
    threads: int,
    cancel: threading.Event,
    *,
    ahead: int,
) -> None:
    """Run ``work(0 .. count - 1)`` on ``threads`` threads; ``finished(i, result)`` in order of ``i``.

    ``finished`` runs on the calling thread. At most ``ahead`` items are started
    beyond the oldest unfinished one, which bounds the results held (the
    streaming writer's memory). A set ``cancel`` (or Ctrl-C) stops new items and
    raises :class:`KeyboardInterrupt`.
    """
    if threads == 1:
        for i in range(count):
            if cancel.is_set():
                raise KeyboardInterrupt
            result = work(i)
            # ``work`` skips an item once ``cancel`` is set, and it may have been
            # set since the check above: never pass a skipped item on.
            if cancel.is_set():
                raise KeyboardInterrupt
            finished(i, result)
        return
    with ThreadPoolExecutor(max_workers=threads, thread_name_prefix="raycaster") as pool:
        futures: dict[int, object] = {}
        submitted = 0
        try:
            for i in range(count):
                while submitted < count and submitted < i + max(1, ahead):
                    futures[submitted] = pool.submit(work, submitted)
                    submitted += 1
                while True:
                    if cancel.is_set():
                        raise KeyboardInterrupt
                    try:
                        result = futures[i].result(timeout=0.1)
                        break
                    except FutureTimeout:
                        continue
                del futures[i]
                if cancel.is_set():
                    raise KeyboardInterrupt
                finished(i, result)
        except BaseException:
            cancel.set()
            for fut in futures.values():
                fut.cancel()
            raise


def render_to_file(
    scene: Scene,
    path,
    width: int | None = None,
    height: int | None = None,
    samples: int | None = None,
    threads: int | None = None,
    *,
    options: RenderOptions | None = None,
    prepared: PreparedScene | None = None,
    progress: Callable[[int, int], None] | None = None,
    cancel: threading.Event | None = None,
    exposure: float = 0.0,
    pass_name: str = "beauty",
):
    """Render straight into an image file, as :func:`render` then :func:`raycaster.write_image` would.

    The file is streamed: bands go to it, in order, as they finish, and at most
    two bands per thread are in flight or waiting, so memory does not grow with
    the image (``docs/performance.md`` gives the bound). An EXR holds every pass
    and the header :func:`render` gives (``raycaster:render_seconds``, unknown
    when the header is written, is filled in once the last band is). A PNG
    holds one pass; only the ``depth`` pass, scaled by the depth range of the
    whole image, is rendered in memory first and written as
    :func:`raycaster.write_image` does. The file appears atomically and not at
    all on an error or Ctrl-C. An unknown ending or pass, or a missing
    directory, is refused before any work.

    Returns
    -------
    Path
        The path written.

    Examples
    --------
    >>> from raycaster import render_to_file  # doctest: +SKIP
    >>> render_to_file(raycaster.load_scene("scenes/lecture.toml"), "big.exr", 8192, 3072)  # doctest: +SKIP
    """
    from .film import AtomicOutput, StreamingEXR, StreamingPNG, check_output, write_image

    start = time.perf_counter()
    fmt = check_output(path, pass_name)  # before any work
    options = options_for(options, prepared)
    if fmt == "png" and pass_name == "depth":
        # The depth pass is scaled over the image, never clipped: no saturation to warn of.
        frame = _render(scene, width, height, samples, threads, options, prepared, progress, cancel, None,
                        exposure=None)  # fmt: skip
        return write_image(frame, path, exposure=exposure, pass_name=pass_name)
    width, height, samples, threads = render_settings(scene, prepared, width, height, samples, threads, options)
    check_render_memory(width, height, samples, threads=threads, band_pixels=options.band_pixels, streaming=True)
    prepared = prepare(scene, width, height, options=options)
    bands = _bands(width, height, samples, options.band_pixels)
    cancel = cancel or threading.Event()
    ctx = _context(prepared)
    seed = scene.image.seed
    # The header is written before the first band: the seconds are a placeholder
    # until the last band is in (StreamingEXR.set_late_attribute).
    metadata = frame_metadata(prepared, samples, threads, 0.0)
    # An EXR is stored unclipped: only a PNG of a colour pass at the default exposure
    # is warned of (one chosen by hand was chosen looking at the picture).
    stats = ImageStats(clipped=fmt == "png" and pass_name in _COLOUR_PASSES and exposure == 0.0)

    def work(i: int) -> Frame | None:
        if cancel.is_set():
            return None
        row0, row1 = bands[i]
        band = Frame.allocate(row1 - row0, width)
        _render_band(prepared, band, row0, row1, samples, seed, local=True, ctx=ctx)
        return band

    final = Path(path)
    with (
        AtomicOutput(final) as tmp,
        (
            StreamingEXR(tmp, width, height, metadata, final=final)
            if fmt == "exr"
            else StreamingPNG(tmp, width, height, pass_name, exposure, final=final)
        ) as out,
    ):

        def finished(i: int, band: Frame) -> None:
            out.write_rows(bands[i][0], band)
            stats.add(band)
            if progress:
                progress(bands[i][1], height)

        _run_in_order(len(bands), work, finished, threads, cancel, ahead=2 * threads)
        if fmt == "exr":
            out.set_late_attribute("raycaster:render_seconds", round(time.perf_counter() - start, 6))
    messages = render_warnings(prepared, stats)
    if pass_name == "uv" and not prepared.textured:
        # Filled on the textured path alone (docs/formats.md): say why the picture is black.
        messages.append("--pass uv: no material of this scene has a texture map, so the uv pass is black")
    warn(messages, stacklevel=2)  # once the file is in place
    return final
