"""Triangle sets, whatever file they came from: checks, smooth normals, assembly.

The format-independent half of mesh loading, shared by :mod:`raycaster.meshes`
(OBJ, PLY, STL, OFF through trimesh) and :mod:`raycaster.gltf`: the checks that
every array passes before it reaches Embree (finite coordinates, indices in
range, degenerate and duplicate triangles dropped), the crease-preserving smooth
normals of a file without normals, and one :class:`~raycaster.shapes.TriangleSet`
assembled from a file's parts. (It sits below both loaders, so that neither
imports the other for it.)
"""

from __future__ import annotations

import dataclasses
import os
import queue
import threading
import weakref

import numpy as np

from .errors import SceneError
from .shapes import FLAT, TriangleSet

#: Edges between faces whose normals differ by more than this stay hard when
#: ``normals = "auto"`` has to compute normals for a mesh file without any.
CREASE_ANGLE_DEG = 30.0


#: The largest value of an int32.
_INT32_MAX = 2**31 - 1


def int32_indices_fit(vertex_count: int, face_count: int) -> bool:
    """Whether a mesh's index arrays may be int32: its vertex indices and its ``3 F`` half-edges fit one."""
    return vertex_count <= _INT32_MAX and 3 * face_count <= _INT32_MAX


def index_array(faces: np.ndarray, vertex_count: int) -> np.ndarray:
    """``faces`` as the compiled mesh stages take them: C-contiguous int32 where they are already and fit, else int64.

    Every index array those stages make from a mesh (the half-edge order of
    ``3 F`` entries, the fans, the bucket counts) takes the faces' type, so an
    int32 mesh must have fewer than 2^31 vertices and ``3 F`` half-edges. Int32
    halves their fresh memory: 63 MB less per (F, 3) or (3 F,) array at 5 M
    faces, on a machine where the first touch of memory costs as much as the
    work (``docs/performance.md``, "Big meshes"). Never narrows int64 faces: a
    value that an int32 would wrap is what the range check must see.

    Parameters
    ----------
    faces : (F, 3) int
    vertex_count : int

    Returns
    -------
    (F, 3) int32 or int64
        ``faces`` itself when it is already of that type and contiguous.
    """
    narrow = faces.dtype == np.int32 and int32_indices_fit(vertex_count, faces.shape[0])
    return np.ascontiguousarray(faces, dtype=np.int32 if narrow else np.int64)


def _row_groups(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Equal rows of an (n, k) array, grouped.

    What ``np.unique(rows, axis=0, return_index=True, return_inverse=True)``
    gives, but for the group ids' order, and four to eight times as fast on a
    mesh of millions (``np.unique`` with ``axis`` sorts rows as opaque bytes).
    Floats compare as numbers, so 0.0 and -0.0 are one position.

    Returns
    -------
    ids : (n,) int64
        Equal rows, and only they, share an id (0 .. groups - 1).
    first : (groups,) int64
        The index of each group's first row, in id order.
    """
    n = rows.shape[0]
    order = np.lexsort(rows.T[::-1])  # stable: within a group, rows keep their order
    ordered = rows[order]
    new = np.ones(n, dtype=bool)
    if n > 1:
        np.any(ordered[1:] != ordered[:-1], axis=1, out=new[1:])
    ids = np.empty(n, dtype=np.int64)
    ids[order] = np.cumsum(new) - 1
    return ids, order[new]


def _positions(vertices: np.ndarray) -> np.ndarray:
    """(V,) int: one id per distinct vertex position, so that repeated positions are one vertex.

    An STL repeats every corner for each triangle, and trimesh splits an OBJ's
    vertices at its texture seams (one copy per ``v/vt`` pair): by index, such a
    surface is in pieces, though it is one surface.

    The ids run from 0 to the number of positions less one. Which position gets
    which id differs between the compiled path (``kernels_numba.position_ids``,
    by first appearance) and numpy's (:func:`_row_groups`, in sorted order);
    the grouping is the same, and it is all the callers use.
    """
    from . import kernels

    vertices = np.asarray(vertices).reshape(-1, 3)
    kern = kernels.get()
    if kern is not None:
        # float64 holds float32 and int32 coordinates exactly, so rows equal as numbers stay equal.
        vertices = np.ascontiguousarray(vertices, dtype=np.float64)
        n = vertices.shape[0]
        if n < SPLIT_FROM or _split_threads() < 2:
            return kern.position_ids(vertices)[0]
        # Each thread hashes every row and stores those of its half of the hash
        # values in its half of the table: the ids position_ids gives, on two cores.
        ids, table = np.empty(n, np.int64), np.full(kern.position_table_size(n), -1, np.int64)
        _both(lambda: kern.first_equal_rows(vertices, table, 0, 2, ids),
              lambda: kern.first_equal_rows(vertices, table, 1, 2, ids))  # fmt: skip
        del table
        kern.number_in_place(ids)
        return ids
    return _row_groups(vertices)[0]


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.cross(a, b)`` of (..., 3) arrays, to the bit, without its temporaries (twice as fast here)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape), dtype=np.result_type(a, b))
    for k in range(3):
        i, j = (k + 1) % 3, (k + 2) % 3
        np.multiply(a[..., i], b[..., j], out=out[..., k])
        out[..., k] -= a[..., j] * b[..., i]
    return out


def _smooth_normals(
    vertices: np.ndarray, faces: np.ndarray, *, positions: np.ndarray | None = None, order=None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vertex normals that average across soft edges and split at creases.

    Around each vertex position, the corners of faces that are joined through
    edges whose faces meet at less than :data:`CREASE_ANGLE_DEG` share one normal:
    the corner-angle weighted mean of those faces' normals (as trimesh's
    ``vertex_normals`` weights them). Each such fan becomes a vertex of its own,
    so a crease stays sharp along its whole length, even where the surface joins
    up round it. Positions, not indices, decide which faces meet (:func:`_positions`).

    Parameters
    ----------
    vertices : (V, 3) float
    faces : (F, 3) int
    positions : (V,) int, optional
        :func:`_positions` of ``vertices``, if the checks have already grouped them.
    order : callable, optional
        Returns ``kernels_numba.edge_order(faces, positions, ...)``, computed
        ahead (:func:`speculate_edge_order`); the compiled path only.

    Returns
    -------
    vertices : (V', 3) float64
    faces : (F, 3) int32 or int64
        The same faces in the same order, on the split vertices: int32 where
        ``faces`` were and fit (:func:`index_array`), on the compiled path.
    normals : (V', 3) float64
        Unit normals (zero where a fan's faces cancel).
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = index_array(np.asarray(faces).reshape(-1, 3), vertices.shape[0])
    count = faces.shape[0]
    if count == 0:
        return vertices[:0], faces, vertices[:0]
    # Edge k of a face runs from its corner k to corner k + 1, between two
    # positions; sorted by them (stably), the faces on one edge are neighbours.
    ids = _positions(vertices) if positions is None else np.asarray(positions, dtype=np.int64)
    cos_crease = float(np.cos(np.radians(CREASE_ANGLE_DEG)))
    from . import kernels

    kern = kernels.get()
    if kern is not None:
        # The same steps compiled (kernels_numba.crease_fans), after the same
        # sort done by buckets (kernels_numba.edge_order; np.lexsort of 15.7 M
        # half-edges took a second): numpy's temporaries over 3 F corners were
        # most of a large load.
        ids = np.ascontiguousarray(ids)
        order = kern.edge_order(faces, ids, int(ids.max()) + 1) if order is None else order()
        out_vertices, fan, normals = _crease_fans(kern, np.ascontiguousarray(vertices), faces, ids, order, cos_crease)
        return out_vertices, fan.reshape(count, 3), normals
    pos = ids[faces]
    a, b = pos, np.roll(pos, -1, axis=1)
    swap = a > b
    lo, hi = np.where(swap, b, a).ravel(), np.where(swap, a, b).ravel()
    order = np.lexsort((hi, lo))
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    tri = vertices[faces]  # (F, 3 corners, 3)
    face_n = _cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(face_n, axis=1, keepdims=True)
    face_n = np.divide(face_n, length, out=np.zeros_like(face_n), where=length > 0)
    to_next, to_prev = np.roll(tri, -1, axis=1) - tri, np.roll(tri, 1, axis=1) - tri
    angle = np.arctan2(np.linalg.norm(_cross(to_next, to_prev), axis=2), np.sum(to_next * to_prev, axis=2))
    corner = np.arange(3 * count).reshape(count, 3)
    ca, cb = corner, np.roll(corner, -1, axis=1)
    c_lo, c_hi = np.where(swap, cb, ca).ravel(), np.where(swap, ca, cb).ravel()
    face = np.repeat(np.arange(count), 3)
    lo, hi, c_lo, c_hi, face = lo[order], hi[order], c_lo[order], c_hi[order], face[order]
    # Faces on one edge are neighbours in this order; a soft edge joins their corners at each end.
    pair = (lo[1:] == lo[:-1]) & (hi[1:] == hi[:-1])
    soft = np.zeros_like(pair)
    soft[pair] = np.sum(face_n[face[:-1][pair]] * face_n[face[1:][pair]], axis=1) > cos_crease
    i = np.concatenate([c_lo[:-1][soft], c_hi[:-1][soft]])
    j = np.concatenate([c_lo[1:][soft], c_hi[1:][soft]])
    graph = coo_matrix((np.ones(i.size, dtype=np.int8), (i, j)), shape=(3 * count, 3 * count))
    fans, fan = connected_components(graph, directed=False)
    weighted = (face_n[:, None, :] * angle[..., None]).reshape(-1, 3)
    normals = np.stack([np.bincount(fan, weights=weighted[:, k], minlength=fans) for k in range(3)], axis=1)
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    normals = np.divide(normals, length, out=np.zeros_like(normals), where=length > 0)
    out_vertices = np.empty((fans, 3))
    out_vertices[fan] = tri.reshape(-1, 3)
    return out_vertices, fan.astype(np.int64).reshape(count, 3), normals


#: From this many faces (or vertices) up, :func:`_crease_fans` (or :func:`_positions`)
#: splits its independent stages between two threads (below, a thread's start is not worth it).
SPLIT_FROM = 100_000
#: Faces or corners per chunk of work shared between threads (:func:`_chunked`): a few milliseconds each.
_CHUNK = 1 << 18
#: Threads :func:`_crease_fans` may use: the cores this process may run on, at
#: most 2 (:func:`set_threads` holds a sequence's worker to what it is given).
_threads = None


def _split_threads() -> int:
    """Threads the compiled stages may split across: :func:`set_threads`'s, else the cores this process may use."""
    from .options import default_threads

    return default_threads() if _threads is None else _threads


def set_threads(threads: int | None) -> None:
    """Hold the smooth normals' compiled stages to ``threads`` (None: the cores this process may run on)."""
    global _threads
    _threads = threads


def _both(first, second) -> None:
    """``first()`` on this thread and ``second()`` on another, at once; raises what either raised."""
    failure: list[BaseException] = []

    def run() -> None:
        try:
            second()
        except BaseException as exc:  # handed to the caller
            failure.append(exc)

    helper = threading.Thread(target=run, name="raycaster-normals-helper", daemon=True)
    helper.start()
    try:
        first()
    finally:
        helper.join()
    if failure:
        raise failure[0]


def _chunked(total: int, work):
    """A function that calls ``work(start, stop)`` on chunks of ``range(total)`` until none are left.

    Called on several threads at once, they share the chunks, each taken once:
    the threads finish together however unevenly the work is spread (the sorted
    half-edges of an icosphere's first subdivision levels took 0.48 s for the
    first half, 0.29 s for the second).
    """
    chunks = iter(range(0, total, _CHUNK))
    taking = threading.Lock()

    def run() -> None:
        while True:
            with taking:
                start = next(chunks, None)
            if start is None:
                return
            work(start, min(start + _CHUNK, total))

    return run


def _crease_fans(kern, vertices, faces, ids, order, cos_crease):
    """``kern.crease_fans(vertices, faces, ids, order, cos_crease)``, its independent stages on two threads.

    The same bits as the one-thread kernel, whose stages these are: the face
    normals and the soft-edge marks are each shared out in chunks between two
    threads (:func:`_chunked`); the corner angles too, the helper starting on
    them while this thread joins the fans (a sequential union-find); the
    weighted sums are split by fan, each still summed in corner order. After
    the BVH is built, the normals were the one thread left running
    (``docs/performance.md``, "Big meshes").
    """
    count = faces.shape[0]
    if count < SPLIT_FROM or _split_threads() < 2:
        return kern.crease_fans(vertices, faces, ids, order, cos_crease)
    corners = 3 * count
    face_n = np.empty((count, 3))
    work = _chunked(count, lambda a, b: kern.face_normals(vertices, faces, face_n, a, b))
    _both(work, work)
    soft = np.empty(corners, np.uint8)
    work = _chunked(corners, lambda a, b: kern.soft_edges(faces, ids, order, face_n, cos_crease, soft, a, b))
    _both(work, work)
    angle = np.empty(corners)
    angles = _chunked(corners, lambda a, b: kern.corner_angles(vertices, faces, angle, a, b))
    joined: list = []
    _both(lambda: (joined.extend(kern.join_fans(order, soft)), angles()), angles)
    fan, fans = joined
    # The sums, fans split in halves by number: each thread visits every corner, in order, summing its own.
    normals, out_vertices = np.zeros((fans, 3)), np.empty((fans, 3))
    half = fans // 2

    def sums(first: int, end: int) -> None:
        kern.fan_normals_of(vertices, faces, face_n, fan, angle, normals, out_vertices, first, end)

    _both(lambda: sums(0, half), lambda: sums(half, fans))
    return out_vertices, fan, normals


def smooth_normals_of_parts(
    parts: list[tuple[np.ndarray, np.ndarray]], *, positions: list[np.ndarray] | None = None, order=None
) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """:func:`_smooth_normals` over the parts of one surface at once (OBJ material groups, glTF primitives).

    An edge between two parts is smoothed like any other, so a material boundary
    on a smooth surface does not show. Each ``(vertices, faces)`` part comes back
    as ``(vertices, faces, normals)`` on vertices of its own, its faces in order.
    ``positions``, one :func:`_positions` array per part, spares a single part
    grouping its vertices again (several are grouped anew, across the parts).
    ``order``: a single part's half-edge order, computed ahead (:func:`_smooth_normals`).
    """
    if len(parts) == 1:
        return [_smooth_normals(*parts[0], positions=None if positions is None else positions[0], order=order)]
    offsets = np.cumsum([0] + [v.shape[0] for v, _ in parts])
    vertices, faces, normals = _smooth_normals(
        np.vstack([v for v, _ in parts]), np.vstack([f + o for (_, f), o in zip(parts, offsets, strict=False)])
    )
    out, start = [], 0
    for _, f in parts:
        used, local = np.unique(faces[start : start + f.shape[0]], return_inverse=True)
        out.append((vertices[used], local.reshape(-1, 3), normals[used]))
        start += f.shape[0]
    return out


def validate_triangles(vertices: np.ndarray, faces: np.ndarray, where: str) -> np.ndarray:
    """Check a mesh and drop its degenerate and duplicate triangles.

    Parameters
    ----------
    vertices : (V, 3) float
    faces : (F, 3) int
    where : str
        Names the mesh in messages (file and key path).

    Returns
    -------
    keep : (F,) bool
        The faces worth giving to Embree.

    Raises
    ------
    SceneError
        For NaN or inf coordinates, indices out of range, or no faces at all.
    """
    return _checked_triangles(vertices, faces, where)[0]


def _checked_triangles(
    vertices: np.ndarray, faces: np.ndarray, where: str, *, grouped=None
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`validate_triangles`, and the :func:`_positions` of ``vertices`` it grouped them by.

    The smooth normals group the same positions; a 5 M-triangle mesh need not
    pay for it twice. ``grouped(ids)``, if given, is called as soon as the
    positions are grouped, before the degenerate and duplicate checks.
    """
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise SceneError(f"{where}: vertices have shape {vertices.shape}, expected (n, 3)")
    if faces.ndim != 2 or faces.shape[1] != 3 or faces.shape[0] == 0:
        raise SceneError(f"{where}: the mesh has no triangles")
    finite = np.isfinite(vertices)
    # The whole array first: a row-wise all(axis=1) of an (n, 3) array is slow (0.05 s at 2.6 M vertices).
    if not finite.all():
        bad = ~finite.all(axis=1)
        raise SceneError(
            f"{where}: {int(bad.sum())} vertices have NaN or infinite coordinates (first: vertex {int(np.argmax(bad))})"
        )
    if faces.min() < 0 or faces.max() >= vertices.shape[0]:
        raise SceneError(
            f"{where}: face indices run from {int(faces.min())} to {int(faces.max())}, "
            f"but there are {vertices.shape[0]} vertices"
        )
    ids = _positions(vertices)
    if grouped is not None:
        grouped(ids)
    from . import kernels

    kern = kernels.get()
    if kern is not None and vertices.dtype == np.float64:  # float32 areas are numpy's to round
        # The steps below in one pass (kernels_numba.keep_triangles): their
        # (F, 3, 3) gather and temporaries took 4-5 s of a 5 M-triangle load.
        keep = kern.keep_triangles(
            np.ascontiguousarray(vertices), index_array(faces, vertices.shape[0]), ids, int(ids.max()) + 1
        )
        return keep, ids
    tri = vertices[faces]
    area2 = np.linalg.norm(_cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    keep = area2 > 0
    # The same three corners twice (in either winding, and by position, since an
    # STL repeats positions) would be hit twice at the same t; keep one.
    key = np.sort(ids[faces], axis=1)
    _, first = _row_groups(key)
    unique = np.zeros(faces.shape[0], dtype=bool)
    unique[first] = True
    return keep & unique, ids


#: Faces per chunk when orienting a mesh to its normals: a (chunk, 3, 3) gather at a time.
_ORIENT_CHUNK = 1 << 20


def orient_to_normals(vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """``faces``, with every triangle whose winding disagrees with the file's vertex normals turned round.

    The renderer's two-sided rule trusts the winding: where the triangle's
    winding normal faces away from the eye it turns both normals round. A file
    whose normals (``vn``) face out but whose triangles are wound the other way
    would then be shaded from behind, black under a light in front. Every mesh
    viewer shades such a file by its normals, so the file's normals decide:
    a triangle is turned round (two corners swapped) when the sum of its three
    corner normals points against its winding normal. Swapping corners changes
    no vertex, so per-vertex data (normals, UVs) stays as it is.

    Parameters
    ----------
    vertices : (V, 3) float
    faces : (F, 3) int
    normals : (V, 3) float
        The file's vertex normals (any length; zero ones abstain).

    Returns
    -------
    (F, 3) int
        ``faces`` itself when no triangle disagrees, else a copy.
    """
    from . import kernels

    kern = kernels.get()
    if kern is not None and vertices.dtype == np.float64 and normals.dtype == np.float64:
        # One pass, no (F, 3) temporaries: 1.7 s of numpy at 5.2 M faces (kernels_numba.orient_to_normals).
        out = np.empty((faces.shape[0], 3), np.int64)
        turned = kern.orient_to_normals(
            np.ascontiguousarray(vertices), np.ascontiguousarray(faces, dtype=np.int64),
            np.ascontiguousarray(normals), out,
        )  # fmt: skip
        return out.astype(faces.dtype, copy=False) if turned else faces
    out = faces
    for start in range(0, faces.shape[0], _ORIENT_CHUNK):
        f = faces[start : start + _ORIENT_CHUNK]
        p0, p1, p2 = vertices[f[:, 0]], vertices[f[:, 1]], vertices[f[:, 2]]
        winding = _cross(p1 - p0, p2 - p0)
        file_side = normals[f[:, 0]] + normals[f[:, 1]] + normals[f[:, 2]]
        against = np.einsum("ij,ij->i", winding, file_side) < 0.0
        if against.any():
            if out is faces:
                out = faces.copy()
            rows = start + np.flatnonzero(against)
            out[rows, 1], out[rows, 2] = faces[rows, 2], faces[rows, 1]
    return out


def assemble_triangles(parts: list, *, flat: bool) -> TriangleSet:
    """One :class:`TriangleSet` from the parts of a mesh file (OBJ groups, glTF primitives).

    Parameters
    ----------
    parts : list of ((V, 3) float, (F, 3) int, (V, 3) float, Material or None[, (F, 3, 2) float or None])
        Each part's vertices, faces (indexing its own vertices), vertex normals,
        material and, optionally, the texture coordinates at its faces' corners.
    flat : bool
        Shade with the geometric normal.
    """
    vertices, faces, normals = _stacked(parts)
    return TriangleSet(vertices=vertices, faces=faces, normals=normals, **_per_face(parts, flat))


def _stacked(parts: list, *, own: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`assemble_triangles`' vertices (V, 3) float64, faces (F, 3) int32 and unit normals (V, 3) float64.

    ``own``: the parts' arrays are this call's (computed for it), so the compiled
    path normalises the normals in place, and one part's vertices are taken as
    they are: no fresh 60 MB for either at 2.6 M vertices.
    """
    from . import kernels

    kern = kernels.get()
    all_v, all_f, all_n = [], [], []
    offset = 0
    for vertices, faces, n, *_ in parts:
        if kern is not None and n.dtype == np.float64 and n.flags.c_contiguous:
            # The two lines below in one pass, to the bit (kernels_numba.unit_rows).
            out = n if own and n.flags.writeable else np.empty_like(n)
            kern.unit_rows(n, out)
            all_n.append(out)
        else:
            length = np.linalg.norm(n, axis=1, keepdims=True)
            # Zero-length normals in a file are unusable; shading falls back to the
            # geometric normal where the interpolated one vanishes.
            all_n.append(np.divide(n, length, out=np.zeros_like(n), where=length > 0))
        all_v.append(vertices)
        all_f.append(faces + offset if offset else faces)
        offset += vertices.shape[0]
    # One part (a PLY, an STL) is not stacked: each copy of a 5 M-triangle
    # mesh's faces is 63-126 MB of fresh memory, 0.1-0.3 s. Faces computed for
    # this call and int32 already (the compiled smooth normals' fans) are taken as they are.
    faces = (all_f[0] if len(all_f) == 1 else np.vstack(all_f)).astype(np.int32, copy=not own)
    normals = all_n[0] if len(all_n) == 1 else np.vstack(all_n)  # new arrays already
    return all_v[0] if own and len(all_v) == 1 else np.vstack(all_v), faces, normals


def _per_face(parts: list, flat: bool) -> dict:
    """:func:`assemble_triangles`' other fields, which need only each part's face count, material and UVs."""
    face_material, materials = per_face_materials([(part[3], part[1].shape[0]) for part in parts])
    count = sum(part[1].shape[0] for part in parts)
    return {
        "part": np.full(count, FLAT, dtype=np.int8),
        "flat": flat,
        "face_material": face_material,
        "materials": materials,
        "uv": _corner_uv([part[4] if len(part) > 4 else None for part in parts], [part[1].shape[0] for part in parts]),
    }


class _Later:
    """``fn()`` run on the worker thread (:func:`_background`); :meth:`get` waits for its value or raises its error."""

    def __init__(self, fn) -> None:
        self._fn = fn
        self._value = self._error = None
        self._submit()

    def _submit(self) -> None:
        self._done = threading.Event()
        _track(self)
        _background(self._run)

    def _run(self) -> None:
        try:
            self._value = self._fn()
        except BaseException as exc:  # raised by get, in the thread that wants the value
            self._error = exc
        finally:
            self._done.set()  # first: a child forked from here on does not run it again
            _untrack(self)

    def get(self):
        self._done.wait()
        if self._error is not None:
            raise self._error
        return self._value


def speculate_edge_order(faces: np.ndarray, ids: np.ndarray):
    """Start sorting a mesh's half-edges for its smooth normals on the worker thread, before its checks.

    The sort (``kernels_numba.edge_order``, 0.45 s at 5 M triangles) needs only
    the faces and their position ids; the degenerate and duplicate checks
    (0.3 s) run meanwhile on the calling thread. Returns ``order(keep)``, a
    function that waits for the sort and gives the order of the kept faces'
    half-edges, exactly what ``edge_order`` gives on ``faces[keep]``
    (``kernels_numba.kept_order``), or None on the numpy path.
    """
    from . import kernels

    kern = kernels.get()
    if kern is None:
        return None
    faces = index_array(faces, ids.shape[0])
    later = _Later(lambda: kern.edge_order(faces, np.ascontiguousarray(ids), int(ids.max()) + 1))

    def order(keep: np.ndarray | None):
        full = later.get()
        return full if keep is None else kern.kept_order(full, keep)

    return order


def loading_triangles(parts: list, positions: list[np.ndarray], order=None) -> LoadingTriangleSet:
    """:func:`assemble_triangles` of ``parts`` after :func:`smooth_normals_of_parts`, computed by the worker thread.

    Parameters
    ----------
    parts : list of ((V, 3) float64, (F, 3) int, None, Material or None, (F, 3, 2) float or None)
        As :func:`assemble_triangles` takes them, normals still to be computed;
        every vertex used by a face.
    positions : list of (V,) int64
        :func:`_positions` of each part's vertices.
    order : callable, optional
        A single part's half-edge order, computed ahead (:func:`speculate_edge_order`).
    """

    def work():
        smoothed = smooth_normals_of_parts([part[:2] for part in parts], positions=positions, order=order)
        return _stacked([(v, f, n) for v, f, n in smoothed], own=True)

    # The worker starts first; the early triangles are made meanwhile, before anyone holds the set.
    loading = LoadingTriangleSet(None, work, _per_face(parts, flat=False))
    offsets = np.cumsum([0] + [part[0].shape[0] for part in parts])
    early_v = parts[0][0] if len(parts) == 1 else np.vstack([part[0] for part in parts])
    faces = parts[0][1] if len(parts) == 1 else np.vstack([p[1] + o for p, o in zip(parts, offsets, strict=False)])
    # (Not read-only: the worker's kernels read the same vertices, and numba compiles
    # read-only arrays as another type. Only the BVH and the bounds read these.)
    loading._early = TriangleSet(
        vertices=early_v, faces=faces.astype(np.int32, copy=False), normals=np.zeros((0, 3)), part=np.zeros(0, np.int8)
    )
    return loading


_jobs: queue.SimpleQueue = queue.SimpleQueue()
_worker_lock = threading.Lock()
_worker: threading.Thread | None = None
#: Jobs submitted and not finished (a LoadingTriangleSet, a _Later), by id, weakly: a
#: forked child has no worker thread, so it runs them again on one of its own (_after_fork).
_unfinished: dict[int, weakref.ref] = {}


def _track(job) -> None:
    key = id(job)
    _unfinished[key] = weakref.ref(job, lambda ref: _unfinished.get(key) is ref and _unfinished.pop(key, None))


def _untrack(job) -> None:
    ref = _unfinished.get(id(job))
    if ref is not None and ref() is job:
        _unfinished.pop(id(job), None)


def _after_fork() -> None:
    """In a forked child: a new queue and worker (the parent's thread is not there), and every job
    the parent had not finished submitted again, so that nothing in the child waits for it forever."""
    global _jobs, _worker, _worker_lock
    _jobs, _worker, _worker_lock = queue.SimpleQueue(), None, threading.Lock()
    for ref in list(_unfinished.values()):
        job = ref()
        if job is not None and not job._done.is_set():
            job._submit()


if hasattr(os, "register_at_fork"):  # not on Windows
    os.register_at_fork(after_in_child=_after_fork)


def _background(job) -> None:
    """Run ``job()`` on the one worker thread (a daemon, started on first use), after the jobs before it.

    One thread, not one per mesh: a scene of many large meshes computes their
    normals one after another, beside the main thread's loads and builds, not
    all at once (their temporaries would all be in memory together).
    """
    global _worker
    with _worker_lock:
        if _worker is None:
            _worker = threading.Thread(target=_serve, name="raycaster-normals", daemon=True)
            _worker.start()
    _jobs.put(job)


def _serve() -> None:
    while True:
        _jobs.get()()


def _waiting(name: str) -> property:
    """A :class:`LoadingTriangleSet` field that waits for the worker, read or assigned."""

    def get(self):
        self._wait()
        return self.__dict__[name]

    def put(self, value) -> None:
        self._set(name, value)

    return property(get, put)


class LoadingTriangleSet(TriangleSet):
    """A mesh's :class:`TriangleSet` whose smooth normals a worker thread is still computing.

    A 5 M-triangle file without normals spends 1.1-1.4 s on two cores (about
    1.8 s on one) on its crease-preserving smooth normals
    (:func:`_smooth_normals`), which split the vertices at creases; the BVH
    needs only where the triangles are. So
    :func:`raycaster.meshes.load_mesh` hands the normals (and the split
    vertices and faces they come with) to a worker thread and returns this at
    once, and the renderer builds the BVH from :meth:`positions` meanwhile
    (``docs/performance.md``, "Big meshes").

    It is a :class:`TriangleSet` in every other way: reading ``vertices``,
    ``faces`` or ``normals`` waits for the worker (and raises what it raised),
    and assigning one waits first, so nobody ever sees a half-made set. The
    other fields are there from the start. Copies and pickles are plain
    ``TriangleSet`` objects, made after the wait.

    Parameters
    ----------
    early : TriangleSet or None
        The same triangles, in the same order, on the vertices before the split
        (float64 ``vertices``, int32 ``faces``; every vertex used by a face, so
        that their box is the split vertices' box), and no normals; None
        if the caller sets ``_early`` itself before handing the set on.
    work : callable
        Returns ``(vertices, faces, normals)`` as :func:`assemble_triangles` makes them.
    fields : dict
        ``part``, ``flat``, ``face_material``, ``materials``, ``uv`` (:func:`_per_face`).
    """

    def __init__(self, early: TriangleSet | None, work, fields: dict) -> None:
        self.__dict__.update(fields)
        self._early = early
        self._lock = threading.Lock()
        self._result: tuple | None = None
        self._error: BaseException | None = None
        self._assigned = 0  # how many times vertices, faces or normals were assigned
        self._keyed = False  # a cache key was taken while loading (geometry.shape_key)
        self._pending = True  # not waited for yet
        self._work = work
        self._submit()

    def _submit(self) -> None:
        self._done = threading.Event()
        self._lock = threading.Lock()  # afresh in a forked child too, where another thread may have held it
        _track(self)
        _background(self._run)

    def _run(self) -> None:
        try:
            # errstate is per thread: the loader's (no overflow warnings ahead of its own messages) is wanted here too.
            with np.errstate(over="ignore", invalid="ignore"):
                self._result = self._work()
        except BaseException as exc:  # handed to whoever reads the arrays
            self._error = exc
        finally:
            self._done.set()  # first: a child forked from here on does not run it again
            _untrack(self)
            self._work = None  # what it holds (the parts before the split) is not needed any more

    def _wait(self) -> None:
        if not self._pending and self._error is None:
            return
        with self._lock:
            if self._pending:
                self._done.wait()
                self._pending = False
                if self._error is None:
                    values = dict(zip(("_vertices", "_faces", "_normals"), self._result, strict=True))
                    if self._keyed:  # the key taken while loading stands for these arrays: no write may go unseen
                        for a in values.values():
                            a.flags.writeable = False
                    self.__dict__.update(values)
                    self._result = self._early = None
            if self._error is not None:
                raise self._error

    def _set(self, name: str, value) -> None:
        self._wait()
        with self._lock:
            self._assigned += 1
            self.__dict__[name] = value

    vertices = _waiting("_vertices")
    faces = _waiting("_faces")
    normals = _waiting("_normals")

    @property
    def loading(self) -> bool:
        """Whether the worker has not been waited for yet."""
        return self._pending

    def positions(self) -> TriangleSet:
        """The same triangles in the same order, at once: before the wait, the vertices before the split."""
        early = self._early
        return early if early is not None else self

    def cache_token(self) -> tuple | None:
        """For :func:`raycaster.geometry.shape_key`: a key for the arrays the worker makes, the same before
        and after the wait (so a second render finds the BVH built during the first), or None once one
        was assigned (then they are keyed as any set's are)."""
        with self._lock:
            if self._assigned:
                return None
            if self._pending:
                self._keyed = True  # _wait freezes what it receives
            elif not self._keyed:
                return None  # waited for before any key was taken: an ordinary set
            return ("loading", id(self))

    def __repr__(self) -> str:
        # Without waiting: a traceback or a debugger shows the set while the worker is busy (or after it failed).
        if self._error is not None:
            return f"LoadingTriangleSet(<the normals failed: {self._error!r}>)"
        if self._pending and not self._done.is_set():
            return f"LoadingTriangleSet(<{len(self.part)} triangles, normals still being computed>)"
        return super().__repr__()

    def __reduce__(self):
        self._wait()
        return (TriangleSet, tuple(getattr(self, f.name) for f in dataclasses.fields(TriangleSet)))


def _corner_uv(parts: list, counts: list[int]) -> np.ndarray | None:
    """(F, 3, 2) float64 corner UVs of every part end to end ((0, 0) for a part without); None if none has any."""
    if all(uv is None for uv in parts):
        return None
    return np.concatenate([
        np.zeros((n, 3, 2)) if uv is None else np.asarray(uv, np.float64).reshape(n, 3, 2)
        for uv, n in zip(parts, counts, strict=True)
    ])  # fmt: skip


def per_face_materials(parts: list) -> tuple[np.ndarray | None, list]:
    """``TriangleSet.face_material`` and ``.materials`` from ``(material_or_None, face_count)`` per part.

    A part without a material of its own gets the default grey; a mesh in which
    no part has one gets ``(None, [])``, so the object's default applies.
    """
    if all(material is None for material, _ in parts):
        return None, []
    from .scene import DEFAULT_MATERIAL

    materials: list = []
    index: dict[int, int] = {}
    ids = []
    for material, count in parts:
        material = DEFAULT_MATERIAL if material is None else material
        if id(material) not in index:
            index[id(material)] = len(materials)
            materials.append(material)
        ids.append(np.full(count, index[id(material)], dtype=np.int32))
    return np.concatenate(ids), materials
