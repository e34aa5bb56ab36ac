"""What a fresh frame costs a render, on 1 and 2 threads, and what was tried against it.

    python benchmarks/fresh_memory.py            # 1024 x 1024, about 1 minute
    python benchmarks/fresh_memory.py --quick    # 512 x 512, fewer repeats

``raycaster.render`` allocates a new frame (17 float32 channels, 68 bytes a
pixel) unless it is given one (``out=``), and the operating system zeroes each
new page on its first write. This script measures that cost two ways:

1. **Writes alone:** a frame's worth of memory written once, by one thread or by
   two (each its own half), into new memory and into memory written before.
2. **Whole renders** of ``throughput.py``'s benchmark scene (1 spp, all passes)
   into a fresh frame and into a reused one, on 1 and 2 threads, and the fresh
   frame again with each remedy tried against its cost:

   - *one buffer*: the seven passes carved out of one allocation, so that
     transparent huge pages cover all of it (separate arrays leave each one's
     unaligned ends in 4 KiB pages);
   - *faulted in on 2 threads*: each of two threads touches one page in 1024 of
     its half of every pass before the bands start;
   - *bands dealt from both halves*: the band queue alternates between the top and
     bottom halves of the image, so that the two threads fault different pages;
   - *no huge pages*: numpy's ``madvise(MADV_HUGEPAGE)`` turned off.

   Each remedy is patched into the render for this script only; none is in the
   renderer, because none beat the run-to-run noise (docs/performance.md,
   "Fresh memory", quotes this script). All variants run interleaved, repeat by
   repeat, so that a neighbour's load falls on all alike.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import itertools
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from throughput import icosphere, mesh_scene  # noqa: E402

import raycaster  # noqa: E402
from raycaster import schedule  # noqa: E402
from raycaster.film import PASS_CHANNELS, Frame  # noqa: E402

#: Four-byte floats per 4 KiB page: touching one in this many faults every page.
PAGE_FLOATS = 1024


@functools.cache
def _kernels():
    """``fill(a, lo, hi)`` writes ``a[lo:hi]``; ``touch`` writes one float per page of it. Both release the GIL."""
    try:
        import numba
    except ImportError:
        sys.exit("fresh_memory.py needs numba (to write memory from two threads at once); pip install -e '.[bench]'")

    @numba.njit(nogil=True)
    def fill(a, lo, hi):
        for i in range(lo, hi):
            a[i] = 1.0

    @numba.njit(nogil=True)
    def touch(a, lo, hi):
        for i in range(lo, hi, PAGE_FLOATS):
            a[i] = 0.0

    return fill, touch


def write_table(side: int, repeats: int) -> None:
    """A frame's worth of float32 written once: new memory against memory written before."""
    fill, _ = _kernels()
    shapes = [side * side * channels for _, channels in PASS_CHANNELS]
    old = [np.empty(n, np.float32) for n in shapes]

    def write(arrays, threads: int) -> None:
        def part(k: int) -> None:
            for a in arrays:
                fill(a, k * a.size // threads, (k + 1) * a.size // threads)

        workers = [threading.Thread(target=part, args=(k,)) for k in range(threads)]
        for w in workers:
            w.start()
        for w in workers:
            w.join()

    write(old, 1)  # compiles, and makes ``old`` memory written before
    runs = {}
    for _ in range(repeats):
        for threads in (1, 2):
            for fresh in (True, False):
                arrays = [np.empty(n, np.float32) for n in shapes] if fresh else old
                start = time.perf_counter()
                write(arrays, threads)
                runs.setdefault((threads, fresh), []).append(time.perf_counter() - start)
                del arrays
    ms = {k: float(np.median(v)) * 1e3 for k, v in runs.items()}
    mb = sum(shapes) * 4 / 1e6
    print(f"## Writes alone: {mb:.0f} MB ({side}x{side}, {len(shapes)} passes) written once, "
          f"ms (median of {repeats})\n")  # fmt: skip
    print("| threads | new memory | written before | difference |")
    print("| ---: | ---: | ---: | ---: |")
    for threads in (1, 2):
        new, before = ms[threads, True], ms[threads, False]
        print(f"| {threads} | {new:.1f} | {before:.1f} | {new - before:.1f} |")


def _one_buffer(cls, height: int, width: int) -> Frame:
    total = sum(channels for _, channels in PASS_CHANNELS) * height * width
    buffer, at, passes = np.empty(total, np.float32), 0, {}
    for name, channels in PASS_CHANNELS:
        n = channels * height * width
        passes[name] = buffer[at : at + n].reshape((height, width) if channels == 1 else (height, width, channels))
        at += n
    passes["uv"][:] = 0.0  # as Frame.allocate gives it: only a textured render writes the uv pass
    return cls(**passes)


@contextlib.contextmanager
def remedy(name: str):
    """Patch one remedy into ``raycaster.schedule`` for the duration."""
    allocate, bands = Frame.allocate.__func__, schedule._bands
    hugepage, pool = None, None
    try:
        if name == "one buffer":
            Frame.allocate = classmethod(_one_buffer)
        elif name == "faulted in on 2 threads":
            _, touch = _kernels()
            pool = ThreadPoolExecutor(2)

            def faulted(cls, height, width):
                frame = allocate(cls, height, width)
                flat = [getattr(frame, n).reshape(-1) for n, _ in PASS_CHANNELS]

                def half(k: int) -> None:
                    for a in flat:
                        touch(a, k * a.size // 2, (k + 1) * a.size // 2)

                list(pool.map(half, (0, 1)))
                return frame

            faulted(Frame, 8, 8)  # compile outside the clock
            Frame.allocate = classmethod(faulted)
        elif name == "bands dealt from both halves":

            def dealt(width, height, samples, band_pixels):
                all_bands = bands(width, height, samples, band_pixels)
                half = (len(all_bands) + 1) // 2
                top, bottom = all_bands[:half], all_bands[half:]
                return [b for pair in itertools.zip_longest(top, bottom) for b in pair if b is not None]

            schedule._bands = dealt
        elif name == "no huge pages":
            try:
                from numpy._core.multiarray import _get_madvise_hugepage, _set_madvise_hugepage
            except ImportError:  # numpy 1.x
                from numpy.core.multiarray import _get_madvise_hugepage, _set_madvise_hugepage

            hugepage = _get_madvise_hugepage()
            _set_madvise_hugepage(False)
        yield
    finally:
        Frame.allocate = classmethod(allocate)
        schedule._bands = bands
        if pool is not None:
            pool.shutdown()
        if hugepage is not None:
            _set_madvise_hugepage(hugepage)


def render_table(side: int, repeats: int) -> None:
    scene = mesh_scene(icosphere(6), side, side)
    prep = raycaster.prepare(scene, side, side)
    reused = raycaster.render(scene, side, side, 1, 2, prepared=prep)  # warm-up, and the frame to reuse
    expected = reused.map(np.copy)
    variants = ["reused frame (`out=`)", "fresh frame (as shipped)", "one buffer", "faulted in on 2 threads",
                "bands dealt from both halves", "no huge pages"]  # fmt: skip
    runs: dict = {}
    for _ in range(repeats):
        for variant in variants:
            out = reused if variant.startswith("reused") else None
            with remedy(variant):
                for threads in (1, 2):
                    start = time.perf_counter()
                    frame = raycaster.render(scene, side, side, 1, threads, prepared=prep, out=out)
                    runs.setdefault((variant, threads), []).append(time.perf_counter() - start)
                    # A remedy may move memory about, never change a pixel.
                    for name, _ in PASS_CHANNELS:
                        if not np.array_equal(getattr(frame, name), getattr(expected, name), equal_nan=True):
                            sys.exit(f"fresh_memory.py: {variant}, {threads} threads changed the {name} pass")
                    del frame  # a fresh frame is freed outside the clock
    ms = {k: float(np.median(v)) * 1e3 for k, v in runs.items()}
    base = {t: ms[variants[0], t] for t in (1, 2)}
    print(f"\n## Whole renders, {side}x{side} icosphere, 1 spp, all passes, ms (median of {repeats})\n")
    print("| frame | 1 thread | 2 threads | over reused, 1 / 2 threads | 2 threads over 1 |")
    print("| --- | ---: | ---: | ---: | ---: |")
    for variant in variants:
        one, two = ms[variant, 1], ms[variant, 2]
        print(f"| {variant} | {one:.1f} | {two:.1f} | {one - base[1]:.1f} / {two - base[2]:.1f} | {one / two:.2f}x |")
    print("\nEvery variant's frame was identical, pass by pass, to the first render's.")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="512 x 512 and fewer repeats")
    args = parser.parse_args(argv)
    side, repeats = (512, 3) if args.quick else (1024, 15)
    print(f"raycaster {raycaster.__version__}, {'quick' if args.quick else 'full'} run\n")
    write_table(side, repeats)
    render_table(side, repeats)


if __name__ == "__main__":
    main()
