"""The compiled mesh-loading stages, one thread against two, on the same arrays.

    python benchmarks/mesh_stages.py            # icosphere 9: 2,621,442 vertices, 5,242,880 triangles; 1 min
    python benchmarks/mesh_stages.py --quick    # icosphere 5, 1 repeat: a smoke test

What ``raycaster render`` spends on a large mesh file without normals before the
BVH (``docs/performance.md``, "Big meshes"), stage by stage:

- the vertex grouping of the checks: ``kernels_numba.position_ids`` (one thread)
  against ``triangles._positions`` (its hash table's two halves filled on two
  threads);
- the half-edge sort, ``kernels_numba.edge_order`` (one thread; it runs beside
  the checks, on the worker thread);
- the crease-preserving smooth normals: ``kernels_numba.crease_fans`` (one
  thread) against ``triangles._crease_fans`` (its stages shared out between
  two threads); and each of its stages alone, on one thread.

Each pair is timed interleaved, ``--repeats`` times, after one untimed call
(numba's first call loads the cache), and the outputs are compared: the two
ways must give the same bits. The split is forced whatever the mesh's size and
the cores (``triangles.SPLIT_FROM``, ``triangles._threads``), so that the
table shows what the split is worth on this machine. The faces are int32, as
the command holds a plain PLY's. Prints Markdown tables.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def timed(fn, *args):
    start = time.perf_counter()
    out = fn(*args)
    return time.perf_counter() - start, out


def same(a, b) -> bool:
    if isinstance(a, tuple):
        return all(same(x, y) for x, y in zip(a, b, strict=True))
    return bool(np.array_equal(a, b))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="icosphere 5, 1 repeat")
    parser.add_argument("--level", type=int, default=None, help="icosphere subdivision level (default 9; 5 quick)")
    parser.add_argument("--repeats", type=int, default=None, help="timed calls of each (default 5; 1 quick)")
    args = parser.parse_args()
    level = args.level if args.level is not None else (5 if args.quick else 9)
    repeats = args.repeats if args.repeats is not None else (1 if args.quick else 5)

    import trimesh

    from raycaster import kernels, triangles

    kern = kernels.get()
    if kern is None:
        print("numba is not installed (or RAYCASTER_NUMBA=0): the compiled stages do not run; nothing to time")
        return 0
    mesh = trimesh.creation.icosphere(subdivisions=level)
    v = np.ascontiguousarray(mesh.vertices, np.float64)
    # Int32, as the command reads a plain PLY's 32-bit indices (meshcheck._face_indices, triangles.index_array).
    f = triangles.index_array(np.asarray(mesh.faces, np.int32), v.shape[0])
    count, corners = f.shape[0], 3 * f.shape[0]
    cos = math.cos(math.radians(triangles.CREASE_ANGLE_DEG))
    triangles.SPLIT_FROM, triangles._threads = 0, 2  # the split forced, for the comparison

    ids, groups = kern.position_ids(v)
    order = kern.edge_order(f, ids, groups)
    pairs = {
        "vertex grouping (`position_ids` / `_positions`)": (
            lambda: kern.position_ids(v)[0],
            lambda: triangles._positions(v),
        ),
        "smooth normals (`crease_fans` / `_crease_fans`)": (
            lambda: kern.crease_fans(v, f, ids, order, cos),
            lambda: triangles._crease_fans(kern, v, f, ids, order, cos),
        ),
    }
    face_n = np.empty((count, 3))
    soft = np.empty(corners, np.uint8)
    angle = np.empty(corners)
    joined: list = []

    def join():
        joined[:] = kern.join_fans(order, soft)

    singles = {
        "the half-edge sort (`edge_order`)": lambda: kern.edge_order(f, ids, groups),
        "face normals (`face_normals`)": lambda: kern.face_normals(v, f, face_n, 0, count),
        "soft-edge marks (`soft_edges`)": lambda: kern.soft_edges(f, ids, order, face_n, cos, soft, 0, corners),
        "fan joins, the union-find (`join_fans`)": join,
        "corner angles (`corner_angles`)": lambda: kern.corner_angles(v, f, angle, 0, corners),
        "weighted sums (`fan_normals`)": lambda: kern.fan_normals(v, f, face_n, joined[0], joined[1], angle),
    }

    print(
        f"icosphere {level}: {v.shape[0]:,} vertices, {count:,} triangles; "
        f"{repeats} timed call(s) of each, interleaved, after one untimed"
    )
    print()
    print("## One thread against two, the same arrays")
    print()
    print("| stage | one thread s | two threads s | one / two | same bits |")
    print("| --- | ---: | ---: | ---: | --- |")
    for name, (one, two) in pairs.items():
        a, b = one(), two()  # untimed: numba's first calls
        equal = same(a, b)
        t1, t2 = [], []
        for _ in range(repeats):
            t1.append(timed(one)[0])
            t2.append(timed(two)[0])
        m1, m2 = statistics.median(t1), statistics.median(t2)
        ratio = f"{m1 / m2:.2f}x" if m2 > 0 else "-"
        print(f"| {name} | {m1:.4f} | {m2:.4f} | {ratio} | {equal} |")
    print()
    print("## The stages alone, one thread (in the order the smooth normals run them)")
    print()
    print("| stage | s |")
    print("| --- | ---: |")
    for fn in singles.values():
        fn()  # untimed, and each stage's output is the next one's input
    for name, fn in singles.items():
        print(f"| {name} | {statistics.median(timed(fn)[0] for _ in range(repeats)):.4f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
