"""raycaster.accel.capi against independent answers.

Where each expected value comes from:
- embreex's own ``EmbreeScene(robust=True)`` + ``TriangleMesh`` + ``run(output=1)``,
  the same library through its own Cython loop and its own (copying) buffers;
- world-space triangles worked out here in float64 (``A p + t``) for instances;
- float64 ray/triangle intersection written in this file (Moller-Trumbore) to check
  that an answer that differs between two builds is still a hit;
- analytic geometry (a plane at a known height, a known translation).
"""

from __future__ import annotations

import gc
import os
import subprocess
import sys
import textwrap
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip("numba", reason="raycaster.accel.capi's kernels need numba")
from raycaster.accel import capi as ec

if not ec.available():
    pytest.skip(f"Embree 4 C API unavailable: {ec.unavailable_reason()}", allow_module_level=True)

trimesh = pytest.importorskip("trimesh")
embreex_scene = pytest.importorskip("embreex.rtcore_scene")
embreex_mesh = pytest.importorskip("embreex.mesh_construction")

ROOT = Path(__file__).resolve().parent.parent


# --------------------------------------------------------------------------- helpers


def icosphere(subdivisions: int) -> tuple[np.ndarray, np.ndarray]:
    m = trimesh.creation.icosphere(subdivisions=subdivisions)
    return np.asarray(m.vertices, np.float32), np.asarray(m.faces, np.int32)


def random_soup(rng: np.random.Generator, n: int = 2000) -> tuple[np.ndarray, np.ndarray]:
    """``n`` independent triangles in the unit box (overlapping, some slivers)."""
    centres = rng.uniform(-1, 1, size=(n, 1, 3))
    vertices = (centres + rng.normal(scale=0.15, size=(n, 3, 3))).reshape(-1, 3).astype(np.float32)
    return vertices, np.arange(3 * n, dtype=np.int32).reshape(n, 3)


def rays_at(rng: np.random.Generator, n: int, centre, radius: float, spread: float):
    """Rays from a shell of ``radius`` around ``centre`` aimed at points within ``spread`` of it (hits and misses).

    Directions are not normalised, so ``tfar`` is in units of the direction given.
    """
    centre = np.asarray(centre, np.float64)
    start = rng.normal(size=(n, 3))
    start *= radius / np.linalg.norm(start, axis=1, keepdims=True)
    target = rng.normal(scale=spread, size=(n, 3))
    return (centre + start).astype(np.float32), (target - start).astype(np.float32)


def embreex_run(vertices, faces, origins, directions) -> dict:
    scene = embreex_scene.EmbreeScene(robust=True)
    mesh = embreex_mesh.TriangleMesh(scene, vertices, faces)  # noqa: F841  (kept alive while the scene runs)
    return scene.run(origins, directions, output=1)


def capi_run(handle, origins, directions) -> dict:
    return ec.intersect(handle, origins, directions)


def rotation(axis, angle_rad: float) -> np.ndarray:
    """Rodrigues' formula."""
    k = np.asarray(axis, np.float64)
    k = k / np.linalg.norm(k)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle_rad) * kx + (1 - np.cos(angle_rad)) * kx @ kx


#: A rotation about a skew axis times a non-uniform scale, plus a translation.
A_ROT_SCALE = rotation([1.0, -2.0, 0.7], 0.9) @ np.diag([0.5, 1.5, 2.5])
T_OFFSET = np.array([0.3, -1.2, 2.0])


def world_from_object(a=A_ROT_SCALE, t=T_OFFSET) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = a, t
    return m


def ray_triangle_t(o, d, p0, p1, p2):
    """Moller-Trumbore in float64: (t, b1, b2) of the ray's plane crossing, barycentrics of p1, p2."""
    o, d, p0, p1, p2 = (np.asarray(x, np.float64) for x in (o, d, p0, p1, p2))
    e1, e2 = p1 - p0, p2 - p0
    h = np.cross(d, e2)
    det = np.sum(e1 * h, axis=-1)
    s = o - p0
    b1 = np.sum(s * h, axis=-1) / det
    q = np.cross(s, e1)
    b2 = np.sum(d * q, axis=-1) / det
    t = np.sum(e2 * q, axis=-1) / det
    return t, b1, b2


#: Embree's robust triangle test is float32 arithmetic whose rounding depends on the
#: kernel its CPU dispatch picks: an analytic t = 1.5 came back as 1.4999999 (one
#: float32 ulp) on an AVX2 machine of this project's kind, and exactly on another.
#: So analytic t, u and v are met to a few ulps here, not to the bit.
ULPS = 4


def assert_f32(actual, expected, ulps: int = ULPS) -> None:
    """``actual`` (float32) within ``ulps`` float32 spacings of the analytic ``expected`` (non-zero)."""
    got = np.asarray(actual, np.float64)
    want = np.asarray(expected, np.float64)
    tol = ulps * np.spacing(np.abs(want).astype(np.float32)).astype(np.float64)
    assert got.shape == want.shape and (np.abs(got - want) <= tol).all(), (got, want)


@pytest.fixture(scope="module")
def device():
    with ec.Device() as d:
        yield d


# --------------------------------------------------------------------------- library and layout


def test_library_found_beside_embreex():
    path = ec.library_path()
    assert path is not None and "embree4" in path.name
    assert ec.unavailable_reason() is None


def test_rayhit_buffers_are_aligned():
    import numba

    @numba.njit
    def addresses(k):
        out = np.empty(k, np.int64)
        for i in range(k):
            out[i] = ec.aligned_rayhit().ctypes.data
        return out

    assert all(ec.aligned_rayhit().ctypes.data % 16 == 0 for _ in range(64))
    assert (addresses(64) % 16 == 0).all()
    assert ec.aligned_rayhit().shape == (ec.RAYHIT_WORDS,) and ec.aligned_rayhit().dtype == np.float32


def _single_ray_kernel():
    import numba

    @numba.njit
    def one(scene, buf, o, d):
        ec.intersect1(scene, buf, o[0], o[1], o[2], d[0], d[1], d[2], np.float32(0.0), np.float32(np.inf))
        return ec.hit_geom_id(buf), ec.hit_inst_id(buf), ec.hit_prim_id(buf)

    return one


def test_intersect1_words_and_accessors(device):
    # Unit right triangle at z = 0 (object space); placed as instance 1 at z = 1.
    vertices = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)
    bvh = ec.TriangleBVH(device, vertices, [[0, 1, 2]])
    top = ec.InstanceScene(device)
    lift = np.eye(4)
    lift[2, 3] = 1.0
    top.set_instances([(bvh, np.eye(4)), (bvh, lift)])
    one = _single_ray_kernel()
    buf = ec.aligned_rayhit()
    buf[21:] = 12345.0  # beyond RTCRayHit as this build lays it out: must stay untouched
    o, d = np.array([0.25, 0.5, 3.0], np.float32), np.array([0, 0, -2.0], np.float32)

    geom, inst, prim = one(bvh.handle, buf, o, d)
    words = buf.view(np.int32)
    assert (geom, inst, prim) == (0, -1, 0)
    assert_f32(buf[ec.TFAR], 1.5)  # z: 3 - 2 t = 0
    assert_f32([buf[ec.U], buf[ec.V]], [0.25, 0.5])  # p = (1-u-v) p0 + u p1 + v p2
    np.testing.assert_array_equal(buf[ec.NG_X : ec.NG_Z + 1], [0, 0, 1])  # (p1 - p0) x (p2 - p0)
    assert words[ec.MASK] == -1 and words[ec.INST_PRIM_ID] == -1
    assert (buf[21:] == 12345.0).all()

    geom, inst, prim = one(top.handle, buf, o, d)
    assert (geom, inst, prim) == (0, 1, 0)  # the nearer copy, at z = 1
    assert_f32(buf[ec.TFAR], 1.0)
    assert words[ec.INST_PRIM_ID] == 0
    assert (buf[21:] == 12345.0).all()

    geom, inst, prim = one(top.handle, buf, o, -d)  # away from both
    assert (geom, inst, prim) == (-1, -1, -1)
    assert buf[ec.TFAR] == np.inf
    assert (buf[21:] == 12345.0).all()


def test_misaligned_buffer_refused(device):
    bvh = ec.TriangleBVH(device, [[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    raw = ec.aligned_rayhit()
    # A buffer one word off the 16-byte boundary (from a larger aligned array).
    big = np.zeros(40, np.float32)
    first = ((16 - big.ctypes.data % 16) % 16) // 4
    skewed = big[first + 1 : first + 1 + 32]
    assert skewed.ctypes.data % 16 == 4
    one = _single_ray_kernel()
    with pytest.raises(ValueError, match="16-byte aligned"):
        one(bvh.handle, skewed, np.zeros(3, np.float32), np.ones(3, np.float32))
    assert raw.ctypes.data % 16 == 0


# --------------------------------------------------------------------------- against embreex


@pytest.mark.parametrize("mesh", ["icosphere4", "icosphere5", "soup"])
def test_identical_to_embreex(device, rng, mesh):
    if mesh == "soup":
        vertices, faces = random_soup(rng)
    else:
        vertices, faces = icosphere(int(mesh[-1]))
    origins, directions = rays_at(rng, 40_000, [0, 0, 0], 3.0, 1.0)
    want = embreex_run(vertices, faces, origins, directions)
    bvh = ec.TriangleBVH(device, vertices, faces)
    got = capi_run(bvh.handle, origins, directions)

    hit = want["geomID"] >= 0
    assert 0.2 < hit.mean() < 0.9, "the rays should mix hits and misses"
    np.testing.assert_array_equal(got["geomID"], want["geomID"])
    np.testing.assert_array_equal(got["primID"], want["primID"])
    # The same library, the same float32 triangles, the same rays and build options:
    # the same BVH and the same arithmetic, so equal to the bit, not to rounding.
    for key in ("u", "v", "tfar"):
        np.testing.assert_array_equal(got[key][hit], want[key][hit], err_msg=key)
    np.testing.assert_array_equal(got["Ng"][hit], want["Ng"][hit])
    # Misses: embreex leaves tfar at its 1e37 and u, v, Ng unwritten; ours are inf and 0.
    assert (got["tfar"][~hit] == np.inf).all() and (got["instID"] == -1).all()
    assert (got["u"][~hit] == 0).all() and (got["Ng"][~hit] == 0).all()


# --------------------------------------------------------------------------- instances


@pytest.fixture(scope="module")
def instanced_and_world(device):
    """Icosphere 4 instanced by world_from_object(), and the same triangles placed in world space.

    The world-space vertices are worked out in float64 and rounded once to float32.
    """
    vertices, faces = icosphere(4)
    world = vertices.astype(np.float64) @ A_ROT_SCALE.T + T_OFFSET
    bvh = ec.TriangleBVH(device, vertices, faces)
    direct = ec.TriangleBVH(device, world, faces)
    top = ec.InstanceScene(device)
    top.set_instances([(bvh, world_from_object())])
    return SimpleNamespace(vertices=vertices, faces=faces, world=world, bvh=bvh, direct=direct, top=top)


def test_instance_matches_world_space_triangles(instanced_and_world, rng):
    faces, world, direct, top = (getattr(instanced_and_world, k) for k in ("faces", "world", "direct", "top"))
    origins, directions = rays_at(rng, 100_000, T_OFFSET, 8.0, 1.5)
    got = capi_run(top.handle, origins, directions)
    want = capi_run(direct.handle, origins, directions)

    hit = want["geomID"] >= 0
    assert 0.2 < hit.mean() < 0.9
    np.testing.assert_array_equal(got["geomID"] >= 0, hit)
    assert (got["instID"][hit] == 0).all() and (got["geomID"][hit] == 0).all()
    assert (got["instID"][~hit] == -1).all()

    # Rays through an edge shared by two triangles may be given either one: the
    # instance transforms the ray into object space in float32. Only a handful
    # of random rays pass that close to an edge.
    differ = hit & (got["primID"] != want["primID"])
    assert differ.sum() <= 20, f"{differ.sum()} of {hit.sum()} hits name another triangle"
    for out in (got, want):
        assert_valid_hits(origins, directions, world, faces, out, differ)

    # tfar is the world ray's parameter. Where t is tiny or the ray grazes, a
    # relative comparison of t measures nothing; compare the hit points' distance
    # along the normal instead, to float32 rounding of the coordinates.
    same = hit & ~differ
    t_inst, t_world = got["tfar"][same].astype(np.float64), want["tfar"][same].astype(np.float64)
    d, o = directions[same].astype(np.float64), origins[same].astype(np.float64)
    n_world = want["Ng"][same].astype(np.float64)
    n_world /= np.linalg.norm(n_world, axis=1, keepdims=True)
    cos = np.abs(np.sum(n_world * d, axis=1)) / np.linalg.norm(d, axis=1)
    reach = np.linalg.norm(o, axis=1) + np.linalg.norm(o + t_world[:, None] * d, axis=1)
    along_normal = np.abs(t_inst - t_world) * np.linalg.norm(d, axis=1) * cos
    assert (along_normal <= 2e-6 * reach).all()
    ordinary = (cos > 0.1) & (t_world * np.linalg.norm(d, axis=1) > 0.5)
    relative = np.abs(t_inst - t_world)[ordinary] / t_world[ordinary]
    assert relative.max() <= 1e-5, relative.max()


def line_triangle_distance(o, d, triangles) -> np.ndarray:
    """(n,) float64 distance between the lines ``o + s d`` and the triangles (n, 3, 3): 0 where they cross.

    Well conditioned even for grazing lines, unlike the plane crossing: either
    the line passes through the triangle, or its nearest point is on an edge.
    """
    u = d / np.linalg.norm(d, axis=1, keepdims=True)

    def away_from_line(x):  # the part of x - o perpendicular to the line
        x = x - o
        return x - np.sum(x * u, axis=1, keepdims=True) * u

    _, b1, b2 = ray_triangle_t(o, d, triangles[:, 0], triangles[:, 1], triangles[:, 2])
    inside = (b1 >= 0) & (b2 >= 0) & (b1 + b2 <= 1)
    edges = []
    for i, j in ((0, 1), (1, 2), (2, 0)):
        a, e = away_from_line(triangles[:, i]), away_from_line(triangles[:, j]) - away_from_line(triangles[:, i])
        r = np.clip(-np.sum(a * e, axis=1) / np.maximum(np.sum(e * e, axis=1), 1e-300), 0.0, 1.0)
        edges.append(np.linalg.norm(a + r[:, None] * e, axis=1))
    return np.where(inside, 0.0, np.min(edges, axis=0))


def assert_valid_hits(origins, directions, world, faces, out, which) -> float:
    """The rays in ``which`` meet the triangle ``out`` names, and ``o + tfar d`` lies in its plane (float64).

    Both to 2e-6 of the ray's reach (``|o| + |p|``): float32 rounding of the
    vertices, and of an instance's ray moved to object space by a float32
    inverse, put hits up to about 2e-7 of the reach off (over 8 seeds). Returns
    the largest miss found, relative to the reach.
    """
    i = np.flatnonzero(which)
    o, d = origins[i].astype(np.float64), directions[i].astype(np.float64)
    points = o + out["tfar"][i, None].astype(np.float64) * d
    triangles = world[faces[out["primID"][i]]]
    n = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    off_plane = np.abs(np.sum(n * (points - triangles[:, 0]), axis=1)) / np.linalg.norm(n, axis=1)
    off_triangle = line_triangle_distance(o, d, triangles)
    reach = np.linalg.norm(o, axis=1) + np.linalg.norm(points, axis=1)
    bad = (off_plane > 2e-6 * reach) | (off_triangle > 2e-6 * reach)
    assert not bad.any(), f"rays {i[bad]}: not a hit of the triangle named at the t given"
    return float((np.maximum(off_plane, off_triangle) / reach).max(initial=0.0))


def test_instance_rays_through_shared_edges(instanced_and_world, rng):
    """Rays aimed at the midpoint of every shared edge, where float32 decides which neighbour is hit."""
    faces, world, direct, top = (getattr(instanced_and_world, k) for k in ("faces", "world", "direct", "top"))
    vertices = instanced_and_world.vertices
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    pairs, edges = mesh.face_adjacency, mesh.face_adjacency_edges
    targets = 0.5 * (world[edges[:, 0]] + world[edges[:, 1]])
    origins = (T_OFFSET + 8.0 * rng.normal(size=targets.shape)).astype(np.float32)
    directions = (targets - origins).astype(np.float32)
    got = capi_run(top.handle, origins, directions)
    want = capi_run(direct.handle, origins, directions)
    hit_got, hit_want = got["geomID"] >= 0, want["geomID"] >= 0

    # A ray grazing a silhouette edge (its two faces turned opposite ways to the
    # ray) may touch the mesh in one build and miss it in the other; nowhere else.
    n = np.cross(world[faces[:, 1]] - world[faces[:, 0]], world[faces[:, 2]] - world[faces[:, 0]])
    facing = np.sign(np.sum(n[pairs] * directions[:, None, :], axis=2))
    silhouette = facing[:, 0] != facing[:, 1]
    mismatch = hit_got != hit_want
    assert not (mismatch & ~silhouette).any()
    assert mismatch.sum() <= 0.75 * silhouette.sum()
    assert_valid_hits(origins, directions, world, faces, got, mismatch & hit_got)  # a real touch, not a leak
    assert_valid_hits(origins, directions, world, faces, want, mismatch & hit_want)

    both = hit_got & hit_want
    differ = both & (got["primID"] != want["primID"])
    at_edge = both & (np.abs(want["tfar"] - 1.0) < 1e-4)  # the first thing hit is the aimed-at edge
    assert differ.sum() <= 0.75 * at_edge.sum(), f"{differ.sum()} of {at_edge.sum()} edge hits differ"
    assert (differ & ~at_edge).sum() <= 5  # elsewhere only by a ray passing another edge on the way
    worst = max(assert_valid_hits(origins, directions, world, faces, out, differ) for out in (got, want))
    print(
        f"edge rays: {differ.sum()} of {at_edge.sum()} edge hits name the other neighbour"
        f" (worst distance {worst:.1e} of the reach); {mismatch.sum()} of {silhouette.sum()}"
        " silhouette grazes hit in one build only"
    )


def test_instance_ng_is_object_space(instanced_and_world, rng):
    vertices, faces, world, top = (getattr(instanced_and_world, k) for k in ("vertices", "faces", "world", "top"))
    origins, directions = rays_at(rng, 20_000, T_OFFSET, 8.0, 1.0)
    got = capi_run(top.handle, origins, directions)
    hit = got["geomID"] >= 0
    tri = faces[got["primID"][hit]].astype(np.int64)
    p = vertices.astype(np.float64)
    object_ng = np.cross(p[tri[:, 1]] - p[tri[:, 0]], p[tri[:, 2]] - p[tri[:, 0]])
    w = world
    world_ng = np.cross(w[tri[:, 1]] - w[tri[:, 0]], w[tri[:, 2]] - w[tri[:, 0]])
    ng = got["Ng"][hit].astype(np.float64)

    def cosine(a, b):
        return np.sum(a * b, axis=1) / np.linalg.norm(a, axis=1) / np.linalg.norm(b, axis=1)

    # Embree computes Ng from vertices taken relative to the (transformed) ray
    # origin in float32, hence 1e-4 rather than 1e-7.
    np.testing.assert_allclose(ng, object_ng, rtol=0, atol=1e-4 * np.abs(object_ng).max())
    assert cosine(ng, object_ng).min() > 1 - 1e-6
    assert cosine(ng, world_ng).min() < 0.5  # not the world normal...
    to_world = ng @ np.linalg.inv(A_ROT_SCALE)  # ...until multiplied by inv(A).T
    assert cosine(to_world, world_ng).min() > 1 - 1e-4


def test_update_transforms_moves_hits_without_rebuilding(device):
    # A 2x2 quad at z = 0 in object space; rays straight down from z = 5 with |d| = 2.
    quad = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], np.float32)
    bvh = ec.TriangleBVH(device, quad, [[0, 1, 2], [0, 2, 3]])
    handle_before = bvh.handle
    top = ec.InstanceScene(device)
    up = np.eye(4)
    up[2, 3] = 1.0
    top.set_instances([(bvh, up)])
    origins = np.array([[0.2, 0.3, 5.0], [-0.5, 0.6, 5.0]], np.float32)
    directions = np.array([[0, 0, -2.0], [0, 0, -2.0]], np.float32)
    assert_f32(capi_run(top.handle, origins, directions)["tfar"], [2.0, 2.0])  # (5 - 1) / 2

    moved = up.copy()
    moved[:3, 3] = [0.0, 0.0, -0.5]  # the plane drops by 1.5: t grows by 1.5 / |d| = 0.75
    top.update_transforms([moved])
    with pytest.raises(RuntimeError, match="commit"):
        _ = top.handle
    top.commit()
    out = capi_run(top.handle, origins, directions)
    assert_f32(out["tfar"], [2.75, 2.75])
    assert (out["instID"] == 0).all()
    assert bvh.handle == handle_before

    # Slide the quad 1.0 in x: the second ray (x = -0.5) now misses, the first still hits.
    slid = moved.copy()
    slid[0, 3] = 1.0
    top.update_transforms([slid[:3]])
    top.commit()
    out = capi_run(top.handle, origins, directions)
    np.testing.assert_array_equal(out["geomID"], [0, -1])
    assert bvh.handle == handle_before

    with pytest.raises(ValueError, match="expected 1 transforms"):
        top.update_transforms([moved, moved])


def test_instance_ids_follow_the_list(device):
    tri = ec.TriangleBVH(device, [[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    top = ec.InstanceScene(device)
    xfms = []
    for i in range(5):
        m = np.eye(4)
        m[0, 3] = 3.0 * i
        xfms.append(m)
    top.set_instances([(tri, m) for m in xfms])
    assert len(top) == 5
    origins = np.array([[3.0 * i + 0.2, 0.2, 1.0] for i in range(5)], np.float32)
    directions = np.tile(np.array([0, 0, -1.0], np.float32), (5, 1))
    np.testing.assert_array_equal(capi_run(top.handle, origins, directions)["instID"], np.arange(5))
    top.set_instances([(tri, xfms[3])])  # replacing the list renumbers from 0
    np.testing.assert_array_equal(capi_run(top.handle, origins, directions)["instID"], [-1, -1, -1, 0, -1])


# --------------------------------------------------------------------------- edge cases


def test_empty_mesh(device):
    for vertices in (np.zeros((0, 3), np.float32), np.ones((4, 3))):
        bvh = ec.TriangleBVH(device, vertices, np.zeros((0, 3), np.int32))
        assert bvh.empty
        origins, directions = rays_at(np.random.default_rng(0), 50, [0, 0, 0], 2.0, 0.5)
        for handle in (bvh.handle, _instanced(device, bvh).handle):
            out = capi_run(handle, origins, directions)
            assert (out["geomID"] == -1).all() and (out["primID"] == -1).all() and (out["instID"] == -1).all()
            assert (out["tfar"] == np.inf).all()
    assert capi_run(ec.InstanceScene(device).handle, origins, directions)["geomID"].max() == -1
    assert len(capi_run(bvh.handle, np.zeros((0, 3)), np.zeros((0, 3)))["tfar"]) == 0


def _instanced(device, bvh):
    top = ec.InstanceScene(device)
    top.set_instances([(bvh, world_from_object())])
    return top


@pytest.mark.parametrize(
    "xfm",
    [
        np.full((4, 4), np.nan),
        np.where(np.eye(4) > 0, np.inf, 0.0),
        np.diag([1e39, 1.0, 1.0, 1.0]),  # finite in float64, inf in float32
    ],
    ids=["nan", "inf", "float32-overflow"],
)
def test_non_finite_transform_refused(device, xfm):
    bvh = ec.TriangleBVH(device, [[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    top = ec.InstanceScene(device)
    top.set_instances([(bvh, np.eye(4))])
    with pytest.raises(ValueError, match="transform"):
        top.set_instances([(bvh, xfm)])
    with pytest.raises(ValueError, match="transform"):
        top.update_transforms([xfm])
    # Nothing changed: the identity instance still answers.
    out = capi_run(top.handle, [[0.2, 0.2, 1.0]], [[0, 0, -1.0]])
    assert out["instID"][0] == 0
    assert_f32(out["tfar"][0], 1.0)


@pytest.mark.parametrize(
    "xfm",
    [np.eye(3), np.eye(4)[:, :3], np.eye(4)[:2], np.eye(4).ravel(), np.eye(4)[:3].ravel(), np.ones((4, 4))],
    ids=["3x3", "4x3", "2x4", "16", "12", "projective"],
)
def test_wrong_transform_shape_refused(device, xfm):
    bvh = ec.TriangleBVH(device, [[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    with pytest.raises(ValueError, match="transform"):
        ec.InstanceScene(device).set_instances([(bvh, xfm)])


def test_singular_transform_refused(device):
    bvh = ec.TriangleBVH(device, [[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    with pytest.raises(ValueError, match="singular"):
        ec.InstanceScene(device).set_instances([(bvh, np.diag([1.0, 0.0, 1.0, 1.0]))])


def test_instance_transform_layout():
    # FLOAT3X4_COLUMN_MAJOR: the columns of [A | t], one after another.
    m = np.arange(12, dtype=np.float64).reshape(3, 4) + np.eye(3, 4) * 10
    np.testing.assert_array_equal(ec.instance_transform(m), m.T.ravel().astype(np.float32))
    np.testing.assert_array_equal(ec.instance_transform(np.vstack([m, [0, 0, 0, 1]])), m.T.ravel())


def test_bad_meshes_refused(device):
    with pytest.raises(ValueError, match=r"indices must lie in \[0, 3\)"):
        ec.TriangleBVH(device, np.eye(3), [[0, 1, 3]])
    with pytest.raises(ValueError, match="indices"):
        ec.TriangleBVH(device, np.eye(3), [[0, -1, 2]])
    with pytest.raises(ValueError, match=r"\(V, 3\)"):
        ec.TriangleBVH(device, np.eye(4), [[0, 1, 2]])
    with pytest.raises(ValueError, match="quality"):
        ec.TriangleBVH(device, np.eye(3), [[0, 1, 2]], quality=3)
    with pytest.raises(ValueError, match="another Device"):
        other = ec.Device(threads=1)
        ec.InstanceScene(device).set_instances([(ec.TriangleBVH(other, np.eye(3), [[0, 1, 2]]), np.eye(4))])


def test_embree_errors_name_the_call(device):
    with pytest.raises(RuntimeError, match="rtcCommitGeometry: RTC_ERROR_INVALID_ARGUMENT"):
        device.call("rtcCommitGeometry", 0)
    with pytest.raises(ValueError, match="threads"):
        ec.Device(threads=0)


def test_shared_arrays_outlive_the_caller(device, rng):
    """Build from arrays the caller then drops; the BVH must keep them (and share, not copy, the padded ones)."""

    def build(padded: bool):
        vertices, faces = icosphere(4)
        vertices = ec.padded_vertices(vertices) if padded else vertices.astype(np.float64)
        faces = faces.copy()
        bvh = ec.TriangleBVH(device, vertices, faces)
        assert np.shares_memory(bvh.faces, faces)
        assert np.shares_memory(bvh.vertices, vertices) == padded
        return bvh

    vertices, faces = icosphere(4)
    origins, directions = rays_at(rng, 20_000, [0, 0, 0], 3.0, 1.0)
    want = embreex_run(vertices, faces, origins, directions)
    for padded in (True, False):
        bvh = build(padded)
        gc.collect()
        # Reuse the freed memory, in case something of the caller's was freed after all.
        litter = [np.full((len(vertices) + 1, 3), 7e5, np.float32) for _ in range(50)]
        got = capi_run(bvh.handle, origins, directions)
        del litter
        np.testing.assert_array_equal(got["primID"], want["primID"])
        np.testing.assert_array_equal(got["tfar"][want["geomID"] >= 0], want["tfar"][want["geomID"] >= 0])


def test_unpadded_float32_vertices_are_copied(device):
    vertices, faces = icosphere(2)
    tight = np.ascontiguousarray(vertices)  # owns exactly V * 12 bytes: no slack for Embree's 16-byte loads
    assert tight.base is None
    bvh = ec.TriangleBVH(device, tight, faces)
    assert not np.shares_memory(bvh.vertices, tight)
    view = np.zeros((len(vertices) + 1, 3), np.float32)[:-1]  # any view with room after it is shared as is
    view[:] = vertices
    assert np.shares_memory(ec.TriangleBVH(device, view, faces).vertices, view)


def test_bvh_kept_alive_by_instance_scene(device):
    def build():
        bvh = ec.TriangleBVH(device, [[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
        top = ec.InstanceScene(device)
        top.set_instances([(bvh, np.eye(4))])
        return top

    top = build()
    gc.collect()
    assert_f32(capi_run(top.handle, [[0.2, 0.2, 1.0]], [[0, 0, -1.0]])["tfar"][0], 1.0)


# --------------------------------------------------------------------------- threads and caching


def test_two_threads_match_one(device, rng):
    vertices, faces = icosphere(5)
    bvh = ec.TriangleBVH(device, vertices, faces)
    top = _instanced(device, bvh)
    for handle, centre in ((bvh.handle, [0, 0, 0]), (top.handle, T_OFFSET)):
        origins, directions = rays_at(rng, 200_000, centre, 4.0, 1.0)
        one = capi_run(handle, origins, directions)
        half = len(origins) // 2
        with ThreadPoolExecutor(2) as pool:
            parts = list(
                pool.map(
                    capi_run,
                    [handle, handle],
                    [origins[:half], origins[half:]],
                    [directions[:half], directions[half:]],
                )
            )
        assert 0.2 < (one["geomID"] >= 0).mean() < 0.9
        for key, value in one.items():
            np.testing.assert_array_equal(np.concatenate([p[key] for p in parts]), value, err_msg=key)


def test_cached_kernel_in_fresh_processes(tmp_path):
    script = textwrap.dedent(
        """
        import numpy as np
        from raycaster.accel import capi as ec
        bvh = ec.TriangleBVH(ec.Device(threads=1), [[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
        out = ec.intersect(bvh.handle, [[0.25, 0.25, 2.0]], [[0.0, 0.0, -4.0]])
        # 0.5 to a few float32 ulps, as assert_f32 allows (Embree's rounding is its CPU kernel's).
        assert abs(out["tfar"][0] - 0.5) <= 4 * np.spacing(np.float32(0.5)) and out["primID"][0] == 0, out
        print(sum(ec.intersect_batch.stats.cache_hits.values()), sum(ec.intersect_batch.stats.cache_misses.values()))
        """
    )
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba"), PYTHONPATH=str(ROOT))

    def run():
        proc = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr
        return tuple(int(x) for x in proc.stdout.split())

    assert run() == (0, 1)  # compiled, and written to the cache
    assert run() == (1, 0)  # loaded from it


# --------------------------------------------------------------------------- packets of 8, coherent


def packets_run(handle, origins, directions) -> dict:
    """``ec.intersect_packets`` with the coherent flag, as the direct loop traces, under :func:`capi_run`'s keys."""
    return ec.intersect(handle, origins, directions, packets="coherent")


def pinhole(side: int, eye, fov_deg: float = 40.0):
    """(side^2, 3) float32 rays of a pinhole camera at ``eye`` looking down -z, row-major: neighbours in a row."""
    half = np.tan(np.radians(fov_deg) / 2)
    s = ((np.arange(side) + 0.5) / side * 2 - 1) * half
    x, y = np.meshgrid(s, -s)
    d = np.stack([x, y, -np.ones_like(x)], axis=-1).reshape(-1, 3)
    return np.broadcast_to(np.asarray(eye, np.float32), d.shape).copy(), d.astype(np.float32)


@pytest.mark.parametrize("rays", ["camera inside", "camera outside", "random"])
def test_coherent_packets_find_the_single_rays_hits(instanced_and_world, rng, rays):
    """``intersect8`` with the coherent flag names the triangle ``rtcIntersect1`` names, ray for ray.

    The flag only chooses Embree's traversal for rays that travel together, as
    a camera's do; it must not change an answer, for such rays (the camera
    inside the sphere: every ray hits; outside: hits, misses and silhouettes)
    or for rays that do not travel together at all (random ones, still in
    packets of 8). Through an instance with a rotation, non-uniform scale and
    translation, as the direct loop traces.
    """
    top, world, faces = instanced_and_world.top, instanced_and_world.world, instanced_and_world.faces
    if rays == "random":
        origins, directions = rays_at(rng, 40_000, T_OFFSET, 8.0, 2.0)
    else:
        eye = T_OFFSET if rays == "camera inside" else T_OFFSET + np.array([0.0, 0.0, 9.0])
        origins, directions = pinhole(256, eye)
    got, want = packets_run(top.handle, origins, directions), capi_run(top.handle, origins, directions)
    hit = want["geomID"] >= 0
    assert hit.mean() > (0.999 if rays == "camera inside" else 0.05) and (rays == "camera inside" or (~hit).any())
    np.testing.assert_array_equal(got["geomID"], want["geomID"])
    np.testing.assert_array_equal(got["instID"], want["instID"])
    # A ray exactly through an edge may name either neighbour: both must be real hits at that t.
    differ = hit & (got["primID"] != want["primID"])
    assert differ.sum() <= 4, f"{differ.sum()} rays name another triangle"
    assert_valid_hits(origins, directions, world, faces, got, hit)
    np.testing.assert_allclose(got["tfar"][hit], want["tfar"][hit], rtol=1e-5)
    assert (got["tfar"][~hit] == np.inf).all()
