"""Where the direct loop's time goes: the loop cut short after each stage, on one thread.

    python benchmarks/direct_stages.py            # full frame: camera inside the icosphere, every pixel hit
    python benchmarks/direct_stages.py --half     # the 1024^2 view of benchmarks/engine.py, about half hit
    python benchmarks/direct_stages.py --quick    # 256^2, smoke test

``kernels_numba.render_band_direct`` is compiled again from its own source with
a ``stage`` argument and a ``continue`` after each stage of a packet (rays,
Embree's query, the surface record, the refinement, the shading, the pixels),
so that each row of the table is the loop with everything after that stage
left out: the differences between rows are the stages' costs. Cut loops write
less, so the rows are lower bounds on what the stages cost inside the whole
loop. The markers are lines of the kernel's source: the script stops with a
message if the kernel no longer has them. Prints a Markdown table
(``docs/performance.md`` pastes it).
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from throughput import icosphere, mesh_scene  # noqa: E402

import raycaster  # noqa: E402
from raycaster import RenderOptions, integrator, schedule  # noqa: E402
from raycaster import kernels_numba as kn  # noqa: E402

#: (marker line of the kernel, the stage that ends there); a cut goes after each.
STAGES = [
    ("            capi.intersect8(scene, buf, valid, coherent)\n", "camera rays (and the culled pixels)"),
    ("            # Which lanes hit, decided once (lane_g: the global triangle, -1 for a\n", "Embree's query"),
    ("            # The curved lanes refined, and whether every hit lane has one material.\n", "surface record"),
    ("            if any_hit and uniform:\n", "refinement, material check"),
    ("            _packet_film(scratch, lanes, offset, w, background)\n", "shading"),
]


def staged_kernel():
    """``render_band_direct`` with a leading ``stage`` argument: stage s stops each packet after stage s."""
    source = Path(kn.__file__).read_text()
    start = source.index("@jit\ndef render_band_direct(")
    body = source[start : source.index("\n\n# -- Texture maps", start)]
    body = body.replace("@jit\ndef render_band_direct(\n    scene,", "def staged(\n    stage, scene,", 1)
    for s, (marker, _) in enumerate(STAGES):
        if body.count(marker) != 1:
            raise SystemExit(f"direct_stages.py: the kernel no longer has the line {marker.strip()!r}; update STAGES")
        body = body.replace(marker, f"            if stage == {s}:\n                continue\n" + marker, 1)
    namespace = dict(vars(kn))
    exec(compile(body, kn.__file__, "exec"), namespace)  # the kernel module's own globals, so inlining works
    from numba import njit

    return njit(nogil=True, error_model="numpy")(namespace["staged"])  # as kn.jit, but not cached


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--half", action="store_true", help="the half-empty view, with the cull")
    ap.add_argument("--quick", action="store_true", help="256 x 256, 3 repeats")
    args = ap.parse_args(argv)
    warnings.filterwarnings("ignore", category=raycaster.RaycasterWarning)
    side, repeats = (256, 3) if args.quick else (1024, 9)
    scene = mesh_scene(icosphere(6), side, side)
    if not args.half:
        scene.camera.eye = np.zeros(3)
        scene.camera.look_at = np.array([0.0, 0.0, -1.0])
        scene.lights[0].position = np.array([0.2, 0.3, 0.1])
    options = RenderOptions(cull=args.half)
    frame = raycaster.render(scene, side, side, 1, 1, options=options)
    prep = raycaster.prepare(scene, side, side, options=options)
    ctx = integrator._context(prep)
    if ctx.direct_scene is None:
        raise SystemExit("direct_stages.py: no direct loop on this install (it needs numba and Embree's C API)")
    kernel = staged_kernel()
    bands = schedule._bands(side, side, 1, options.band_pixels)

    def run(stage: int) -> None:
        for row0, row1 in bands:
            out = integrator._band_views(frame, row0, row1)
            _, _, first, last = integrator._band_spans(prep, row0, row1, 1, 0, ctx)
            kernel(stage, *integrator.direct_arguments(prep, ctx, row0, row1, first, last, out))

    stages = len(STAGES) + 1  # the last runs the whole loop
    for s in range(stages):
        run(s)  # compile and warm
    times = {s: [] for s in range(stages)}
    for _ in range(repeats):
        for s in range(stages):
            start = time.perf_counter()
            run(s)
            times[s].append(time.perf_counter() - start)
    full = [float(np.median(times[s])) * 1e3 for s in range(stages)]
    whole = []
    for _ in range(repeats):
        start = time.perf_counter()
        raycaster.render(scene, side, side, 1, 1, options=options, out=frame)
        whole.append(time.perf_counter() - start)
    names = [name for _, name in STAGES] + ["pixels (the film)"]
    hit = float((frame.alpha > 0).mean())
    print(f"raycaster {raycaster.__version__}, {side}x{side}, {hit:.1%} of pixels hit, 1 thread, median of {repeats}\n")
    print("| the loop up to and including | ms | the stage, ms |")
    print("| --- | ---: | ---: |")
    for s in range(stages):
        print(f"| {names[s]} | {full[s]:.1f} | {full[s] - (full[s - 1] if s else 0.0):.1f} |")
    print(f"| `render(scene, out=frame)`, the whole call | {float(np.median(whole)) * 1e3:.1f} | |")


if __name__ == "__main__":
    main()
