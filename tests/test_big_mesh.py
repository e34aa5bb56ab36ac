"""The big-mesh load's shortcuts give what the long way gives.

- A plain binary PLY (positions and triangles only) is read with numpy
  (``meshcheck.read_plain_ply``) instead of trimesh: the arrays must be the ones
  ``trimesh.load(..., process=False)`` gives, on files written here by a writer
  of the test's own, in every layout the shortcut takes; every other layout must
  go to trimesh.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from raycaster import meshcheck, meshes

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
        assert got[0].dtype == np.float64 and got[1].dtype == np.int64
        assert np.isfinite(got[0]).all()
        np.testing.assert_array_equal(got[0], expect_v)
        np.testing.assert_array_equal(got[1], expect_f)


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
    assert int(count) > 0 and trimesh_in == "False" and scipy_in == "False"
