"""Loading triangle meshes from files with trimesh, validated by :mod:`raycaster.triangles`.

Everything is checked here, before any array reaches Embree: a NaN vertex or an
out-of-range index inside the BVH builder would give garbage or a crash, never
a message naming the file.
"""

from __future__ import annotations

import io
from functools import partial
from pathlib import Path

import numpy as np

from .errors import SceneError
from .meshcheck import check_mesh_file, read_plain_ply
from .shapes import TriangleSet
from .transform import transform_normals, transform_points
from .triangles import (
    _checked_triangles,
    assemble_triangles,
    loading_triangles,
    orient_to_normals,
    smooth_normals_of_parts,
    speculate_edge_order,
)

_EYE = np.eye(4)

#: File endings trimesh loads that we accept for ``shape = "mesh"``.
MESH_SUFFIXES = (".obj", ".ply", ".stl", ".off", ".gltf", ".glb")


def _obj_text(path: Path, where: str):
    """The OBJ's own MTL materials, and the text trimesh reads instead of the file.

    trimesh rounds MTL colours to uint8 and turns a colour line with a trailing
    comment into 0.4 grey, so :mod:`raycaster.wavefront` reads the values and trimesh
    only says which faces use which material (:meth:`ObjMaterials.for_trimesh`).

    Returns
    -------
    tokens : dict of str to MtlEntry or None
        What each material name trimesh reports stands for.
    text : str
        The OBJ text for trimesh.
    """
    from .wavefront import normalize_obj, read_obj_materials

    try:
        text = normalize_obj(path.read_bytes().decode("utf-8", errors="replace"))
    except OSError as exc:
        raise SceneError(f"{where}: cannot read mesh file {path}: {exc.strerror or exc}") from None
    materials = read_obj_materials(path, text, where)
    text, _, tokens = materials.for_trimesh(text)
    return tokens, text


def _obj_resolver_for(path: Path, names: list[str]):
    """A trimesh resolver that answers any MTL name with an MTL naming ``names`` (and nothing else)."""
    import trimesh

    mtl = "".join(f"newmtl {name}\n" for name in names).encode()

    class _NamesOnly(trimesh.resolvers.FilePathResolver):
        def get(self, name):
            return mtl

    return _NamesOnly(str(path))


def _ascii_stl_renamed(path: Path, where: str) -> bytes | None:
    """An ASCII STL with each ``solid`` renamed ``s0``, ``s1``, ...; None for a binary STL.

    trimesh makes one mesh per solid and gives each a unique name by trying
    ``name_1``, ``name_2``, ... in turn: quadratic when many solids share a name
    (4,000 solids named ``a`` took 3.4 s, twice that many four times as long).
    The names are not used here.
    """
    import re
    import struct

    try:
        data = path.read_bytes()
    except OSError as exc:
        raise SceneError(f"{where}: cannot read mesh file {path}: {exc.strerror or exc}") from None
    if len(data) >= 84 and 84 + 50 * struct.unpack_from("<I", data, 80)[0] == len(data):
        return None  # binary: its size is exactly what its count says
    if not data.lstrip()[:5].lower() == b"solid" or b"\x00" in data[:65536]:
        return None  # not text: a binary STL, perhaps damaged, whose header starts with "solid"
    number = iter(range(len(data)))
    return re.sub(rb"(?im)^([ \t]*solid)(?=[ \t\r\n]|$)[^\n]*", lambda m: m.group(1) + b" s%d" % next(number), data)


def _geometry_parts(path: Path, where: str, plain: tuple | None = None):
    """Yield ``(vertices, faces, normals, material, uv)`` per geometry, in world space of the file.

    ``normals`` and ``material`` are None where the file has none.

    ``uv``: (V, 2) texture coordinates per vertex, where the file has them
    (trimesh splits an OBJ's vertices at texture seams, one per ``v/vt`` pair).

    ``plain``: ``(vertices, faces)`` of a plain binary PLY (positions and
    triangles only), read already with numpy (:func:`~raycaster.meshcheck.read_plain_ply`),
    the same arrays trimesh gives; then trimesh is not imported.
    """
    if plain is not None:
        yield plain[0], plain[1], None, None, None
        return
    import trimesh

    from .textures import TextureCache

    obj_materials, sources, file_type, resolvers = None, [str(path)], None, [None]
    if path.suffix.lower() == ".obj":
        from .wavefront import obj_batches

        # trimesh reads the text rewritten into the form it parses correctly,
        # in batches of material groups when there are many (obj_batches).
        obj_materials, text = _obj_text(path, where)
        batches = obj_batches(text)
        # Each batch's MTL names its own groups only: one naming all would be parsed once per batch.
        sources, file_type = [io.BytesIO(batch.encode()) for batch, _ in batches], "obj"
        resolvers = [_obj_resolver_for(path, names) for _, names in batches]
    elif path.suffix.lower() == ".stl":
        renamed = _ascii_stl_renamed(path, where)
        if renamed is not None:
            sources, file_type = [io.BytesIO(renamed)], "stl"
    cache: dict = {}  # one Material per MTL entry, however many groups use it
    textures = TextureCache()  # one decoded image per file, however many entries name it
    for source, resolver in zip(sources, resolvers, strict=True):
        try:
            loaded = trimesh.load(source, file_type=file_type, force="scene", process=False, resolver=resolver)
        except Exception as exc:  # trimesh raises many types for a broken file
            raise SceneError(f"{where}: cannot read mesh file {path}: {exc}".rstrip(": ")) from None
        yield from _loaded_parts(loaded, obj_materials, cache, textures)


def _loaded_parts(loaded, obj_materials, cache: dict, textures=None):
    """:func:`_geometry_parts` for one scene trimesh loaded."""
    import trimesh

    for node in loaded.graph.nodes_geometry:
        matrix, geom_name = loaded.graph[node]
        geom = loaded.geometry[geom_name]
        if not isinstance(geom, trimesh.Trimesh):
            continue  # point clouds and paths have no faces to render
        vertices = np.asarray(geom.vertices, dtype=np.float64)
        faces = np.asarray(geom.faces, dtype=np.int64)
        normals = None
        if "vertex_normals" in geom._cache.cache:  # only what the file itself gave
            normals = np.asarray(geom._cache.cache["vertex_normals"], dtype=np.float64)
        matrix = np.asarray(matrix, dtype=np.float64)
        # Exactly the identity (as trimesh gives every OBJ group) skips allclose: 60 us each, over 20,000 groups.
        if not (np.array_equal(matrix, _EYE) or np.allclose(matrix, _EYE)):
            vertices = transform_points(matrix, vertices)
            if normals is not None:
                normals = transform_normals(matrix, normals)
        uv = getattr(geom.visual, "uv", None)
        if uv is not None:
            uv = np.asarray(uv, dtype=np.float64)
            if uv.shape != (vertices.shape[0], 2) or not np.isfinite(uv).all():
                uv = None  # trimesh could not pair every vertex with one: the mesh has none
        material = None
        if obj_materials is not None:
            name = getattr(getattr(geom.visual, "material", None), "name", None)
            entry = obj_materials.get(name)
            if entry is not None:
                # Made once per entry, not once per group; its textures are decoded
                # only for faces with UVs, as nothing else can look a texel up.
                key = (entry.name, uv is not None)
                if key not in cache:
                    cache[key] = entry.material(textures if uv is not None else None)
                material = cache[key]
        yield vertices, faces, normals, material, uv


def load_mesh(path: Path, *, normals: str = "auto", where: str = "mesh") -> TriangleSet:
    """Load a mesh file into one :class:`TriangleSet` in the file's world space.

    Parameters
    ----------
    path : Path
        OBJ, PLY, STL, OFF, glTF or GLB.
    normals : {"auto", "smooth", "flat"}
        ``auto`` keeps the file's vertex normals where it has them and otherwise
        computes crease-preserving smooth normals; ``smooth`` always computes them.
    where : str
        Key path for messages, e.g. ``objects[3].file``.
    """
    # A float64 file can hold coordinates near 1e308, whose products overflow:
    # numpy's warning would be printed ahead of the one-line error that such a
    # mesh gets anyway (parser._check_reach: nothing beyond 1e12 is rendered).
    with np.errstate(over="ignore", invalid="ignore"):
        return _load_mesh(Path(path), normals, where)


def _load_mesh(path: Path, normals: str, where: str) -> TriangleSet:
    label = f"{where}: {path}"
    data = check_mesh_file(path, where)  # counts, indices, truncation: before trimesh guesses
    # The bytes just checked, parsed by numpy instead of trimesh if the PLY is plain.
    plain = read_plain_ply(data) if data is not None and path.suffix.lower() == ".ply" else None
    del data
    if not path.is_file():
        raise SceneError(f"{where}: mesh file {path} does not exist")
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise SceneError(
            f"{where}: {path}: {path.suffix or 'no suffix'} is not a mesh format ({', '.join(MESH_SUFFIXES)})"
        )
    if path.suffix.lower() in (".gltf", ".glb"):
        from .gltf import load_gltf_mesh

        return load_gltf_mesh(path, normals=normals, where=where)
    parts, grouped, orders = [], [], []
    for vertices, faces, file_normals, material, uv in _geometry_parts(path, where, plain):
        # A large plain PLY (one part, whose normals are computed): its half-edges are
        # sorted for the normals on the worker thread while the checks run here.
        ahead: list = []
        computes = normals == "smooth" or (normals == "auto" and not _fits(file_normals, vertices))
        sort_ahead = plain is not None and computes and faces.shape[0] >= BACKGROUND_NORMALS_FROM
        keep, ids = _checked_triangles(
            vertices, faces, label, grouped=partial(_sort_ahead, ahead, faces) if sort_ahead else None
        )
        grouped.append(ids)
        all_kept = bool(keep.all())
        if not all_kept:  # a clean file keeps every face: no 0.1-0.5 s copy of 5 M of them
            faces = faces[keep]
        orders.append(partial(ahead[0], None if all_kept else keep) if ahead and ahead[0] else None)
        # Per corner, taken before the normals may merge vertices across a seam.
        corner_uv = None if uv is None else uv[faces]
        if normals == "flat":
            n = np.zeros_like(vertices)
        elif normals == "auto" and _fits(file_normals, vertices):
            n = file_normals
            # Shaded by the file's normals, as in a mesh viewer, whatever the winding (docs/shading.md).
            faces = orient_to_normals(vertices, faces, n)
        else:
            n = None  # computed below, over every such part at once
        parts.append((vertices, faces, n, material, corner_uv))
    computed = [i for i, part in enumerate(parts) if part[2] is None]
    # A single part's half-edge order, if sorted ahead (only then: several parts are smoothed as one).
    order = orders[computed[0]] if len(computed) == 1 else None
    if computed and len(computed) == len(parts) and _in_background(parts):
        if sum(part[1].shape[0] for part in parts) == 0:
            raise SceneError(f"{where}: mesh file {path} has no triangles")
        return loading_triangles(parts, grouped, order)
    smoothed = (
        smooth_normals_of_parts([parts[i][:2] for i in computed], positions=[grouped[i] for i in computed], order=order)
        if computed
        else []
    )
    for i, (vertices, faces, n) in zip(computed, smoothed, strict=True):
        parts[i] = (vertices, faces, n, parts[i][3], parts[i][4])
    if sum(part[1].shape[0] for part in parts) == 0:
        raise SceneError(f"{where}: mesh file {path} has no triangles")
    return assemble_triangles(parts, flat=normals == "flat")


def _sort_ahead(out: list, faces: np.ndarray, ids: np.ndarray) -> None:
    out.append(speculate_edge_order(faces, ids))


def _fits(file_normals: np.ndarray | None, vertices: np.ndarray) -> bool:
    """Whether the file gave a normal per vertex (``normals = "auto"`` then keeps them)."""
    return file_normals is not None and file_normals.shape == vertices.shape


#: From this many triangles up, a mesh's smooth normals are computed on a worker
#: thread while the renderer builds its BVH (:class:`~raycaster.triangles.LoadingTriangleSet`);
#: below it they take under 0.05 s, and the load waits for them.
BACKGROUND_NORMALS_FROM = 200_000


def _in_background(parts: list) -> bool:
    """Whether the smooth normals of ``parts`` may be left to the worker thread.

    Only on the compiled path (the wait is then short, and numba's kernels let
    go of the GIL), for a large mesh, and when every vertex is used by a face:
    then the vertices before the split have the box of those after it, which
    the BVH and the bounds read meanwhile (:meth:`~raycaster.shapes.TriangleSet.positions`).
    """
    from . import kernels

    if sum(part[1].shape[0] for part in parts) < BACKGROUND_NORMALS_FROM or kernels.get() is None:
        return False
    for vertices, faces, *_ in parts:
        used = np.zeros(vertices.shape[0], bool)
        used[faces] = True
        if not used.all():
            return False
    return True


def referenced_files(path: Path):
    """The files a mesh file is made of: itself, an OBJ's MTL files and their textures, a glTF's buffers and images.

    What an output must never replace (:func:`raycaster.film.refuse_inputs`).
    Read only when an output by that name exists; a file that cannot be read
    names nothing more.
    """
    from urllib.parse import unquote

    path = Path(path)
    yield path
    suffix = path.suffix.lower()
    try:
        if suffix == ".obj":
            from .wavefront import mtllib_names

            text = path.read_bytes().decode("utf-8", errors="replace")
            for spec in mtllib_names(text):
                for mtl in [path.parent / spec, *(path.parent / part for part in spec.split())]:
                    yield mtl
                    try:
                        lines = mtl.read_bytes().decode("utf-8", errors="replace").splitlines()
                    except (OSError, ValueError):
                        continue
                    for line in lines:
                        words = line.split("#", 1)[0].split()
                        if len(words) > 1 and words[0].lower().startswith(("map_", "bump", "disp", "decal", "refl")):
                            yield mtl.parent / words[-1]
        elif suffix in (".gltf", ".glb"):
            from .gltf import read_gltf

            doc = read_gltf(path).doc
            for key in ("buffers", "images"):
                items = doc.get(key, [])
                for item in items if isinstance(items, list) else []:
                    uri = item.get("uri") if isinstance(item, dict) else None
                    if isinstance(uri, str) and not uri.startswith("data:") and "://" not in uri:
                        yield path.parent / unquote(uri)
    except (OSError, SceneError):
        return
