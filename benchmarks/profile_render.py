"""Where a render's time goes: the benchmark scene of ``throughput.py``, stage by stage, on one thread.

    python benchmarks/profile_render.py            # stage table, then pyinstrument's profile if installed
    python benchmarks/profile_render.py --quick    # 512 x 512, fewer repeats

The stage table replays the band loop of ``raycaster.render`` for a scene with
no curved parts (the fused path) with a clock around each call: camera rays
(``kernels_numba.centre_rays``), Embree (``Accelerator.run``, embreex's ``run``
with ``output=1``) and the fused surface-shading-film loop
(``kernels_numba.render_band``), into a fresh frame (what ``render`` does) and
into a reused one (``render(out=...)``). Then the bare embreex loop on the same
rays, and whole ``render`` calls, for comparison. Then what the cull saves on
the project's scenes (rays shot; time with ``RenderOptions.cull`` on and
off). docs/performance.md quotes its output.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from throughput import icosphere, mesh_scene  # noqa: E402

import raycaster  # noqa: E402
from raycaster import integrator, schedule  # noqa: E402
from raycaster.options import RenderOptions  # noqa: E402


def band_loop(prep, ctx, bands, frame, clock: dict) -> None:
    """``render``'s fused band loop on one thread, each stage timed into ``clock``."""
    samples = 1
    for row0, row1 in bands:
        start = time.perf_counter()
        out = integrator._band_views(frame, row0, row1)
        # With the cull, as render does: rays only for the pixels that can hit.
        origins, directions, first, last = integrator._band_rays(prep, row0, row1, samples, 0, ctx)
        if origins.shape[0] == 0:
            out.fill_misses(prep.scene.image.background)
            clock["camera rays"] += time.perf_counter() - start
            continue
        mid = time.perf_counter()
        hits = prep.accel.run(origins, directions)
        end = time.perf_counter()
        ctx.kern.render_band(
            samples, hits["geomID"], hits["primID"], hits["u"], hits["v"], hits["Ng"], hits["tfar"],
            origins, directions, prep.offsets, prep.vertex_normals, prep.flat, prep.curved, prep.material,
            prep.rho_a, prep.rho_d, prep.rho_s, prep.alpha, ctx.power, ctx.total_ambient, ctx.codes, ctx.table,
            ctx.offset, ctx.basis[2], prep.scene.image.background, first, last, prep.width,
            prep.vertices, prep.faces, prep.placement, ctx.curve,
            out.color, out.alpha, out.depth, out.normal, out.ambient, out.diffuse, out.specular,
        )  # fmt: skip
        done = time.perf_counter()
        clock["camera rays"] += mid - start
        clock["Embree run(output=1)"] += end - mid
        clock["fused kernel (surface, shading, film)"] += done - end


def stage_table(side: int, repeats: int) -> tuple:
    scene = mesh_scene(icosphere(6), side, side)
    prep = raycaster.prepare(scene, side, side)
    ctx = integrator._context(prep)
    if not ctx.fused:
        sys.exit("profile_render.py needs numba (the fused path); pip install -e '.[bench]'")
    bands = schedule._bands(side, side, 1, prep.options.band_pixels)
    reused = raycaster.render(scene, side, side, 1, 1, prepared=prep)  # warm-up, and the frame to reuse
    mpix = side * side / 1e6
    print(f"## Stages of a {side}x{side} render, 1 thread, ms per Mpix (median of {repeats})\n")
    print("| stage | fresh frame | reused frame |")
    print("| --- | ---: | ---: |")
    columns = {}
    for label, fresh in (("fresh frame", True), ("reused frame", False)):
        runs = []
        for _ in range(repeats):
            clock = dict.fromkeys(("camera rays", "Embree run(output=1)", "fused kernel (surface, shading, film)"), 0.0)
            start = time.perf_counter()
            band_loop(prep, ctx, bands, raycaster.Frame.allocate(side, side) if fresh else reused, clock)
            clock["total"] = time.perf_counter() - start
            runs.append(clock)
        columns[label] = {k: float(np.median([r[k] for r in runs])) * 1e3 / mpix for k in runs[0]}
    for key in columns["fresh frame"]:
        print(f"| {key} | {columns['fresh frame'][key]:.1f} | {columns['reused frame'][key]:.1f} |")

    rays = [integrator._band_rays(prep, r0, r1, 1, 0, ctx, cull=False)[:2] for r0, r1 in bands]

    def bare() -> None:
        for o, d in rays:
            prep.accel.run(o, d)

    def timed(fn) -> float:
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            fn()
            times.append(time.perf_counter() - start)
        return float(np.median(times)) * 1e3 / mpix

    print("\n| for comparison | ms per Mpix |")
    print("| --- | ---: |")
    print(f"| bare embreex `run(output=1)`, same rays and bands | {timed(bare):.1f} |")
    fresh = timed(lambda: raycaster.render(scene, prepared=prep, threads=1))
    print(f"| `raycaster.render`, 1 thread, fresh frame | {fresh:.1f} |")
    print(f"| `raycaster.render(out=...)`, 1 thread, reused frame | "
          f"{timed(lambda: raycaster.render(scene, prepared=prep, threads=1, out=reused)):.1f} |")  # fmt: skip
    return scene, prep


def pyinstrument_profile(scene, prep) -> None:
    try:
        from pyinstrument import Profiler
    except ImportError:
        print("\n(pyinstrument is not installed: pip install -e '.[bench]' for the call profile)")
        return
    profiler = Profiler(interval=0.0005)
    profiler.start()
    for _ in range(3):
        raycaster.render(scene, prepared=prep, threads=1)
    profiler.stop()
    print(
        "\n## pyinstrument, three renders, 1 thread (compiled numba code shows at top level: it has no Python frame)\n"
    )
    print("```")
    print(profiler.output_text(unicode=False, color=False, show_all=False).strip())
    print("```")


def cull_table(width: int, height: int, repeats: int) -> None:
    """What the cull saves on the project's own scenes: rays shot, and render time with it on and off."""
    print(f"\n## The cull on the project scenes, {width}x{height}, 1 thread, reused frame (median of {repeats})\n")
    print("| scene | pixels hit | pixels shot | ms, cull on | ms, cull off |")
    print("| --- | ---: | ---: | ---: | ---: |")
    for name in ("lecture", "mesh", "primitives", "room"):
        scene = raycaster.load_scene(ROOT / "scenes" / f"{name}.toml")
        prep = raycaster.prepare(scene, width, height)
        frame = raycaster.render(scene, width, height, 1, 1, prepared=prep)
        ctx = integrator._context(prep)
        shot = sum(
            len(integrator._band_rays(prep, r0, r1, 1, 0, ctx)[0])
            for r0, r1 in schedule._bands(width, height, 1, prep.options.band_pixels)
        )
        runs = {True: [], False: []}
        # Interleaved, so that a neighbour's load falls on both alike.
        for _ in range(repeats):
            for cull in (True, False):
                start = time.perf_counter()
                raycaster.render(scene, width, height, 1, 1, options=RenderOptions(cull=cull), out=frame)
                runs[cull].append(time.perf_counter() - start)
        times = {cull: float(np.median(r)) * 1e3 for cull, r in runs.items()}
        hit, shot = (frame.alpha > 0).mean(), shot / (width * height)
        print(f"| {name} | {hit:.1%} | {shot:.1%} | {times[True]:.0f} | {times[False]:.0f} |")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="512 x 512 and fewer repeats")
    args = parser.parse_args(argv)
    side, repeats = (512, 3) if args.quick else (1024, 9)
    scene, prep = stage_table(side, repeats)
    cull_table(*((320, 240, 3) if args.quick else (1024, 768, 9)))
    pyinstrument_profile(scene, prep)


if __name__ == "__main__":
    main()
