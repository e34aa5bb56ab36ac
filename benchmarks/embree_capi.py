"""raycaster.accel.capi against embreex: BVH build, trace, instances, build quality.

    python benchmarks/embree_capi.py            # about a minute on 2 shared cores
    python benchmarks/embree_capi.py --quick    # 256 x 256 rays, icosphere 5 only

Rays: a 1024 x 1024 pinhole view (eye (0, 0, 3.2), 45 degrees) of a unit
trimesh icosphere, about half of them hitting, float32, built once and traced by
both. Meshes: subdivision 5 (20,480 triangles) and 8 (1,310,720).

1. Build (scene made, geometry set, committed): ``TriangleBVH`` from float32
   vertices that must be copied to be padded, from vertices already padded
   (``padded_vertices``, no copy), against embreex ``EmbreeScene`` +
   ``TriangleMesh`` + its commit (on the first ``run``). Embree's default device
   (every hardware thread) for both.
2. Trace on one thread: ``intersect_batch`` into preallocated outputs against
   embreex ``run(o, d, output=1)`` (which allocates its outputs), on the same
   rays; ``intersect_batch`` through an ``InstanceScene`` (identity, and the
   rotation + scale + translation the tests use, with the rays moved to match)
   against the direct BVH; two threads over halves.
   Then packets of 8 neighbouring rays (``intersect_packets``: ``rtcIntersect8``
   as the direct loop calls it) through the identity instance, with Embree's default arguments
   (incoherent) and with ``RTC_RAY_QUERY_FLAG_COHERENT``, from outside the
   sphere and from its centre; with the share of hits within the direct loop's
   ``EDGE_BARYCENTRIC`` of an edge (the lanes it traces again alone).
3. Each build quality: build, then one trace.
4. ``update_transforms`` + ``commit`` of the top level.

Timings are the best of a few repeats (the machine's 2 cores are shared, and a
median there measures the neighbours), the build qualities interleaved round
by round; compare ratios within one run. Nothing is asserted; the hit counts
and an ids-identical-to-embreex flag are printed as a sanity check.
"""

from __future__ import annotations

import argparse
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from raycaster.accel import capi as ec  # noqa: E402
from raycaster.kernels_numba import EDGE_BARYCENTRIC as EDGE  # noqa: E402

EYE, FOV_DEG = np.array([0.0, 0.0, 3.2]), 45.0


def best_time(fn, repeats: int) -> float:
    """Fastest of ``repeats`` calls: on cores shared with other work, the least disturbed one."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return float(np.min(times))


def pinhole_rays(side: int) -> tuple[np.ndarray, np.ndarray]:
    """(side^2, 3) float32 origins and unit directions through pixel centres, row-major, looking down -z."""
    half = np.tan(np.radians(FOV_DEG) / 2)
    coords = (np.arange(side) + 0.5) / side * 2 - 1
    x, y = np.meshgrid(coords * half, -coords * half)
    d = np.stack([x.ravel(), y.ravel(), -np.ones(side * side)], axis=1)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return np.broadcast_to(EYE, d.shape).astype(np.float32), d.astype(np.float32)


def icosphere(level: int):
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=level)
    return np.asarray(m.vertices, np.float32), np.asarray(m.faces, np.int32)


def rot_scale_translate() -> np.ndarray:
    """The tests' world-from-object map: 0.9 rad about (1, -2, 0.7) (Rodrigues), scale (0.5, 1.5, 2.5), then a shift."""
    k = np.array([1.0, -2.0, 0.7]) / np.linalg.norm([1.0, -2.0, 0.7])
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    m = np.eye(4)
    m[:3, :3] = (np.eye(3) + np.sin(0.9) * kx + (1 - np.cos(0.9)) * kx @ kx) @ np.diag([0.5, 1.5, 2.5])
    m[:3, 3] = [0.3, -1.2, 2.0]
    return m


def embreex_build(vertices, faces):
    from embreex import rtcore_scene
    from embreex.mesh_construction import TriangleMesh

    scene = rtcore_scene.EmbreeScene(robust=True)
    mesh = TriangleMesh(scene, vertices, faces)
    scene.run(np.zeros((1, 3), np.float32), np.array([[0, 0, 1]], np.float32), output=1)  # commits
    return scene, mesh


def outputs(n: int) -> tuple:
    """``ec.intersect_batch``'s output arrays for ``n`` rays, in its argument order."""
    return tuple(ec.hit_arrays(n).values())


def trace(handle, origins, directions, out):
    ec.intersect_batch(handle, origins, directions, *out)


def packet_table(handle, views: dict, repeats: int) -> None:
    """``intersect_packets`` without arguments (Embree's default: incoherent) and with the coherent flag.

    Also the share of hits within the direct loop's ``EDGE_BARYCENTRIC`` of an
    edge of their triangle, the lanes it traces again alone (the same float32 test).
    """
    print(
        "\n| packets of 8 (rtcIntersect8), 1 thread | incoherent (no arguments) ms | coherent flag ms | ratio "
        "| primIDs identical | hits near an edge (traced again) |"
    )
    print("| --- | ---: | ---: | ---: | --- | ---: |")
    for label, (o, d) in views.items():
        incoherent, coherent = outputs(len(o)), outputs(len(o))
        t_inc = best_time(lambda o=o, d=d, out=incoherent: ec.intersect_packets(handle, o, d, False, *out), repeats)
        t_coh = best_time(lambda o=o, d=d, out=coherent: ec.intersect_packets(handle, o, d, True, *out), repeats)
        geom, _, prim, u, v, _, _ = coherent
        hit = geom >= 0
        edge = hit & (np.minimum(np.minimum(u, v), np.float32(1.0) - u - v) < EDGE)
        hits = max(int(hit.sum()), 1)
        print(
            f"| {label} | {1e3 * t_inc:.1f} | {1e3 * t_coh:.1f} | {t_inc / t_coh:.2f} "
            f"| {bool(np.array_equal(incoherent[2], prim))} | {edge.sum() / hits:.3%} of {hits:,} |"
        )


def row(label: str, seconds: float, n: int, reference: float) -> str:
    return f"| {label} | {1e3 * seconds:.1f} | {n / seconds / 1e6:.2f} | {seconds / reference:.2f} |"


def level_tables(device, level: int, origins, directions, repeats: int) -> None:
    n = len(origins)
    out = outputs(n)
    vertices, faces = icosphere(level)
    padded = ec.padded_vertices(vertices)
    build_repeats = 4 if level >= 8 else repeats
    print(f"\n## icosphere {level}: {len(faces):,} triangles, {n:,} rays\n")

    t_copy = best_time(lambda: ec.TriangleBVH(device, vertices, faces), build_repeats)
    t_shared = best_time(lambda: ec.TriangleBVH(device, padded, faces), build_repeats)
    t_embreex = best_time(lambda: embreex_build(vertices, faces), build_repeats)
    print("| build, MEDIUM (s) | TriangleBVH, copy to pad | TriangleBVH, padded input | embreex | embreex / padded |")
    print("| --- | --- | --- | --- | --- |")
    print(f"| | {t_copy:.3f} | {t_shared:.3f} | {t_embreex:.3f} | {t_embreex / t_shared:.2f} |")

    bvh = ec.TriangleBVH(device, padded, faces)
    scene, _mesh = embreex_build(vertices, faces)
    t_ex = best_time(lambda: scene.run(origins, directions, output=1), repeats)
    ref = scene.run(origins, directions, output=1)
    t_capi = best_time(lambda: trace(bvh.handle, origins, directions, out), repeats)
    hits = int((out[0] >= 0).sum())
    same = bool(np.array_equal(ref["primID"], out[2]) and np.array_equal(ref["geomID"], out[0]))

    top = ec.InstanceScene(device)
    top.set_instances([(bvh, np.eye(4))])
    t_inst = best_time(lambda: trace(top.handle, origins, directions, out), repeats)
    hits_inst = int((out[0] >= 0).sum())

    # The tests' rotation + scale + translation, and the rays moved by the same map.
    xfm = rot_scale_translate()
    moved = ec.TriangleBVH(device, vertices.astype(np.float64) @ xfm[:3, :3].T + xfm[:3, 3], faces)
    o_w = (origins.astype(np.float64) @ xfm[:3, :3].T + xfm[:3, 3]).astype(np.float32)
    d_w = (directions.astype(np.float64) @ xfm[:3, :3].T).astype(np.float32)
    top_x = ec.InstanceScene(device)
    top_x.set_instances([(bvh, xfm)])
    t_inst_x = best_time(lambda: trace(top_x.handle, o_w, d_w, out), repeats)
    t_direct_x = best_time(lambda: trace(moved.handle, o_w, d_w, out), repeats)

    # The instance the renderer traces through, from outside (about half the rays hit)
    # and from the sphere's centre (every ray hits: the full frame).
    packet_table(
        top.handle, {"outside": (origins, directions), "inside": (np.zeros_like(origins), directions)}, repeats
    )

    half = n // 2
    halves = [(slice(0, half), outputs(half)), (slice(half, None), outputs(n - half))]

    def two_threads():
        with ThreadPoolExecutor(2) as pool:
            list(pool.map(lambda p: trace(bvh.handle, origins[p[0]], directions[p[0]], p[1]), halves))

    t_two = best_time(two_threads, repeats)

    print(f"\n| trace ({hits:,} hits; ids identical to embreex: {same}) | ms | Mrays/s | / embreex |")
    print("| --- | --- | --- | --- |")
    print(row("embreex run(output=1), 1 thread", t_ex, n, t_ex))
    print(row("intersect_batch, 1 thread", t_capi, n, t_ex))
    print(row(f"intersect_batch, identity instance ({hits_inst:,} hits), 1 thread", t_inst, n, t_ex))
    print(row("intersect_batch, rot+scale+shift: world-space BVH, 1 thread", t_direct_x, n, t_ex))
    print(row("intersect_batch, rot+scale+shift: instance, 1 thread", t_inst_x, n, t_ex))
    print(row("intersect_batch, 2 threads over halves", t_two, n, t_ex))

    print("\n| quality | build (s) | trace, 1 thread (ms) | build + trace (s) |")
    print("| --- | --- | --- | --- |")
    names = ("LOW", "MEDIUM", "HIGH")
    builds = {name: [] for name in names}
    traces = {name: [] for name in names}
    for _ in range(build_repeats):  # round by round, so that a busy spell slows every quality alike
        for name in names:
            start = time.perf_counter()
            q_bvh = ec.TriangleBVH(device, padded, faces, quality=getattr(ec, f"BUILD_QUALITY_{name}"))
            builds[name].append(time.perf_counter() - start)
            start = time.perf_counter()
            trace(q_bvh.handle, origins, directions, out)
            traces[name].append(time.perf_counter() - start)
    for name in names:
        t_build, t_trace = min(builds[name]), min(traces[name])
        print(f"| {name} | {t_build:.3f} | {1e3 * t_trace:.1f} | {t_build + t_trace:.3f} |")

    xfms, state = [xfm, np.eye(4)], [0]

    def update_and_commit():
        state[0] ^= 1
        top_x.update_transforms([xfms[state[0]]])
        top_x.commit()

    handle_before = bvh.handle
    t_commit = best_time(update_and_commit, 50)
    print(
        f"\nupdate_transforms + commit (1 instance): {1e3 * t_commit:.3f} ms;"
        f" BVH handle unchanged: {bvh.handle == handle_before}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    if not ec.available():
        sys.exit(f"Embree 4 C API unavailable: {ec.unavailable_reason()}")
    side, levels, repeats = (256, [5], 3) if args.quick else (1024, [5, 8], 5)
    origins, directions = pinhole_rays(side)
    device = ec.Device()
    print(f"embree_capi benchmark: {side}x{side} rays, library {ec.library_path().name}")
    warm = ec.TriangleBVH(device, *icosphere(1))  # compile, or load from numba's cache, before timing
    trace(warm.handle, origins[:16], directions[:16], outputs(16))
    for level in levels:
        level_tables(device, level, origins, directions, repeats)


if __name__ == "__main__":
    main()
