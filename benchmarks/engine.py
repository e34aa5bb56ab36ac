"""The engine's targets (issue 12): the natural call, full frames, edits, and both backends.

    python benchmarks/engine.py            # about 2 minutes on 2 cores
    python benchmarks/engine.py --quick    # smoke test (tests/test_benchmarks.py runs it)

Prints Markdown tables (docs/performance.md pastes them):

1. **The natural call** on the 1024 x 1024 view of an 81,920-triangle icosphere
   (about half the pixels hit): ``raycaster.render(scene, threads=t)`` called
   again after a first render, nothing else (a fresh frame each call, the
   scene's cache doing what ``prepared=`` used to), against bare embreex
   ``run(output=1)`` on the renderer's own rays and bands at the same threads,
   and Mitsuba 3 ``scalar_rgb`` ``direct`` at 1 spp. Timings of the three are
   interleaved, so that a neighbour's load falls on all alike.
2. **Full frame**: the camera inside the same sphere, every pixel hit, the
   cull off, against bare embreex on the same rays.
3. **Edits**: a shininess, a light position and an added light, each followed
   by ``render(scene)``, against a render with nothing changed; a camera move
   against a render plus a quarter of a full prepare (tessellation, tables and
   BVH from nothing). Each edited frame is checked equal, pass by pass, to a
   fresh scene with the same values (the image must never be stale).
4. **Both backends**, the natural call on each.

Each figure is the median of repeats; compare the ratios, taken within one run.
"""

from __future__ import annotations

import argparse
import copy
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from throughput import bare_embree, camera_rays, icosphere, mesh_scene, mitsuba_peer  # noqa: E402

import raycaster  # noqa: E402
from raycaster import Light, RenderOptions  # noqa: E402
from raycaster.geometry import choose_backend, scene_cache  # noqa: E402


def timed(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def interleaved(fns: dict, repeats: int) -> dict:
    """Median seconds of each of ``fns``, run in turn ``repeats`` times."""
    runs = {k: [] for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            runs[k].append(timed(fn))
    return {k: float(np.median(v)) for k, v in runs.items()}


def bare_rays(mesh, w, h, eye=None):
    """The renderer's own band rays, and an embreex-backed prepared scene to trace them with."""
    scene = mesh_scene(mesh, w, h)
    if eye is not None:
        scene.camera.eye = np.asarray(eye, float)
        scene.camera.look_at = np.array([0.0, 0.0, -1.0])
    prep = raycaster.prepare(scene, w, h, options=RenderOptions(backend="embreex"))
    return prep, camera_rays(prep, w, h)


def natural_call(mesh, w, h, repeats, peers: bool) -> dict:
    scene = mesh_scene(mesh, w, h)
    raycaster.render(scene, w, h, 1, 2)  # compile / load the kernels, build the BVH
    prep, bands = bare_rays(mesh, w, h)
    out = {"backend": choose_backend(RenderOptions()), "hit": None}
    for threads in (1, 2):
        t = interleaved(
            {
                "bare": lambda t=threads: bare_embree(prep, bands, t),
                "ours": lambda t=threads: raycaster.render(scene, w, h, 1, t),
            },
            repeats,
        )
        out[f"bare{threads}"], out[f"ours{threads}"] = t["bare"], t["ours"]
    out["hit"] = float((raycaster.render(scene, w, h, 1, 2).alpha > 0).mean())
    out["mitsuba"] = mitsuba_peer(mesh, w, h, 3) if peers else {"skipped": "--quick"}
    return out


def full_frame(mesh, w, h, repeats) -> dict:
    # The camera is inside the sphere on purpose (every pixel hit): the warning
    # that says so is expected, once per render, and would bury the tables.
    warnings.filterwarnings("ignore", "the camera .* is inside object", raycaster.RaycasterWarning)
    eye = (0.0, 0.0, 0.0)
    scene = mesh_scene(mesh, w, h)
    scene.camera.eye = np.asarray(eye)
    scene.camera.look_at = np.array([0.0, 0.0, -1.0])
    scene.lights[0].position = np.array([0.2, 0.3, 0.1])
    no_cull = RenderOptions(cull=False)
    frame = raycaster.render(scene, w, h, 1, 2, options=no_cull)
    prep, bands = bare_rays(mesh, w, h, eye)
    out = {"hit": float((frame.alpha > 0).mean())}
    for threads in (1, 2):
        t = interleaved(
            {
                "bare": lambda t=threads: bare_embree(prep, bands, t),
                "ours": lambda t=threads: raycaster.render(scene, w, h, 1, t, options=no_cull),
            },
            repeats,
        )
        out[f"bare{threads}"], out[f"ours{threads}"] = t["bare"], t["ours"]
    return out


def _same(a, b) -> bool:
    return all(
        np.array_equal(getattr(a, n), getattr(b, n), equal_nan=False) for n in ("color", "alpha", "depth", "normal")
    )


def edits(mesh, w, h, repeats) -> dict:
    scene = mesh_scene(mesh, w, h)
    raycaster.render(scene, w, h, 1, 2)
    cache = scene_cache(scene)
    state = {"shininess": 30.0, "x": 3.0, "angle": 0.0}

    def shininess():
        state["shininess"] = 90.0 if state["shininess"] == 30.0 else 30.0
        scene.materials["m"].shininess = state["shininess"]
        return raycaster.render(scene, w, h, 1, 2)

    def light_position():
        state["x"] = -state["x"]
        scene.lights[0].position = np.array([state["x"], 4.0, 5.0])
        return raycaster.render(scene, w, h, 1, 2)

    def added_light():
        if len(scene.lights) > 1:
            scene.lights.pop()
        else:
            scene.lights.append(Light("point", position=(-4, -2, 6), diffuse=(0.3, 0.3, 0.6), name="fill"))
        return raycaster.render(scene, w, h, 1, 2)

    def camera_move():
        state["angle"] += 0.3
        a = state["angle"]
        scene.camera.eye = np.array([3.2 * np.sin(a), 0.4, 3.2 * np.cos(a)])
        return raycaster.render(scene, w, h, 1, 2)

    def unchanged():
        return raycaster.render(scene, w, h, 1, 2)

    def full_prepare():
        raycaster.prepare(mesh_scene(mesh, w, h), w, h)  # a scene of its own: nothing cached

    fns = {
        "unchanged": unchanged,
        "shininess": shininess,
        "light position": light_position,
        "added light": added_light,
        "camera move": camera_move,
        "full prepare": full_prepare,
    }
    builds = cache.counts["bvh"]
    t = interleaved(fns, repeats)
    t["bvh builds during the edits"] = cache.counts["bvh"] - builds
    # Never stale: each kind of edit, checked against a fresh scene (a deep copy
    # carries no cache, so it is prepared from nothing).
    fresh_ok = True
    for fn in (shininess, light_position, added_light, camera_move):
        frame = fn()
        fresh_ok &= _same(frame, raycaster.render(copy.deepcopy(scene), w, h, 1, 2))
    t["equal to a fresh scene"] = fresh_ok
    return t


def backends(mesh, w, h, repeats) -> dict:
    if choose_backend(RenderOptions()) != "embree":
        return {"skipped": "the embree backend cannot run here (numba off or absent, or no Embree library)"}
    scenes = {b: mesh_scene(mesh, w, h) for b in ("embree", "embreex")}
    options = {b: RenderOptions(backend=b) for b in scenes}
    frames = {b: raycaster.render(scenes[b], w, h, 1, 2, options=options[b]) for b in scenes}
    t = interleaved(
        {b: lambda b=b: raycaster.render(scenes[b], w, h, 1, 2, options=options[b]) for b in scenes}, repeats
    )
    t["identical"] = _same(frames["embree"], frames["embreex"])
    return t


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="small sizes, for a CI smoke test")
    args = parser.parse_args(argv)
    quick = args.quick
    began = time.perf_counter()
    side = 256 if quick else 1024
    repeats = 3 if quick else 9
    mesh = icosphere(4 if quick else 6)
    print(f"raycaster {raycaster.__version__}, backend {choose_backend(RenderOptions())}, {os.cpu_count()} CPUs, "
          f"{'--quick' if quick else 'full'} run, {side}x{side}, {len(mesh.faces):,} triangles\n")  # fmt: skip

    n = natural_call(mesh, side, side, repeats, peers=not quick)
    print(f"## The natural call: `render(scene, threads=t)` again, {n['hit']:.1%} of pixels hit\n")
    print("| what | threads | seconds | Mpix/s |")
    print("| --- | ---: | ---: | ---: |")
    for label, key in (("bare embreex `run(output=1)`", "bare"), ("`raycaster.render(scene)`", "ours")):
        for threads in (1, 2):
            s = n[f"{key}{threads}"]
            print(f"| {label} | {threads} | {s:.3f} | {side * side / s / 1e6:.2f} |")
    mi = n["mitsuba"]
    if "skipped" in mi:
        print(f"| Mitsuba 3 `scalar_rgb` `direct`, 1 spp | - | skipped: {mi['skipped']} | |")
    else:
        print(f"| Mitsuba 3 `scalar_rgb` `direct`, 1 spp | 2 | {mi[2]:.3f} | {side * side / mi[2] / 1e6:.2f} |")
    print("\n| ratio | value | target |")
    print("| --- | ---: | --- |")
    for threads in (1, 2):
        print(f"| render / bare embreex, {threads} thread{'s' * (threads > 1)} | "
              f"{n[f'bare{threads}'] / n[f'ours{threads}']:.2f} | >= 1.0 |")  # fmt: skip
    print(f"| render, 2 threads over 1 | {n['ours1'] / n['ours2']:.2f} | >= 1.7 |")
    print(f"| bare embreex, 2 threads over 1 | {n['bare1'] / n['bare2']:.2f} | (the ceiling) |")
    if "skipped" not in mi:
        print(f"| render faster than Mitsuba `direct`, 2 threads | {mi[2] / n['ours2']:.2f}x | >= 2 |")

    f = full_frame(mesh, side, side, repeats)
    print(f"\n## Full frame: the camera inside the sphere, {f['hit']:.1%} of pixels hit, cull off\n")
    print("| what | threads | seconds | ratio to bare | target |")
    print("| --- | ---: | ---: | ---: | --- |")
    for threads in (1, 2):
        print(f"| bare embreex | {threads} | {f[f'bare{threads}']:.3f} | 1 | |")
        print(f"| `raycaster.render(scene)` | {threads} | {f[f'ours{threads}']:.3f} | "
              f"{f[f'bare{threads}'] / f[f'ours{threads}']:.2f} | {'>= 0.9' if threads == 2 else ''} |")  # fmt: skip

    e = edits(mesh, side, side, repeats)
    base = e["unchanged"]
    print("\n## Edits, each followed by `render(scene)`, 2 threads\n")
    print("| edit | seconds | / nothing changed | target |")
    print("| --- | ---: | ---: | --- |")
    print(f"| nothing changed | {base:.3f} | 1.00 | |")
    for k in ("shininess", "light position", "added light"):
        print(f"| {k} | {e[k]:.3f} | {e[k] / base:.2f} | <= 1.5 |")
    bound = base + e["full prepare"] / 4
    print(f"| camera move | {e['camera move']:.3f} | {e['camera move'] / base:.2f} | "
          f"<= render + prepare / 4 = {bound:.3f} s |")  # fmt: skip
    print(f"| (a full prepare, for the bound) | {e['full prepare']:.3f} | | |")
    print(
        f"\nBVH builds during all the edits: {e['bvh builds during the edits']}. "
        f"Every edited frame equal to a fresh scene's: {e['equal to a fresh scene']}."
    )

    b = backends(mesh, side, side, repeats)
    print("\n## Both backends, the natural call, 2 threads\n")
    if "skipped" in b:
        print(f"Skipped: {b['skipped']}.")
        print(f"\n(benchmark wall time {time.perf_counter() - began:.0f} s)")
        return
    print("| backend | seconds |")
    print("| --- | ---: |")
    for k in ("embree", "embreex"):
        print(f"| {k} | {b[k]:.3f} |")
    print(f"\nThe two frames identical, pass by pass: {b['identical']}.")
    print(f"\n(benchmark wall time {time.perf_counter() - began:.0f} s)")


if __name__ == "__main__":
    main()
