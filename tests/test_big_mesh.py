"""The big-mesh load's shortcuts give what the long way gives.

- A plain binary PLY (positions and triangles only) is read with numpy
  (``meshcheck.read_plain_ply``) instead of trimesh: the arrays must be the ones
  ``trimesh.load(..., process=False)`` gives, on files written here by a writer
  of the test's own, in every layout the shortcut takes; every other layout must
  go to trimesh.
- A large mesh's smooth normals are computed on a worker thread while the BVH is
  built (``triangles.LoadingTriangleSet``): the set must read as the one the
  synchronous load makes, to the bit, render the same frame to the bit, wait
  for the worker before anyone sees its arrays, and keep the cache's rules (no
  stale image, no second BVH).
"""

from __future__ import annotations

import copy
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import SCENES, assert_same_frame

import raycaster
from raycaster import geometry, kernels, meshcheck, meshes, triangles

needs_numba = pytest.mark.skipif(kernels.get() is None, reason="numba is not installed (or RAYCASTER_NUMBA=0)")

ROOT = Path(__file__).resolve().parent.parent

_TYPES = {"f4": "float", "f8": "double", "u1": "uchar", "i4": "int", "u4": "uint", "i2": "short", "u2": "ushort"}


def _ply(
    vertices,
    faces,
    *,
    order="<",
    vertex_types=("f4", "f4", "f4"),
    names=("x", "y", "z"),
    count_type="u1",
    index_type="i4",
    index_name="vertex_indices",
    extra_header="",
) -> bytes:
    """A binary PLY written field by field (an independent writer, not trimesh's or ours).

    ``faces`` is a list of index lists (rows of any length).
    """
    fmt = "binary_little_endian" if order == "<" else "binary_big_endian"
    lines = ["ply", f"format {fmt} 1.0", "comment written by the test", f"element vertex {len(vertices)}"]
    lines += [f"property {_TYPES[t]} {n}" for t, n in zip(vertex_types, names, strict=True)]
    lines += [f"element face {len(faces)}", f"property list {_TYPES[count_type]} {_TYPES[index_type]} {index_name}"]
    head = ("\n".join(lines) + "\n" + extra_header + "end_header\n").encode()
    body = bytearray()
    for row in vertices:
        for t, value in zip(vertex_types, row, strict=True):
            body += np.array(value, np.dtype(t).newbyteorder(order)).tobytes()
    for row in faces:
        body += np.array(len(row), np.dtype(count_type).newbyteorder(order)).tobytes()
        body += np.array(row, np.dtype(index_type).newbyteorder(order)).tobytes()
    return head + bytes(body)


def _by_trimesh(path: Path):
    import trimesh

    loaded = trimesh.load(str(path), force="scene", process=False)
    (geom,) = loaded.geometry.values()
    return np.asarray(geom.vertices, np.float64), np.asarray(geom.faces, np.int64)


def _mesh(seed: int):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(3, 40))
    v = rng.normal(size=(n, 3)) * 10.0 ** rng.integers(-3, 4)
    v[rng.random(v.shape) < 0.1] = -0.0
    return v, rng.integers(0, n, size=(int(rng.integers(1, 60)), 3))


LAYOUTS = [
    {},
    {"order": ">"},
    {"vertex_types": ("f8", "f8", "f8")},
    {"vertex_types": ("f8", "f4", "f8"), "order": ">"},
    {"vertex_types": ("i4", "i2", "u1")},  # integer coordinates: trimesh reads them too
    {"count_type": "i4", "index_type": "u4"},
    {"count_type": "u2", "index_type": "i4", "index_name": "vertex_index"},
    {"names": ("z", "x", "y")},  # in another order: x, y, z are taken by name
]


@pytest.mark.parametrize("layout", range(len(LAYOUTS)))
def test_plain_ply_reads_as_trimesh_reads_it(tmp_path, layout):
    kwargs = LAYOUTS[layout]
    for seed in range(5):
        v, f = _mesh(seed)
        if kwargs.get("vertex_types", ("f",))[0][0] != "f":
            v = np.abs(np.round(v)) % 100
        path = tmp_path / f"m{seed}.ply"
        path.write_bytes(_ply(v, f.tolist(), **kwargs))
        data = meshcheck.check_mesh_file(path, "m")
        got = meshcheck.read_plain_ply(data)
        assert got is not None, kwargs
        expect_v, expect_f = _by_trimesh(path)
        # Int32 indices: every layout here holds 32-bit ones (signed, or unsigned below 2^31).
        assert got[0].dtype == np.float64 and got[1].dtype == np.int32
        assert np.isfinite(got[0]).all()
        np.testing.assert_array_equal(got[0], expect_v)
        np.testing.assert_array_equal(got[1], expect_f)


def test_an_unsigned_index_from_2_31_up_is_read_as_the_file_holds_it(tmp_path):
    """A uint32 index of 2^31 or more would wrap negative in int32: the reader keeps
    int64 for such a file, and the load's one-line error names the value the file holds."""
    v, f = _mesh(0)
    rows = f.tolist()
    rows[3] = [0, 1, 2**31 + 7]
    path = tmp_path / "far.ply"
    path.write_bytes(_ply(v, rows, index_type="u4"))
    got = meshcheck.read_plain_ply(meshcheck.check_mesh_file(path, "m"))
    if got is not None:  # (check_mesh_file may refuse it first: then it never reaches the reader)
        assert got[1].dtype == np.int64 and got[1].max() == 2**31 + 7
    with pytest.raises(raycaster.SceneError, match=str(2**31 + 7)):
        meshes.load_mesh(path, where="m")


def _other_layouts():
    v, f = _mesh(1)
    f = f.tolist()
    quads = [[0, 1, 2, 0], *f]
    yield "normals", _ply(np.c_[v, v], f, vertex_types=("f4",) * 6, names=("x", "y", "z", "nx", "ny", "nz"))
    yield "colours", _ply(np.c_[v, np.ones_like(v)], f, vertex_types=("f4",) * 3 + ("u1",) * 3,
                          names=("x", "y", "z", "red", "green", "blue"))  # fmt: skip
    yield "a quad", _ply(v, quads)
    yield "another face list", _ply(v, f, index_name="vertex_stuff")
    yield "an extra face property", _ply(v, f, extra_header="property float quality\n")
    yield "no faces", _ply(v, [])
    text = ["ply", "format ascii 1.0", "element vertex 3", "property float x", "property float y", "property float z"]
    text += ["element face 1", "property list uchar int vertex_indices", "end_header", "0 0 0", "1 0 0", "0 1 0"]
    yield "ascii", ("\n".join([*text, "3 0 1 2"]) + "\n").encode()


@pytest.mark.parametrize("case", [name for name, _ in _other_layouts()])
def test_other_ply_layouts_go_to_trimesh(case):
    data = dict(_other_layouts())[case]
    assert meshcheck.read_plain_ply(data) is None


def test_plain_ply_loads_as_through_trimesh(tmp_path, monkeypatch):
    """load_mesh on a plain PLY: the same TriangleSet, to the bit, as when trimesh reads the file."""
    for seed in range(6):
        v, f = _mesh(seed)
        path = tmp_path / f"m{seed}.ply"
        path.write_bytes(_ply(v, f.tolist()))
        fast = meshes.load_mesh(path)
        monkeypatch.setattr(meshes, "read_plain_ply", lambda data: None)
        slow = meshes.load_mesh(path)
        monkeypatch.undo()
        for name in ("vertices", "faces", "normals", "part"):
            a, b = getattr(fast, name), getattr(slow, name)
            assert a.dtype == b.dtype, name
            np.testing.assert_array_equal(a, b, err_msg=name)
        assert fast.uv is None and slow.uv is None and fast.face_material is None


def test_plain_ply_imports_neither_trimesh_nor_scipy(tmp_path):
    """The point of the shortcut: a process that loads a plain PLY pays for neither import (0.45 s).

    (numba imports the bare ``scipy`` package, a few milliseconds; trimesh's
    import brought ``scipy.spatial`` and ``scipy.sparse``.)
    """
    v, f = _mesh(2)
    path = tmp_path / "m.ply"
    path.write_bytes(_ply(v, f.tolist()))
    code = (
        "import sys; from raycaster.meshes import load_mesh; t = load_mesh(sys.argv[1]); "
        "print(t.faces.shape[0], 'trimesh' in sys.modules, "
        "'scipy.spatial' in sys.modules or 'scipy.sparse' in sys.modules)"
    )
    done = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, cwd=ROOT,
                          env={**__import__("os").environ, "PYTHONPATH": str(ROOT)})  # fmt: skip
    assert done.returncode == 0, done.stderr
    count, trimesh_in, scipy_in = done.stdout.split()
    assert int(count) > 0 and trimesh_in == "False"
    # The numpy path's smooth normals group corners with scipy.sparse.csgraph by
    # design; the compiled path needs no scipy module beyond numba's own import.
    from raycaster import kernels

    assert scipy_in == ("False" if kernels.get() is not None else "True")


# -- Smooth normals on the worker thread ---------------------------------------------------


def _background(monkeypatch, on: bool) -> None:
    """Every mesh's normals on the worker (threshold 0), or none (threshold above any test mesh)."""
    monkeypatch.setattr(meshes, "BACKGROUND_NORMALS_FROM", 0 if on else 10**12)


def _creased_meshes(tmp_path: Path) -> list[Path]:
    """PLY files without normals: a sphere (soft), a box (creases everywhere), a split-corner copy
    of the box (as an STL repeats corners: positions, not indices, join it), zero coordinates of both signs."""
    import trimesh

    ico = trimesh.creation.icosphere(subdivisions=3)
    box = trimesh.creation.box()
    split = box.vertices[box.faces].reshape(-1, 3)
    signed = split.copy()
    signed[::2][signed[::2] == 0] = -0.0
    paths = []
    for name, (v, f) in {
        "ico": (ico.vertices, ico.faces),
        "box": (box.vertices, box.faces),
        "split": (split, np.arange(len(split)).reshape(-1, 3)),
        "signed": (signed, np.arange(len(signed)).reshape(-1, 3)),
    }.items():
        path = tmp_path / f"{name}.ply"
        path.write_bytes(_ply(v, f.tolist(), vertex_types=("f8", "f8", "f8")))
        paths.append(path)
    return paths


@needs_numba
def test_background_normals_give_the_synchronous_triangle_set(tmp_path, monkeypatch):
    for path in _creased_meshes(tmp_path):
        _background(monkeypatch, True)
        late = meshes.load_mesh(path)
        assert isinstance(late, triangles.LoadingTriangleSet)
        _background(monkeypatch, False)
        now = meshes.load_mesh(path)
        assert type(now) is triangles.TriangleSet
        for name in ("vertices", "faces", "normals", "part"):
            a, b = getattr(late, name), getattr(now, name)
            assert a.dtype == b.dtype, name
            np.testing.assert_array_equal(a, b, err_msg=name)
        assert late.flat == now.flat and late.uv is None and late.face_material is None
        assert not late.loading
        # The early triangles are the same triangles, in the same order (as numbers: -0.0 == 0.0).
        early = meshes.load_mesh(path).positions()
        np.testing.assert_array_equal(early.vertices[early.faces], now.vertices[now.faces])


def _mesh_scene(path: Path) -> str:
    return f"""
[image]
width = 96
height = 72
[camera]
eye = [0.4, 0.7, 3.2]
look_at = [0, 0, 0]
fov = 45
[materials.m]
diffuse = [0.7, 0.5, 0.3]
specular = [0.5, 0.5, 0.5]
shininess = 30
[[lights]]
type = "point"
position = [3, 4, 5]
ambient = [0.2, 0.2, 0.2]
diffuse = [1, 1, 1]
specular = [1, 1, 1]
[[objects]]
shape = "mesh"
file = {str(path)!r}
material = "m"
transform = {{ rotate = {{ axis = [1, 1, 0], degrees = 30 }} }}
"""


@needs_numba
@pytest.mark.parametrize("scene", ["ico", "box", "split", "signed", "mesh.toml", "room.toml"])
def test_background_normals_render_the_same_frame(tmp_path, monkeypatch, scene):
    """The BVH built from the vertices before the split while the normals are computed: the same frame, to the bit."""
    if scene.endswith(".toml"):
        path = SCENES / scene
        if not path.is_file():
            pytest.skip(f"{path} is absent")
    else:
        (mesh,) = [p for p in _creased_meshes(tmp_path) if p.stem == scene]
        path = tmp_path / "scene.toml"
        path.write_text(_mesh_scene(mesh))
    frames = []
    for on in (True, False):
        _background(monkeypatch, on)
        loaded = raycaster.load_scene(path)
        sets = [o.shape.triangles for o in loaded.objects if isinstance(o.shape, raycaster.shapes.Mesh)]
        assert sets and (any(isinstance(t, triangles.LoadingTriangleSet) for t in sets) == on or scene == "room.toml")
        frames.append(raycaster.render(loaded, threads=2))
    assert_same_frame(*frames)
    assert (frames[0].alpha > 0).sum() > 100 and frames[0].color.max() > 0.1  # something was seen, and lit


@needs_numba
def test_background_normals_keep_the_cache_rules(tmp_path, monkeypatch):
    """A second render builds nothing; the computed arrays are read-only once keyed; assigning
    new normals is seen (a new render, equal to a fresh load given the same normals)."""
    _background(monkeypatch, True)
    (path,) = [p for p in _creased_meshes(tmp_path) if p.stem == "box"]
    scene_path = tmp_path / "scene.toml"
    scene_path.write_text(_mesh_scene(path))
    scene = raycaster.load_scene(scene_path)
    tris = scene.objects[0].shape.triangles
    assert isinstance(tris, triangles.LoadingTriangleSet)
    first = raycaster.render(scene)
    counts = geometry.scene_cache(scene).counts
    assert counts["bvh"] == 1 and counts["geometry"] == 1
    again = raycaster.render(scene)
    assert counts["bvh"] == 1 and counts["geometry"] == 1
    assert_same_frame(first, again)
    with pytest.raises(ValueError, match="read-only"):
        tris.normals[0, 0] = 1.0  # keyed while loading: an in-place write must fail, not go unseen
    tris.normals = -tris.normals  # inside out: every diffuse term changes
    edited = raycaster.render(scene)
    assert counts["geometry"] == 2
    assert not np.array_equal(edited.color, first.color)
    fresh = raycaster.load_scene(scene_path)
    fresh.objects[0].shape.triangles.normals = -fresh.objects[0].shape.triangles.normals
    assert_same_frame(edited, raycaster.render(fresh))


@needs_numba
def test_background_normals_copy_and_pickle_as_plain_sets(tmp_path, monkeypatch):
    _background(monkeypatch, True)
    path = _creased_meshes(tmp_path)[0]
    for clone in (copy.copy, copy.deepcopy, lambda t: pickle.loads(pickle.dumps(t))):
        late = meshes.load_mesh(path)
        other = clone(late)
        assert type(other) is triangles.TriangleSet
        for name in ("vertices", "faces", "normals", "part"):
            np.testing.assert_array_equal(getattr(other, name), getattr(late, name), err_msg=name)


@needs_numba
def test_background_normals_hand_a_failure_to_the_reader(tmp_path, monkeypatch):
    _background(monkeypatch, True)

    def fails(*args, **kwargs):
        raise MemoryError("no room for the normals")

    monkeypatch.setattr(triangles, "smooth_normals_of_parts", fails)
    late = meshes.load_mesh(_creased_meshes(tmp_path)[0])
    for _ in range(2):  # every reader, not only the first
        with pytest.raises(MemoryError, match="no room"):
            late.normals  # noqa: B018


@needs_numba
def test_unused_vertices_or_file_normals_wait_for_the_load(tmp_path, monkeypatch):
    """The BVH reads the early vertices' box: with a vertex no face uses it would be another box."""
    _background(monkeypatch, True)
    import trimesh

    box = trimesh.creation.box()
    path = tmp_path / "spare.ply"
    path.write_bytes(_ply(np.vstack([box.vertices, [[50.0, 0, 0]]]), box.faces.tolist()))
    assert type(meshes.load_mesh(path)) is triangles.TriangleSet
    path.write_bytes(_ply(box.vertices, box.faces.tolist()))
    assert isinstance(meshes.load_mesh(path), triangles.LoadingTriangleSet)
    assert type(meshes.load_mesh(path, normals="flat")) is triangles.TriangleSet
    monkeypatch.setenv("RAYCASTER_NUMBA", "0")
    assert type(meshes.load_mesh(path)) is triangles.TriangleSet  # numpy's path keeps the load whole


@needs_numba
def test_unit_rows_is_numpys_normalisation_to_the_bit(monkeypatch):
    """kernels_numba.unit_rows against the numpy lines it replaces (triangles._stacked, geometry._world_normals):
    float64 and float32 results, zero, tiny, huge, NaN and inf rows, in place too."""
    rng = np.random.default_rng(8)
    n = rng.normal(size=(20000, 3)) * 10.0 ** rng.integers(-160, 160, size=(20000, 1))
    n[:50] = 0.0
    n[50:60] = np.nan
    n[60:70, 1] = np.inf
    n[70:80] = [[1e-300, 0, 0]]
    with np.errstate(all="ignore"):
        length = np.linalg.norm(n, axis=1, keepdims=True)
        expect = np.divide(n, length, out=np.zeros_like(n), where=length > 0)
        for out in (np.empty_like(n), np.empty(n.shape, np.float32)):
            kernels.get().unit_rows(n, out)
            np.testing.assert_array_equal(out, expect.astype(out.dtype))
        inplace = n.copy()
        kernels.get().unit_rows(inplace, inplace)
        np.testing.assert_array_equal(inplace, expect)
        # Through the callers, against their numpy path.
        compiled = geometry._world_normals(np.eye(4), n)
        monkeypatch.setenv("RAYCASTER_NUMBA", "0")
        plain = geometry._world_normals(np.eye(4), n)
        stacked = triangles._stacked([(n, np.zeros((0, 3), np.int64), n)])[2]
        monkeypatch.setenv("RAYCASTER_NUMBA", "1")
    assert compiled.dtype == plain.dtype == np.float32
    np.testing.assert_array_equal(compiled, plain)
    np.testing.assert_array_equal(triangles._stacked([(n, np.zeros((0, 3), np.int64), n)])[2], stacked)


@needs_numba
def test_kept_order_is_the_edge_order_of_the_kept_faces():
    """kernels_numba.kept_order (the order sorted ahead, before the checks, cut to the faces they keep)
    against edge_order run on the kept faces: the same order exactly."""
    kern = kernels.get()
    rng = np.random.default_rng(21)
    for trial in range(200):
        n = int(rng.integers(3, 30))
        faces = rng.integers(0, n, size=(int(rng.integers(1, 80)), 3)).astype(np.int64)
        ids = rng.integers(0, max(1, n // 2), size=n).astype(np.int64)
        groups = int(ids.max()) + 1
        keep = rng.random(len(faces)) < [0.0, 0.5, 0.9, 1.0][trial % 4]
        got = kern.kept_order(kern.edge_order(faces, ids, groups), keep)
        np.testing.assert_array_equal(got, kern.edge_order(np.ascontiguousarray(faces[keep]), ids, groups))


@needs_numba
def test_sorting_ahead_gives_the_same_load_on_messy_meshes(tmp_path, monkeypatch):
    """Plain PLYs full of what the checks drop, loaded with the half-edges sorted ahead and the normals
    on the worker (threshold 0), and the whole load at once: the same triangle set, to the bit."""
    rng = np.random.default_rng(4)
    for k in range(40):
        n = int(rng.integers(3, 25))
        v = rng.integers(0, 3, size=(n, 3)).astype(float)
        v[rng.random(v.shape) < 0.2] *= -0.0
        f = rng.integers(0, n, size=(int(rng.integers(1, 60)), 3))
        path = tmp_path / f"m{k}.ply"
        path.write_bytes(_ply(v, f.tolist(), vertex_types=("f8", "f8", "f8")))
        results = []
        for on in (True, False):
            _background(monkeypatch, on)
            calls: list = []

            def counted(*args, calls=calls):
                calls.append(1)
                return triangles.speculate_edge_order(*args)

            monkeypatch.setattr(meshes, "speculate_edge_order", counted)
            try:
                results.append(meshes.load_mesh(path))
            except raycaster.SceneError as exc:  # every face dropped: the same message either way
                results.append(str(exc))
            assert bool(calls) == on
        if isinstance(results[0], str) or isinstance(results[1], str):
            assert results[0] == results[1] and "has no triangles" in results[0]
            continue
        for name in ("vertices", "faces", "normals", "part"):
            a, b = (getattr(r, name) for r in results)
            assert a.dtype == b.dtype, name
            np.testing.assert_array_equal(a, b, err_msg=name)


@needs_numba
@pytest.mark.skipif(not hasattr(__import__("os"), "fork"), reason="no fork on this platform")
def test_a_forked_child_gets_its_normals_too(tmp_path, monkeypatch):
    """A child forked while the worker thread is busy has no such thread: its own computes what the parent's had
    not finished, so reading the normals there gives the synchronous load's, instead of waiting forever."""
    import os

    _background(monkeypatch, True)
    path = _creased_meshes(tmp_path)[1]
    gate = __import__("threading").Event()
    triangles._background(gate.wait)  # the parent's worker is held up: the load below is still queued at the fork
    late = meshes.load_mesh(path)
    assert late.loading and not late._done.is_set()
    expect = tmp_path / "expect.npy"
    _background(monkeypatch, False)
    np.save(expect, meshes.load_mesh(path).normals)
    pid = os.fork()
    if pid == 0:  # the child: exit status 0 only if its normals are the synchronous load's
        ok = False
        try:
            ok = np.array_equal(late.normals, np.load(expect))
        finally:
            os._exit(0 if ok else 1)
    gate.set()
    _, status = os.waitpid(pid, 0)
    assert os.WEXITSTATUS(status) == 0
    np.testing.assert_array_equal(late.normals, np.load(expect))  # and the parent's own, once its worker is free


@needs_numba
def test_repr_does_not_wait(tmp_path, monkeypatch):
    """A traceback shows the set while the worker is held up, instead of hanging on it."""
    _background(monkeypatch, True)
    gate = __import__("threading").Event()
    triangles._background(gate.wait)
    late = meshes.load_mesh(_creased_meshes(tmp_path)[1])
    try:
        assert "still being computed" in repr(late)
    finally:
        gate.set()
    late.normals  # noqa: B018 (waits)
    assert "normals=array(" in repr(late)  # once done, the dataclass's own
