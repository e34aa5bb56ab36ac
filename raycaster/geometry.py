"""What a render needs from a scene, split by what it costs to make.

A render needs two kinds of thing from its :class:`~raycaster.scene.Scene`:

- **geometry**: each object's triangles, their per-triangle arrays (world
  normals at the corners, flat and curved flags, material ids) and the BVH.
  Expensive (seconds for a scanned mesh), so built once per shape and kept;
- **frame state**: the camera, the lights, the materials' coefficients and the
  image settings. Cheap, so read afresh from the scene at every render.

:class:`SceneCache` keeps the first with the scene (``scene._render_cache``),
keyed by what each piece was made from, as Mitsuba 3's
``SceneParameters.update()`` rebuilds only what changed. Every render works out
the keys again from the scene as it is now, so a plain assignment
(``scene.materials["m"].shininess = 60``, ``scene.lights.append(...)``,
``scene.camera.eye = ...``, ``obj.transform = ...``, a new shape) can never
give a stale image, and an edit that does not touch geometry never rebuilds a
BVH. Mesh arrays are made read-only when first used, so that an in-place write
to one (which no key could see) fails loudly instead.

:func:`prepare` returns a :class:`PreparedScene`: the cached geometry together
with this render's frame state.
"""

from __future__ import annotations

import dataclasses
import math
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from .accel import Accelerator
from .accel.embreex import box_bounds
from .errors import SceneError
from .film import FilmMemory
from .lights import Light
from .materials import Material
from .options import RenderOptions, resolve
from .scene import Scene, SceneObject, object_tolerance
from .shapes import CURVED, Mesh, Shape, TriangleSet
from .textures import FILTER_CHOICES, has_maps
from .transform import transform_normals, transform_points
from .triangles import LoadingTriangleSet, _corner_uv


@dataclass
class PreparedScene:
    """A scene's geometry for one resolution, with this render's frame state.

    Made by :func:`prepare` (every render makes one, from the scene's cache);
    the arrays of the geometry part are shared with the cache and must not be
    written.

    Attributes
    ----------
    scene : Scene
    width, height : int
    origin : (3,) float64
        The eye: every array below is relative to it (see :mod:`raycaster.accel`).
    accel : Accelerator
    offsets : (n_objects + 1,) int64
        Global index of each object's first triangle.
    vertex_normals : (V, 3) float32
        World-space unit normal of each row of ``vertices``: a triangle's corner
        normals are ``vertex_normals[faces[g]]``.
    flat : (F,) bool
        Triangles shaded with their geometric normal.
    curved : (F,) bool
        Triangles that approximate a quadric and are refined onto it.
    material : (F,) int32
        Index into the material tables.
    rho_a, rho_d, rho_s : (K, 3) float64
    alpha : (K,) float64
    materials : list of Material
    lights : list of Light
        Moved into the camera-relative frame.
    triangle_counts : list of int
        Per object, after tessellation.
    inverse : list of (4, 4) float64
        Per object, the inverse of its transform (refinement works in object space).
    vertices : (V, 3) float64
        Every object's object-space vertices, end to end.
    faces : (F, 3) int32
        Rows of ``vertices`` (and ``vertex_normals``) at each triangle's corners
        (a mirrored object's winding reversed).
    placement : (n_objects, 3, 4) float64
        Per object, its transform ``[A | t]`` with ``t`` relative to ``origin``:
        where the hit's triangle is met again in float64
        (``kernels_numba.exact_hit``).
    options : RenderOptions
    uv : (F, 3, 2) float64
        Texture coordinates at each triangle's corners, in the order of
        ``faces`` ((0, 0) for a triangle without); (0, 3, 2) when no object has any.
    textured : bool
        Some material has a texture map: the render then takes the paths that
        carry the UV to the shading (:mod:`raycaster.textures`); otherwise no
        step of it looks at a texture.
    texture_filter : {"auto", "bilinear", "nearest"}
        ``[image] texture_filter``.
    """

    scene: Scene
    width: int
    height: int
    origin: np.ndarray
    accel: Accelerator
    offsets: np.ndarray
    vertex_normals: np.ndarray
    flat: np.ndarray
    curved: np.ndarray
    material: np.ndarray
    rho_a: np.ndarray
    rho_d: np.ndarray
    rho_s: np.ndarray
    alpha: np.ndarray
    materials: list[Material]
    lights: list[Light]
    triangle_counts: list[int] = field(default_factory=list)
    inverse: list[np.ndarray] = field(default_factory=list)
    any_curved: bool = False
    vertices: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    faces: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.int32))
    placement: np.ndarray = field(default_factory=lambda: np.zeros((0, 3, 4)))
    options: RenderOptions = field(default_factory=RenderOptions)
    uv: np.ndarray = field(default_factory=lambda: np.zeros((0, 3, 2)))
    textured: bool = False
    texture_filter: str = "auto"

    @property
    def triangle_count(self) -> int:
        return int(self.offsets[-1])


def _freeze(a: np.ndarray | None) -> None:
    """Make a mesh array read-only: an in-place write would otherwise go unseen by the cache."""
    if isinstance(a, np.ndarray) and a.flags.writeable:
        a.flags.writeable = False


def shape_key(shape: Shape) -> tuple:
    """What a shape's triangles are made from, as a hashable key.

    A primitive is its parameters (a changed radius is a new key, an equal one
    parsed again the same key). A mesh is the
    identity of its arrays, which are made read-only here: assigning new arrays
    (or a new :class:`~raycaster.shapes.TriangleSet`) is a new key, and an
    in-place write raises instead of going unseen.
    """
    if isinstance(shape, Mesh):
        tris = shape.triangles
        if tris is None:
            return ("mesh", id(shape), None)
        token = tris.cache_token() if isinstance(tris, LoadingTriangleSet) else None
        if token is not None:
            # Still computing its normals, or holding what it computed: keyed without waiting for them.
            others = (tris.part, tris.face_material, tris.uv)
            for a in others:
                _freeze(a)
            return ("mesh", id(shape), id(tris), token, *(id(a) for a in others), bool(tris.flat))
        arrays = (tris.vertices, tris.faces, tris.normals, tris.part, tris.face_material, tris.uv)
        for a in arrays:
            _freeze(a)
        return ("mesh", id(shape), id(tris), *(id(a) for a in arrays), bool(tris.flat))
    if dataclasses.is_dataclass(shape):
        values = []
        for f in dataclasses.fields(shape):
            value = getattr(shape, f.name)
            if isinstance(value, np.ndarray):
                value = (value.dtype.str, value.shape, value.tobytes())
            values.append((f.name, value))
        # A primitive is wholly its parameters: the same sphere parsed again (a
        # sequence re-parses its scene per frame, raycaster.edits) is the same key,
        # so its tessellation and BVH are kept.
        return (type(shape).__name__, *values)
    return (type(shape).__name__, id(shape))


@dataclass
class _Tessellation:
    shape: Shape  # kept alive, so that a mesh's id in the key stays this shape's
    triangles: TriangleSet
    _fits: bool | None = None

    @property
    def fits_float32(self) -> bool:
        """Whether the triangles keep their shape in float32 about their box centre (:func:`fits_float32`)."""
        if self._fits is None:
            self._fits = fits_float32(self.triangles)
        return self._fits


def fits_float32(tris: TriangleSet) -> bool:
    """Whether a shape's BVH can hold it in its own frame: float32 about its box centre keeps its triangles.

    The embree backend builds each shape's BVH in float32 about the centre of
    its box, so float32's spacing at the box's far corner must stay well below
    the size of a triangle (a few hundredths of the median edge, sampled), or a
    triangle would collapse or move by a visible part of itself. That fails only
    for a shape whose extent dwarfs its detail, such as a stray vertex at 1e30:
    ``auto`` then takes the embreex backend, whose BVH is in the eye's frame and
    keeps what is near the eye precise.
    """
    tris = tris.positions()  # the same triangles (a mesh computing its normals: without waiting)
    v = tris.vertices
    if len(v) == 0 or len(tris.faces) == 0:
        return True
    with np.errstate(over="ignore", invalid="ignore"):
        lo, hi = box_bounds(v)
        half = float(np.max(0.5 * hi - 0.5 * lo))
        if not (np.isfinite(half) and half < 1e30):
            return False
        sample = tris.faces[:: max(1, len(tris.faces) // 10000)]
        edges = np.linalg.norm(v[sample[:, 1]] - v[sample[:, 0]], axis=1)
    edges = edges[edges > 0]
    if len(edges) == 0:
        return True
    return half * 2.0**-23 < 0.01 * float(np.median(edges))


@dataclass
class _Geometry:
    """The per-triangle arrays and the BVH of every object, as one flattened set."""

    key: tuple
    accel_key: tuple
    accel: Accelerator
    offsets: np.ndarray
    vertex_normals: np.ndarray
    flat: np.ndarray
    curved: np.ndarray
    material: np.ndarray
    #: Where each material-table entry comes from: a name in ``scene.materials``
    #: (read afresh at every render), or a mesh's own :class:`Material`.
    material_slots: list
    counts: list[int]
    inverse: list[np.ndarray]
    triangles: list[TriangleSet]
    any_curved: bool
    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray


def choose_backend(options: RenderOptions, tessellations: list[_Tessellation] | None = None) -> str:
    """``"embree"`` or ``"embreex"``: the accelerator ``options.backend`` asks for, or ``auto``'s choice.

    ``auto`` takes the C API backend when the Embree library and numba are
    there and the compiled path is on, and every shape of ``tessellations``
    :func:`fits_float32`; else embreex's. Asking for ``embree`` where it cannot
    run is an error that says why.
    """
    if options.backend == "embreex":
        return "embreex"
    if options.backend == "auto" and tessellations and not all(t.fits_float32 for t in tessellations):
        return "embreex"
    from . import kernels

    reason = "the compiled path is off (numba absent, or turned off)" if kernels.get(options) is None else None
    if reason is None:
        from .accel import embree

        reason = embree.unavailable_reason()
    if reason is None:
        return "embree"
    if options.backend == "embree":
        raise SceneError(f"backend: embree cannot run here: {reason}")
    return "embreex"


class SceneCache:
    """The geometry of one scene, kept between renders and rebuilt only where it changed.

    ``counts`` tallies the work done (``"tessellate"``; ``"geometry"``: the
    flattened per-triangle arrays; ``"bvh"``: BVH builds, one per shape on the
    ``embree`` backend, one per flattened scene on ``embreex``; ``"place"``:
    top-level commits of the ``embree`` backend), so that tests and benchmarks
    can check that an edit rebuilt nothing it did not touch.
    """

    def __init__(self) -> None:
        self._tessellations: dict[tuple, _Tessellation] = {}
        self._geometry: _Geometry | None = None
        self._shapes: dict[tuple, object] = {}  # tessellation key, robust, quality -> accel.embree.ShapeBVH
        self._top = None  # accel.embree.EmbreeAccelerator
        self._top_key: tuple | None = None
        self.counts: Counter = Counter()
        #: The last frame's memory, for the next render (:class:`raycaster.film.FilmMemory`).
        self.film = FilmMemory()

    def _tessellate(self, scene: Scene, obj: SceneObject, width: int, height: int) -> tuple[tuple, _Tessellation]:
        skey = shape_key(obj.shape)
        # A mesh's triangles do not depend on the view; a primitive's do, through
        # the tolerance (the camera-dependent tessellation the issue allows per frame).
        tol = None if isinstance(obj.shape, Mesh) else object_tolerance(scene, obj, width, height)
        key = (skey, tol)
        hit = self._tessellations.get(key)
        # No identity check: a primitive's key is its parameters (an equal one
        # re-parsed is the same triangles), and a mesh's key holds the id of a
        # shape the entry keeps alive, so that id cannot be reused meanwhile.
        if hit is None:
            self.counts["tessellate"] += 1
            hit = _Tessellation(obj.shape, obj.shape.tessellate(tol if tol is not None else math.inf))
            self._tessellations[key] = hit
        return key, hit

    def prepare(self, scene: Scene, width: int, height: int, options: RenderOptions) -> PreparedScene:
        """The geometry for this view (from the cache where it still holds) and the frame state."""
        cam = scene.camera
        cam.basis()  # raises SceneError on a degenerate camera, before any work
        cam.window_for(width, height)
        origin = np.asarray(cam.eye, np.float64).copy() if options.recenter else np.zeros(3)

        tess_keys, tessellations = [], []
        for obj in scene.objects:
            k, tess = self._tessellate(scene, obj, width, height)
            tess_keys.append(k)
            tessellations.append(tess)
        tris_list = [t.triangles for t in tessellations]
        # Forget tessellations no object uses any more (a sweep over tolerances
        # would otherwise keep every one).
        live = set(tess_keys)
        for k in [k for k in self._tessellations if k not in live]:
            del self._tessellations[k]

        backend = choose_backend(options, tessellations)
        # The embreex backend flattens every object into one BVH in the eye's
        # frame and reverses a mirrored object's winding; the embree backend
        # keeps each shape as it is and places it by an instance.
        flattened = backend == "embreex"
        # What the BVH is made from (the triangles and where they are), and what
        # only the per-triangle tables are (materials, normal modes): a material
        # or normals edit rebuilds the tables but never the BVH.
        placed = tuple((tk, obj.transform.tobytes()) for tk, obj in zip(tess_keys, scene.objects, strict=True))
        tables = (tuple(scene.materials), tuple((o.normals, o.material, o.uses_exact_surface) for o in scene.objects))
        key = (placed, tables)
        # The embree backend's BVHs first: they need only the triangles' positions,
        # so that a mesh's normals, still being computed (triangles.LoadingTriangleSet),
        # finish while they build; the per-triangle arrays below wait for them.
        placed_accel = None if flattened else self._place(scene, tess_keys, tris_list, origin, options)
        geom = self._geometry
        if geom is None or geom.key != key:
            old = geom
            geom = self._flatten(scene, tris_list, key)
            if old is not None:
                geom.accel, geom.accel_key = old.accel, old.accel_key
        if flattened:
            accel_key = ("embreex", placed, origin.tobytes(), options.robust)
            if geom.accel is None or geom.accel_key != accel_key:
                self.counts["bvh"] += 1
                geom.accel = _build_accel(scene, geom, origin, options)
                geom.accel_key = accel_key
        else:
            geom.accel = placed_accel
            geom.accel_key = ("embree",)
        self._geometry = geom

        materials = [scene.materials[s] if isinstance(s, str) else s for s in geom.material_slots]
        texture_filter = getattr(scene.image, "texture_filter", "auto")
        if texture_filter not in FILTER_CHOICES:
            raise SceneError(
                f"image.texture_filter: expected one of {', '.join(FILTER_CHOICES)}, got {texture_filter!r}"
            )
        placement = np.array([o.transform[:3] for o in scene.objects], np.float64).reshape(-1, 3, 4)
        placement[:, :, 3] -= origin
        return PreparedScene(
            scene=scene,
            width=width,
            height=height,
            origin=origin,
            accel=geom.accel,
            offsets=geom.offsets,
            vertex_normals=geom.vertex_normals,
            flat=geom.flat,
            curved=geom.curved,
            material=geom.material,
            rho_a=np.array([m.ambient for m in materials], np.float64).reshape(-1, 3),
            rho_d=np.array([m.diffuse for m in materials], np.float64).reshape(-1, 3),
            rho_s=np.array([m.specular for m in materials], np.float64).reshape(-1, 3),
            alpha=np.array([m.shininess for m in materials], np.float64),
            materials=materials,
            lights=[light.translated(-origin) for light in scene.lights],
            triangle_counts=geom.counts,
            inverse=geom.inverse,
            any_curved=geom.any_curved,
            vertices=geom.vertices,
            faces=geom.faces,
            placement=placement,
            options=options,
            uv=geom.uv,
            textured=any(has_maps(m) for m in materials),
            texture_filter=texture_filter,
        )

    def _place(self, scene, tess_keys, tris_list, origin, options):
        """The embree backend's top level, each object's shape BVH (built once) placed in the eye's frame."""
        from .accel import embree

        shapes, live = [], set()
        for tk, tris in zip(tess_keys, tris_list, strict=True):
            # Where the triangles are is all a BVH needs: a mesh still computing
            # its normals gives it the vertices before the split (the same
            # triangles, in the same order), and the normals finish meanwhile.
            tris = tris.positions()
            quality = embree.build_quality(options.build_quality, int(tris.faces.shape[0]))
            skey = (tk, options.robust, quality)
            live.add(skey)
            shape = self._shapes.get(skey)
            if shape is None:
                self.counts["bvh"] += 1
                shape = embree.ShapeBVH(tris, robust=options.robust, quality=quality)
                self._shapes[skey] = shape
            shapes.append(shape)
        for k in [k for k in self._shapes if k not in live]:
            del self._shapes[k]
        if self._top is None or self._top.robust != options.robust:
            self._top, self._top_key = embree.EmbreeAccelerator(robust=options.robust), None
        top_key = (tuple(id(s) for s in shapes), tuple(o.transform.tobytes() for o in scene.objects), origin.tobytes())
        if top_key != self._top_key:
            self.counts["place"] += 1
            self._top.place(shapes, [o.transform for o in scene.objects], origin)
            self._top_key = top_key
        return self._top

    def _flatten(self, scene: Scene, tris_list: list[TriangleSet], key: tuple) -> _Geometry:
        """The per-triangle arrays of every object, in world space, end to end.

        A mirrored object's faces are reversed (:func:`_world_faces`), as the
        embreex backend's BVH holds them; the embree backend's instanced BVH
        keeps the shape's own order, whose hits are met again in float64 on
        these faces (``kernels_numba.exact_hit``), so both shade alike.
        """
        self.counts["geometry"] += 1
        slots: list = list(scene.materials)
        index = {name: i for i, name in enumerate(scene.materials)}
        normals, flat, curved, mat_ids, vertices, faces_all, uvs = [], [], [], [], [], [], []
        vertex_base = 0
        offsets, counts, inverse = [0], [], []
        default_index: int | None = None
        for obj, tris in zip(scene.objects, tris_list, strict=True):
            faces = _world_faces(obj, tris)
            uvs.append(tris.uv if tris.uv is None or faces is tris.faces else tris.uv[:, [0, 2, 1]])
            vertices.append(tris.vertices)
            faces_all.append(faces + vertex_base if vertex_base else faces)
            vertex_base += len(tris.vertices)
            normals.append(_world_normals(obj.transform, tris.normals))
            f = faces.shape[0]
            flat.append(np.full(f, obj.normals == "flat" or tris.flat))
            curved.append((tris.part == CURVED) & obj.uses_exact_surface)
            if obj.material is None and tris.face_material is not None and tris.materials:
                base = len(slots)
                slots.extend(tris.materials)
                mat_ids.append(base + tris.face_material.astype(np.int32))
            else:
                if obj.material is None:
                    # Objects without a material share one copy of the default grey.
                    if default_index is None:
                        default_index = len(slots)
                        slots.append(scene.material_of(obj))
                    mid = default_index
                else:
                    scene.material_of(obj)  # raises SceneError naming the object if undefined
                    mid = index[obj.material]
                mat_ids.append(np.full(f, mid, np.int32))
            offsets.append(offsets[-1] + f)
            counts.append(f)
            inverse.append(np.linalg.inv(obj.transform))
        if not slots:
            slots = [Material()]
        curved_all = _cat(curved, (0,), bool)
        return _Geometry(
            key=key,
            accel_key=(),
            accel=None,
            offsets=np.asarray(offsets, np.int64),
            vertex_normals=_cat(normals, (0, 3), np.float32),
            flat=_cat(flat, (0,), bool),
            curved=curved_all,
            material=_cat(mat_ids, (0,), np.int32),
            material_slots=slots,
            counts=counts,
            inverse=inverse,
            triangles=tris_list,
            any_curved=bool(curved_all.any()),
            vertices=_cat(vertices, (0, 3), np.float64),
            faces=_cat(faces_all, (0, 3), np.int32),
            uv=_corner_uv(uvs, counts) if any(uv is not None for uv in uvs) else np.zeros((0, 3, 2)),
        )


def _world_normals(transform: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """(V, 3) float32 world unit normals: :func:`transform_normals`, whose product with an identity
    is skipped (it is exact: ``n @ I == n``) and whose normalisation is kept."""
    if np.array_equal(transform[:3, :3], np.eye(3)):
        n = np.asarray(normals, np.float64)
        from . import kernels

        kern = kernels.get()
        if kern is not None and n.ndim == 2 and n.shape[1] == 3 and n.flags.c_contiguous:
            # The lines below in one pass, writing the float32 directly (kernels_numba.unit_rows):
            # 0.33 s of temporaries at 2.6 M vertices.
            out = np.empty(n.shape, np.float32)
            kern.unit_rows(n, out)
            return out
        length = np.linalg.norm(n, axis=-1, keepdims=True)
        return np.divide(n, length, out=np.zeros_like(n), where=length > 0).astype(np.float32)
    return transform_normals(transform, normals).astype(np.float32)


def _world_faces(obj: SceneObject, tris: TriangleSet) -> np.ndarray:
    """``tris.faces``, with each triangle's winding reversed if ``obj``'s transform mirrors.

    A mirror reverses each triangle's winding, and with it the geometric normal
    the two-sided flip trusts; reversing the faces restores it, so it stays on
    the side of the (inverse-transposed) vertex normals.
    """
    if np.linalg.det(obj.transform[:3, :3]) < 0:
        return tris.faces[:, [0, 2, 1]]
    return tris.faces


def _cat(parts, shape, dtype):
    # One object (the common large-mesh case) needs no copy at all.
    if not parts:
        return np.zeros(shape, dtype)
    whole = parts[0] if len(parts) == 1 else np.concatenate(parts)
    return np.ascontiguousarray(whole, dtype)


def _build_accel(scene: Scene, geom: _Geometry, origin: np.ndarray, options: RenderOptions) -> Accelerator:
    """embreex's BVH of every object moved into the frame of ``origin`` (float64, then float32)."""
    geometries = []
    for obj, tris in zip(scene.objects, geom.triangles, strict=True):
        world_v = transform_points(obj.transform, tris.vertices)
        geometries.append(((world_v - origin).astype(np.float32), _world_faces(obj, tris)))
    return Accelerator(geometries, robust=options.robust)


def scene_cache(scene: Scene) -> SceneCache:
    """The :class:`SceneCache` kept with ``scene`` (made on first use; never copied or pickled)."""
    cache = scene.__dict__.get("_render_cache")
    if cache is None:
        cache = SceneCache()
        scene.__dict__["_render_cache"] = cache
    return cache


def prepare(
    scene: Scene,
    width: int | None = None,
    height: int | None = None,
    *,
    robust: bool | None = None,
    recenter: bool | None = None,
    options: RenderOptions | None = None,
) -> PreparedScene:
    """The scene's geometry at this resolution (built, or taken from its cache) and its frame state now.

    :func:`raycaster.render` calls this itself on every render, so there is no
    need to; it is there for tools that look at the prepared arrays (the
    probe, the benchmarks). A prepared scene is a snapshot: it goes stale when
    the scene is edited, and the renderer never uses one it was handed without
    preparing again.

    Parameters
    ----------
    scene : Scene
    width, height : int, optional
        Default: the scene's ``[image]`` size.
    robust, recenter : bool, optional
        Shorthands for the :class:`~raycaster.options.RenderOptions` fields.
    options : RenderOptions, optional
    """
    options = resolve(options, robust=robust, recenter=recenter)
    width = int(scene.image.width if width is None else width)
    height = int(scene.image.height if height is None else height)
    if width < 1 or height < 1:
        raise SceneError(f"image: width and height must be at least 1, got {width}, {height}")
    return scene_cache(scene).prepare(scene, width, height, options)
