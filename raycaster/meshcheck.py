"""Checking a mesh file's structure before trimesh reads it.

trimesh is lenient: it reads a PLY whose header declares the wrong vertex count
as a different mesh, drops OBJ faces that point at vertex 0 or past the end,
and answers a truncated file with a numpy message ("cannot reshape array of
size 33 into shape (12,3)"). :func:`check_mesh_file` reads the file's own
bookkeeping first (PLY header counts, OFF counts, binary STL triangle count,
OBJ face indices) and says what is wrong, with a line number where there is one.

What it cannot tell: a text file cut exactly at a line end (or inside the last
number) reads as a smaller, valid mesh, because OBJ declares no counts. The
values themselves (NaN, degenerate triangles) are checked after loading, by
:func:`raycaster.triangles.validate_triangles`.
"""

from __future__ import annotations

import re
import struct
from pathlib import Path

import numpy as np

from .errors import SceneError
from .untrusted import PATH_LIMIT, echo
from .wavefront import obj_statements  # the very statements normalize_obj hands trimesh

#: Sizes of PLY property types.
_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip


def check_mesh_file(path: Path, where: str) -> bytes | None:
    """Raise :class:`SceneError` naming ``where`` and ``path`` if the file cannot be a valid mesh.

    Returns the bytes it checked (None for a format it has no checks for), so
    that a reader need not read the file again (:func:`read_plain_ply`).

    Parameters
    ----------
    path : Path
        A mesh file; its ending selects the checks (``.obj``, ``.ply``,
        ``.off``, ``.stl``; other formats only get the existence checks).
    where : str
        The key path for messages, e.g. ``objects[3].file``.
    """
    label = f"{where}: {echo(path, PATH_LIMIT)}"
    try:
        is_dir, exists, is_file = path.is_dir(), path.exists(), path.is_file()
    except OSError as exc:  # a name too long for the system, say: not the OSError's own line
        raise SceneError(f"{label}: cannot read mesh file: {exc.strerror or exc}") from None
    if is_dir:
        raise SceneError(f"{label}: is a directory, not a mesh file")
    if not exists:
        raise SceneError(f"{where}: mesh file {echo(path, PATH_LIMIT)} does not exist")
    if not is_file:
        raise SceneError(f"{label}: is not a regular file")
    check = {".obj": _check_obj, ".ply": _check_ply, ".off": _check_off, ".stl": _check_stl}.get(path.suffix.lower())
    if check is None:
        return None
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise SceneError(f"{label}: cannot read mesh file: {exc.strerror or exc}") from None
    if not data.strip():
        raise SceneError(f"{label}: the file is empty")
    problem = check(data)
    if problem:
        raise SceneError(f"{label}: {problem}")
    from .resources import check_geometry_memory

    # Before trimesh expands it: the file's own counts, priced like a glTF accessor's.
    check_geometry_memory(triangle_estimate(path.suffix.lower(), data), label)
    return data


def triangle_estimate(suffix: str, data: bytes) -> int:
    """About how many triangles a checked mesh file holds, from its counts (a polygon counts as one).

    Examples
    --------
    >>> triangle_estimate(".obj", b"v 0 0 0\\nf 1 2 3\\nf 1 2 3\\n")
    2
    """
    if suffix == ".obj":
        return data.count(b"\nf ") + data.count(b"\nf\t") + data.startswith((b"f ", b"f\t"))
    if suffix == ".ply":
        m = re.search(rb"^element\s+face\s+(\d+)", data[: data.find(b"end_header") + 1], re.MULTILINE)
        return int(m.group(1)) if m else 0
    if suffix == ".off":
        words = re.findall(rb"[^\s#]+", re.sub(rb"#[^\n]*", b"", data[:4096]))
        counts = words[1:3] if words and len(words[0]) <= 8 else []
        return int(counts[1]) if len(counts) == 2 and counts[1].isdigit() else 0
    if suffix == ".stl":
        if len(data) >= 84 and 84 + 50 * struct.unpack_from("<I", data, 80)[0] == len(data):
            return struct.unpack_from("<I", data, 80)[0]
        return data.count(b"facet")
    return 0


def _text(data: bytes, kind: str) -> str:
    if b"\x00" in data[:65536]:
        return f"not a text {kind} file (it holds NUL bytes)"
    return ""


def _check_obj(data: bytes) -> str:
    if problem := _text(data, "OBJ"):
        return problem
    text = data.decode("utf-8", errors="replace")
    vertices = faces = 0
    highest = (0, 0)  # the largest positive vertex index, and its line
    for number, fields in obj_statements(text):
        keyword = fields[0]
        if keyword == "v":
            if len(fields) < 4:
                return f"line {number}: a vertex needs 3 coordinates, got {len(fields) - 1} (is the file truncated?)"
            try:
                [float(x) for x in fields[1:4]]
            except ValueError:
                return f"line {number}: vertex coordinates are not numbers: {echo(repr(' '.join(fields[1:4])))}"
            vertices += 1
        elif keyword == "f":
            if len(fields) < 4:
                return (
                    f"line {number}: a face needs at least 3 vertices, got {len(fields) - 1} (is the file truncated?)"
                )
            for ref in fields[1:]:
                head = ref.split("/", 1)[0]
                try:
                    i = int(head)
                except ValueError:
                    return f"line {number}: face vertex {echo(repr(ref))} is not a vertex index"
                if i == 0:
                    return f"line {number}: face vertex index 0 (OBJ counts vertices from 1)"
                if i < 0 and vertices + i < 0:
                    return f"line {number}: relative vertex index {i}, but only {vertices} vertices come before it"
                if i > highest[0]:
                    highest = (i, number)
            faces += 1
    if not faces:
        return "no faces (f lines): not a mesh" if vertices else "no vertices or faces (v, f lines): not an OBJ mesh"
    if highest[0] > vertices:
        return f"line {highest[1]}: face vertex index {highest[0]}, but the file has {vertices} vertices"
    return ""


def _ply_header(data: bytes):
    """``(format, [(element, count, [(name, type or (count_type, item_type))])], body_offset)`` or a problem string."""
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        return "not a PLY file (no 'ply' ... 'end_header' header)"
    newline = data.find(b"\n", end)
    body = len(data) if newline < 0 else newline + 1
    fmt, elements = None, []
    for line in data[:end].decode("ascii", errors="replace").splitlines()[1:]:
        fields = line.split()
        if not fields or fields[0] in ("comment", "obj_info"):
            continue
        try:
            if fields[0] == "format":
                fmt = fields[1]
            elif fields[0] == "element":
                elements.append((fields[1], int(fields[2]), []))
            elif fields[0] == "property" and fields[1] == "list":
                elements[-1][2].append((fields[4], (_PLY_TYPES[fields[2]], _PLY_TYPES[fields[3]])))
            elif fields[0] == "property":
                elements[-1][2].append((fields[2], _PLY_TYPES[fields[1]]))
        except (IndexError, KeyError, ValueError):
            return f"unreadable PLY header line {echo(repr(line.strip()))}"
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        return f"unknown PLY format {echo(repr(fmt))}"
    if any(count < 0 for _, count, _ in elements):
        return "negative element count in the PLY header"
    return fmt, elements, body


_PLURAL = {"vertex": "vertices"}


def _declared(elements) -> str:
    names = [f"{count} {name if count == 1 else _PLURAL.get(name, name + 's')}" for name, count, _ in elements]
    return " and ".join(names) if len(names) == 2 else ", ".join(names)


def _mismatch(elements, expected: int, got: int, unit: str) -> str:
    return (
        f"the header declares {_declared(elements)} ({expected} {unit}), but the file has {got} {unit}: "
        "it is truncated, or the header's counts are wrong"
    )


def _check_ply(data: bytes) -> str:
    header = _ply_header(data)
    if isinstance(header, str):
        return header
    fmt, elements, body = header
    if fmt == "ascii":
        return _check_ply_ascii(data[body:], elements)
    # A view, not a slice: a copy of a scan's body was 100 MB of fresh memory.
    return _check_ply_binary(memoryview(data)[body:], elements, "<" if fmt == "binary_little_endian" else ">")


def _check_ply_ascii(body: bytes, elements) -> str:
    rows = [line.split() for line in body.decode("utf-8", errors="replace").splitlines()]
    rows = [r for r in rows if r]
    expected = sum(count for _, count, _ in elements)
    if len(rows) != expected:
        return _mismatch(elements, expected, len(rows), "rows")
    start = 0
    for name, count, props in elements:
        for k in range(count):
            row, at = rows[start + k], 0
            for _, kind in props:
                if isinstance(kind, tuple):
                    try:
                        at += 1 + int(row[at])
                    except (IndexError, ValueError):
                        at = -1
                        break
                else:
                    at += 1
            if at != len(row):
                return (
                    f"{name} {k} (row {start + k + 1} after the header) has {len(row)} values, which does not "
                    "fit the header's properties: are its vertex and face counts right?"
                )
        start += count
    return ""


def _check_ply_binary(body: bytes | memoryview, elements, order: str) -> str:
    offset = 0
    for name, count, props in elements:
        if not any(isinstance(kind, tuple) for _, kind in props):
            row = sum(np.dtype(kind).itemsize for _, kind in props)
            offset += row * count
            continue
        if len(props) != 1:
            return ""  # lists beside other properties: leave it to the reader
        offset, fewest = _walk_list(body, offset, count, *props[0][1], order)
        if name == "face" and fewest < 3:
            return (
                f"the header declares {_declared(elements)}, but then a face has {fewest} vertices: "
                "the header's counts are wrong, or the file is damaged"
            )
    if offset > len(body) or (offset < len(body) and bytes(body[offset:]).strip(b"\r\n\x00 ")):
        return (
            f"the header declares {_declared(elements)}, which do not fit the {len(body)} bytes of data "
            "after it: the file is truncated, or the header's counts are wrong"
        )
    return ""


def _walk_list(
    body: bytes | memoryview, offset: int, count: int, count_type: str, item_type: str, order: str
) -> tuple[int, int]:
    """After ``count`` rows of one list property: the end offset (past the data if short) and the shortest row.

    Rows of one length (all triangles, say) are checked at once; mixed ones are
    walked row by row.
    """
    c = np.dtype(count_type).newbyteorder(order)
    item = np.dtype(item_type).itemsize
    if count == 0:
        return offset, 3
    if offset + c.itemsize > len(body):
        return offset + count * c.itemsize, 3  # cannot even hold the counts
    n = int(np.frombuffer(body, c, 1, offset)[0])
    # Only a count the data could hold gets the all-rows-alike shortcut: a
    # negative or huge one is not a shape numpy can make, and fails below.
    if n >= 0 and offset + (c.itemsize + n * item) * count <= len(body):
        dtype = np.dtype([("n", c), ("i", np.dtype(item_type).newbyteorder(order), (n,))])
        rows = np.frombuffer(body, dtype, count, offset)
        if (rows["n"] == n).all():
            return offset + dtype.itemsize * count, n
    fewest = n
    for _ in range(count):
        if offset + c.itemsize > len(body):
            return len(body) + 1, fewest
        n = int(np.frombuffer(body, c, 1, offset)[0])
        fewest = min(fewest, n)
        if n < 0:  # no row has a negative length (and the walk would stop advancing)
            return offset, fewest
        offset += c.itemsize + n * item
    return offset, fewest


def _check_off(data: bytes) -> str:
    if problem := _text(data, "OFF"):
        return problem
    lines = []
    for line in data.decode("utf-8", errors="replace").splitlines():
        fields = line.split("#", 1)[0].split()
        if fields:
            lines.append(fields)
    if not lines:
        return "not an OFF file (it holds nothing but comments)"
    first = lines[0]
    if not re.fullmatch(r"[A-Z0-9]*OFF", first[0]):
        return "not an OFF file (it does not start with OFF)"
    counts = first[1:] or (lines[1] if len(lines) > 1 else [])
    try:
        n_vertices, n_faces = int(counts[0]), int(counts[1])
    except (IndexError, ValueError):
        return "no vertex and face counts after OFF"
    start = 1 if first[1:] else 2
    body = lines[start:]
    if len(body) < n_vertices + n_faces:
        return (
            f"the header declares {n_vertices} vertices and {n_faces} faces ({n_vertices + n_faces} rows), "
            f"but the file has {len(body)} rows: it is truncated, or the header's counts are wrong"
        )
    for k, row in enumerate(body[n_vertices : n_vertices + n_faces]):
        try:
            indices = [int(x) for x in row[1 : 1 + int(row[0])]]
        except ValueError:
            return f"face {k} is not a count followed by vertex indices"
        declared = int(row[0])
        if declared < 3:
            return f"face {k} declares {declared} vertices; a face needs at least 3"
        if len(indices) != declared:
            return f"face {k} declares {declared} vertices but lists {len(indices)} indices (truncated?)"
        bad = [i for i in indices if not 0 <= i < n_vertices]
        if bad:
            return f"face {k} refers to vertex {bad[0]}, but there are {n_vertices} vertices (counted from 0)"
    return ""


def _check_stl(data: bytes) -> str:
    if len(data) >= 84:
        (n,) = struct.unpack("<I", data[80:84])
        if len(data) == 84 + 50 * n:
            return ""  # binary, and its size agrees with its triangle count
    if data.lstrip()[:5].lower() == b"solid" and b"\x00" not in data[:65536]:
        return ""  # ASCII STL
    if len(data) < 84:
        return f"not an STL file ({len(data)} bytes, too short for a binary STL and not ASCII)"
    return (
        f"not an STL file, or a truncated binary STL: its header declares {n} triangles "
        f"({84 + 50 * n} bytes), but the file has {len(data)} bytes"
    )


#: Names trimesh's PLY reader takes a face's vertex indices from.
_PLY_INDEX_NAMES = ("vertex_indices", "vertex_index")


def read_plain_ply(data: bytes) -> tuple[np.ndarray, np.ndarray] | None:
    """A binary PLY of positions and triangles only, read with numpy: ``(vertices, faces)``, or None.

    What ``trimesh.load(..., process=False)`` gives for such a file (its
    reader column-stacks ``x, y, z`` and takes the face list as it is), without
    importing trimesh: its import pulls in ``scipy.spatial`` and others, about
    0.45 s of a process, and its parse of a 5 M-triangle scan another 0.3 s
    (``docs/performance.md``, "Big meshes"). Only the plainest layout is read
    here, the one scanners and exporters write without normals, colours or
    texture coordinates: a binary header with one ``vertex`` element of exactly
    the scalar properties ``x``, ``y``, ``z``, then one ``face`` element of one
    list property ``vertex_indices`` (or ``vertex_index``) whose rows all hold
    3 indices. Anything else (ASCII, other elements or properties, polygons, no
    faces) is None, and trimesh reads the file. Call it on bytes that
    :func:`check_mesh_file` has passed: the counts fit the data.

    Returns
    -------
    vertices : (V, 3) float64
    faces : (F, 3) int32 or int64
        Indices as the file holds them (the loader checks their range), in
        int32 where they fit it (:func:`_face_indices`).
    """
    header = _ply_header(data)
    if isinstance(header, str):
        return None
    fmt, elements, body = header
    if fmt == "ascii" or [name for name, _, _ in elements] != ["vertex", "face"]:
        return None
    (_, n_vertices, vertex_props), (_, n_faces, face_props) = elements
    if sorted(name for name, _ in vertex_props) != ["x", "y", "z"] or any(
        isinstance(kind, tuple) for _, kind in vertex_props
    ):
        return None
    if len(face_props) != 1 or face_props[0][0] not in _PLY_INDEX_NAMES or not isinstance(face_props[0][1], tuple):
        return None
    if n_vertices == 0 or n_faces == 0:
        return None  # trimesh's answer to an empty mesh (and the loader's message) is the reference
    order = "<" if fmt == "binary_little_endian" else ">"
    vertex = np.dtype([(name, np.dtype(kind).newbyteorder(order)) for name, kind in vertex_props])
    count_type, item_type = (np.dtype(kind).newbyteorder(order) for kind in face_props[0][1])
    face = np.dtype([("n", count_type), ("i", item_type, (3,))])
    end = body + vertex.itemsize * n_vertices
    if end + face.itemsize * n_faces > len(data):
        return None  # not all rows hold 3 indices (check_mesh_file found the data fits its counts)
    rows = np.frombuffer(data, vertex, n_vertices, body)
    faces = np.frombuffer(data, face, n_faces, end)
    if not (faces["n"] == 3).all():
        return None
    vertices = np.empty((n_vertices, 3))
    for k, name in enumerate("xyz"):
        vertices[:, k] = rows[name]
    return vertices, _face_indices(faces["i"], n_vertices)


def _face_indices(index: np.ndarray, n_vertices: int) -> np.ndarray:
    """A PLY's face indices, (F, 3), as int32 where every value does and the mesh's index arrays fit it, else int64.

    Int32 is what the file usually holds, half the memory of int64 (63 MB at
    5 M faces) for every index array made from it (``triangles.index_array``).
    An unsigned 32-bit file's values from 2^31 up would wrap to negatives in
    int32; such a file (out of range for any mesh with fewer vertices) keeps
    int64, so that the range check names the values the file holds.
    """
    from .triangles import int32_indices_fit

    fits = int32_indices_fit(n_vertices, index.shape[0])
    kind, size = index.dtype.kind, index.dtype.itemsize
    if fits and (size < 4 or (kind == "i" and size == 4)):
        return index.astype(np.int32)
    if fits and kind == "u" and size == 4:
        narrow = index.astype(np.int32)
        if narrow.min() >= 0:
            return narrow
    return index.astype(np.int64)
