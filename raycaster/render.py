"""The integrator: camera rays -> intersect -> shade -> film, over bands of rows.

The image is cut into bands of whole rows, rendered on a thread pool (Embree
releases the GIL while it traces, and so do most numpy kernels). Each band:

1. :meth:`Camera.generate_rays` makes camera-relative rays through its samples;
2. :func:`trace` intersects them with Embree and builds the surface record, in
   float64, for the lanes that hit only;
3. :func:`shade_surface` evaluates the lecture's model (:mod:`raycaster.shading`);
4. the samples are box-filtered into the band's rows of the :class:`Frame`.

:func:`shade_ray` runs the same :func:`trace` and :func:`shade_surface` on one ray.
"""

from __future__ import annotations

import math
import os
import threading
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from dataclasses import dataclass, field

import numpy as np

from .accel import Accelerator
from .errors import SceneError
from .film import Frame
from .lights import Light
from .materials import Material
from .resources import check_render_memory
from .scene import Scene, object_tolerance
from .shading import LightTerms, phong_model
from .shapes import CURVED
from .transform import transform_normals, transform_points

#: Pixels per band. Small enough that Ctrl-C is honoured within a band's time
#: and the working set stays in cache; large enough that numpy's per-call cost
#: is spread over many rays.
BAND_PIXELS = 16384


@dataclass
class PreparedScene:
    """A scene tessellated for one resolution, with its Embree BVH built.

    Reuse it across renders of the same scene and resolution (:func:`render`'s
    ``prepared``) to pay tessellation and the BVH build once.

    Attributes
    ----------
    scene : Scene
    width, height : int
    origin : (3,) float64
        The eye: every array below is relative to it (see :mod:`raycaster.accel`).
    accel : Accelerator
    offsets : (n_objects + 1,) int64
        Global index of each object's first triangle.
    corner_normals : (F, 3, 3) float32
        World-space unit vertex normals at each triangle's corners.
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
    """

    scene: Scene
    width: int
    height: int
    origin: np.ndarray
    accel: Accelerator
    offsets: np.ndarray
    corner_normals: np.ndarray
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
    refine: list[bool] = field(default_factory=list)
    inverse: list[np.ndarray] = field(default_factory=list)

    @property
    def triangle_count(self) -> int:
        return int(self.offsets[-1])


def prepare(
    scene: Scene,
    width: int | None = None,
    height: int | None = None,
    *,
    robust: bool = True,
    recenter: bool = True,
) -> PreparedScene:
    """Tessellate every object for this camera and resolution and build the BVH.

    Parameters
    ----------
    scene : Scene
    width, height : int, optional
        Default: the scene's ``[image]`` size.
    robust : bool
        Embree's robust (watertight) traversal; see :class:`Accelerator`.
    recenter : bool
        Build the BVH relative to the eye (the default, and the precise choice).
        False keeps world coordinates, only to show what recentring buys.
    """
    width = int(width or scene.image.width)
    height = int(height or scene.image.height)
    cam = scene.camera
    cam.basis()
    cam.window_for(width, height)
    origin = cam.eye.copy() if recenter else np.zeros(3)

    materials: list[Material] = list(scene.materials.values())
    index = {name: i for i, name in enumerate(scene.materials)}
    geometries, corner_normals, flat, curved, mat_ids = [], [], [], [], []
    offsets, counts, refine, inverse = [0], [], [], []
    default_index: int | None = None
    for obj in scene.objects:
        tris = obj.shape.tessellate(object_tolerance(scene, obj, width, height))
        world_v = transform_points(obj.transform, tris.vertices)
        world_n = transform_normals(obj.transform, tris.normals)
        geometries.append(((world_v - origin).astype(np.float32), tris.faces))
        corner_normals.append(world_n[tris.faces].astype(np.float32))
        f = tris.faces.shape[0]
        mode_flat = obj.normals == "flat" or tris.flat
        flat.append(np.full(f, mode_flat))
        refine_obj = obj.uses_exact_surface
        curved.append((tris.part == CURVED) & refine_obj)
        if obj.material is None and tris.face_material is not None and tris.materials:
            base = len(materials)
            materials.extend(tris.materials)
            mat_ids.append(base + tris.face_material.astype(np.int32))
        else:
            if obj.material is None:
                # Objects without a material share one copy of the default grey.
                if default_index is None:
                    default_index = len(materials)
                    materials.append(scene.material_of(obj))
                mid = default_index
            else:
                scene.material_of(obj)  # raises SceneError naming the object if undefined
                mid = index[obj.material]
            mat_ids.append(np.full(f, mid, np.int32))
        offsets.append(offsets[-1] + f)
        counts.append(f)
        refine.append(refine_obj)
        inverse.append(np.linalg.inv(obj.transform))

    def cat(parts, shape, dtype):
        return np.concatenate(parts).astype(dtype) if parts else np.zeros(shape, dtype)

    if not materials:
        materials = [Material()]
    return PreparedScene(
        scene=scene,
        width=width,
        height=height,
        origin=origin,
        accel=Accelerator(geometries, robust=robust),
        offsets=np.asarray(offsets, np.int64),
        corner_normals=cat(corner_normals, (0, 3, 3), np.float32),
        flat=cat(flat, (0,), bool),
        curved=cat(curved, (0,), bool),
        material=cat(mat_ids, (0,), np.int32),
        rho_a=np.array([m.ambient for m in materials]),
        rho_d=np.array([m.diffuse for m in materials]),
        rho_s=np.array([m.specular for m in materials]),
        alpha=np.array([m.shininess for m in materials]),
        materials=materials,
        lights=[light.translated(-origin) for light in scene.lights],
        triangle_counts=counts,
        refine=refine,
        inverse=inverse,
    )


@dataclass
class SurfaceHits:
    """The surface record of the rays that hit (arrays over those lanes only).

    Attributes
    ----------
    lanes : (m,) int64
        Which of the traced rays hit.
    t : (m,) float64
        Ray parameter (unit directions, so a distance).
    point : (m, 3) float64
        Camera-relative hit point ``o + t d``, recomputed in float64.
    normal : (m, 3) float64
        Unit shading normal, turned towards the viewer.
    geometric_normal : (m, 3) float64
        Unit triangle normal, turned towards the viewer.
    obj : (m,) int64
        Index of the scene object.
    triangle : (m,) int64
        Triangle index within the object.
    material : (m,) int32
    """

    lanes: np.ndarray
    t: np.ndarray
    point: np.ndarray
    normal: np.ndarray
    geometric_normal: np.ndarray
    obj: np.ndarray
    triangle: np.ndarray
    material: np.ndarray


def _unit(x: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """Rows of ``x`` normalised; rows of zero (or non-finite) length take ``fallback``."""
    length = np.linalg.norm(x, axis=1, keepdims=True)
    ok = (length > 0) & np.isfinite(length)
    return np.where(ok, x / np.where(ok, length, 1.0), fallback)


def trace(prep: PreparedScene, origins: np.ndarray, directions: np.ndarray) -> SurfaceHits:
    """Intersect camera-relative rays and build the surface record of the hits.

    Parameters
    ----------
    prep : PreparedScene
    origins, directions : (n, 3) float64
        Relative to ``prep.origin``; directions of unit length.
    """
    hits = prep.accel.intersect(origins, directions)
    lanes = np.flatnonzero(hits.mask)
    o = origins[lanes]
    d = directions[lanes]
    obj = hits.geom[lanes].astype(np.int64)
    tri = hits.prim[lanes].astype(np.int64)
    g = prep.offsets[obj] + tri
    t = hits.t[lanes].astype(np.float64)
    v = -d
    ng = _unit(hits.ng[lanes].astype(np.float64), v)

    u_b = hits.u[lanes].astype(np.float64)[:, None]
    v_b = hits.v[lanes].astype(np.float64)[:, None]
    corners = prep.corner_normals[g].astype(np.float64)
    interpolated = (1.0 - u_b - v_b) * corners[:, 0] + u_b * corners[:, 1] + v_b * corners[:, 2]
    # A zero-length interpolated normal (opposite vertex normals, or zeros in a
    # file) has no direction: use the triangle's own.
    n = _unit(interpolated, ng)
    n = np.where(prep.flat[g][:, None], ng, n)

    # Curved parts of primitives: move the hit onto the true quadric and take
    # its exact normal. The ray parameter is the same in object space because
    # the object-space direction is not renormalised.
    curved = prep.curved[g]
    if curved.any():
        for k in np.unique(obj[curved]):
            sel = np.flatnonzero(curved & (obj == k))
            m_inv = prep.inverse[k]
            world_o = o[sel] + prep.origin
            o_obj = transform_points(m_inv, world_o)
            d_obj = d[sel] @ m_inv[:3, :3].T
            shape = prep.scene.objects[k].shape
            t_exact, n_obj = shape.refine(o_obj, d_obj, t[sel])
            t[sel] = t_exact
            n[sel] = transform_normals(prep.scene.objects[k].transform, n_obj)

    point = o + t[:, None] * d
    # Two-sided surfaces: where the triangle faces away from the viewer, turn
    # both normals round, so open meshes seen from behind are lit like the front.
    back = np.einsum("ij,ij->i", ng, v) < 0.0
    ng[back] *= -1.0
    n[back] *= -1.0
    return SurfaceHits(
        lanes=lanes,
        t=t,
        point=point,
        normal=n,
        geometric_normal=ng,
        obj=obj,
        triangle=tri,
        material=prep.material[g],
    )


def shade_surface(
    prep: PreparedScene, surf: SurfaceHits, directions: np.ndarray, *, keep_terms: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[LightTerms]]:
    """The ambient, diffuse and specular passes (each (m, 3)) at the hits of :func:`trace`."""
    v = -directions[surf.lanes]
    m = surf.material
    return phong_model(
        surf.point,
        surf.normal,
        v,
        prep.rho_a[m],
        prep.rho_d[m],
        prep.rho_s[m],
        prep.alpha[m],
        prep.lights,
        keep_terms=keep_terms,
    )


def sample_offsets(samples: int, rng: np.random.Generator, count: int) -> tuple[np.ndarray, np.ndarray]:
    """Positions inside each of ``count`` pixels, (count, samples) rows and cols in [0, 1).

    One sample is the pixel centre. N samples are stratified: the pixel is cut
    into an ``nx x ny`` grid (``nx * ny = N``, as square as N's factors allow)
    and one jittered sample falls in each cell.
    """
    if samples == 1:
        half = np.full((count, 1), 0.5)
        return half, half
    ny = math.isqrt(samples)
    while samples % ny:
        ny -= 1
    nx = samples // ny
    cell = np.arange(samples)
    gx, gy = cell % nx, cell // nx
    jitter = rng.random((count, samples, 2))
    cols = (gx[None, :] + jitter[..., 0]) / nx
    rows = (gy[None, :] + jitter[..., 1]) / ny
    return rows, cols


def pixel_samples(row0: int, row1: int, width: int, samples: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Image positions of every sample in rows ``row0 .. row1 - 1``, pixel by pixel.

    One generator per image row, seeded by ``(seed, row)``: the jitter depends on
    neither the band layout nor the number of threads, so an independent
    renderer (:mod:`raycaster.reference`) can shoot the very same rays.

    Returns
    -------
    rows, cols : (n * samples,) float64
        ``n = (row1 - row0) * width`` pixels in row-major order, each pixel's
        ``samples`` positions consecutive; pixel ``(i, j)`` covers
        ``[i, i + 1) x [j, j + 1)``.
    """
    rows_i, cols_i = np.divmod(np.arange(row0 * width, row1 * width), width)
    if samples == 1:
        return rows_i + 0.5, cols_i + 0.5
    dr = np.empty((rows_i.size, samples))
    dc = np.empty((rows_i.size, samples))
    for k, row in enumerate(range(row0, row1)):
        sl = slice(k * width, (k + 1) * width)
        dr[sl], dc[sl] = sample_offsets(samples, np.random.default_rng([seed, row]), width)
    return (rows_i[:, None] + dr).ravel(), (cols_i[:, None] + dc).ravel()


def _render_band(prep: PreparedScene, frame: Frame, row0: int, row1: int, samples: int, seed: int) -> None:
    scene = prep.scene
    cam = scene.camera
    width = prep.width
    count = (row1 - row0) * width
    rows, cols = pixel_samples(row0, row1, width, samples, seed)
    origins, directions = cam.generate_rays(rows, cols, width, prep.height, relative=True)
    # Zero when the BVH is camera-relative (the default).
    origins += cam.eye - prep.origin
    surf = trace(prep, origins, directions)
    ambient, diffuse, specular, _ = shade_surface(prep, surf, directions)

    n_rays = count * samples
    _, _, w = cam.basis()
    cam_rel = cam.eye - prep.origin
    depth_hit = (cam_rel - surf.point) @ w  # distance in front of the eye along -w

    def gather(values: np.ndarray, fill: float) -> np.ndarray:
        full = np.full((n_rays, *values.shape[1:]), fill, dtype=np.float64)
        full[surf.lanes] = values
        return full.reshape((count, samples, *values.shape[1:]))

    hit = np.zeros(n_rays, bool)
    hit[surf.lanes] = True
    hit = hit.reshape(count, samples)
    coverage = hit.mean(axis=1)
    amb = gather(ambient, 0.0).mean(axis=1)
    dif = gather(diffuse, 0.0).mean(axis=1)
    spe = gather(specular, 0.0).mean(axis=1)
    color = amb + dif + spe + (1.0 - coverage)[:, None] * scene.image.background
    depth = gather(depth_hit, np.inf).min(axis=1)
    nrm = gather(surf.normal, 0.0).sum(axis=1)
    nrm = _unit(nrm, np.zeros((count, 3)))

    sl = slice(row0, row1)
    shape3 = (row1 - row0, width, 3)
    frame.color[sl] = color.reshape(shape3)
    frame.alpha[sl] = coverage.reshape(shape3[:2])
    frame.depth[sl] = depth.reshape(shape3[:2])
    frame.normal[sl] = nrm.reshape(shape3)
    frame.ambient[sl] = amb.reshape(shape3)
    frame.diffuse[sl] = dif.reshape(shape3)
    frame.specular[sl] = spe.reshape(shape3)


def default_threads() -> int:
    """The cores this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def frame_metadata(prep: PreparedScene, samples: int, threads: int, seconds: float) -> dict:
    """The EXR header: camera matrices and the settings that made the image."""
    scene = prep.scene
    return {
        "worldtocamera": scene.camera.world_to_camera(),
        "worldtoscreen": scene.camera.world_to_screen(prep.width, prep.height),
        "Software": "raycaster",
        "raycaster:scene": str(scene.path) if scene.path else "(built in Python)",
        "raycaster:samples": samples,
        "raycaster:threads": threads,
        "raycaster:camera": scene.camera.type,
        "raycaster:tessellation_tolerance_px": scene.image.tessellation_tolerance,
        "raycaster:triangles": prep.triangle_count,
        "raycaster:render_seconds": round(seconds, 6),
    }


def render(
    scene: Scene,
    width: int | None = None,
    height: int | None = None,
    samples: int | None = None,
    threads: int | None = None,
    *,
    prepared: PreparedScene | None = None,
    progress: Callable[[int, int], None] | None = None,
    cancel: threading.Event | None = None,
) -> Frame:
    """Render a scene to a :class:`Frame` with every pass.

    Parameters
    ----------
    scene : Scene
    width, height, samples : int, optional
        Override the scene's ``[image]`` settings.
    threads : int, optional
        Worker threads; default all the cores available. The image does not
        depend on it (bit for bit).
    prepared : PreparedScene, optional
        From :func:`prepare` for the same scene and size, to skip tessellation
        and the BVH build.
    progress : callable, optional
        Called as ``progress(rows_done, rows_total)`` from the calling thread.
    cancel : threading.Event, optional
        Set it (e.g. from a signal handler) to stop the render; bands not yet
        started are skipped and :class:`KeyboardInterrupt` is raised.

    Returns
    -------
    Frame

    Examples
    --------
    >>> import raycaster
    >>> scene = raycaster.load_scene("scenes/lecture.toml")  # doctest: +SKIP
    >>> frame = raycaster.render(scene, width=64, height=48)  # doctest: +SKIP
    >>> frame.color.shape  # doctest: +SKIP
    (48, 64, 3)
    """
    start = time.perf_counter()
    width = int(width or (prepared.width if prepared else scene.image.width))
    height = int(height or (prepared.height if prepared else scene.image.height))
    samples = int(samples or scene.image.samples)
    if width < 1 or height < 1 or samples < 1:
        raise SceneError(f"image: width, height and samples must be at least 1, got {width}, {height}, {samples}")
    threads = int(threads or default_threads())
    check_render_memory(width, height, samples, threads=threads, band_pixels=BAND_PIXELS)  # before any work
    if prepared is None or (prepared.width, prepared.height) != (width, height) or prepared.scene is not scene:
        prepared = prepare(scene, width, height)
    frame = Frame.empty(height, width, scene.image.background)
    band_rows = max(1, BAND_PIXELS // (width * samples))
    bands = [(r, min(r + band_rows, height)) for r in range(0, height, band_rows)]
    cancel = cancel or threading.Event()
    seed = scene.image.seed

    def work(band: tuple[int, int]) -> int:
        if cancel.is_set():
            return 0
        _render_band(prepared, frame, band[0], band[1], samples, seed)
        return band[1] - band[0]

    done = 0
    if threads == 1:
        for band in bands:
            if cancel.is_set():
                raise KeyboardInterrupt
            done += work(band)
            if progress:
                progress(done, height)
    else:
        with ThreadPoolExecutor(max_workers=threads, thread_name_prefix="raycaster") as pool:
            pending = {pool.submit(work, band) for band in bands}
            try:
                while pending:
                    finished, pending = wait(pending, timeout=0.1, return_when=FIRST_COMPLETED)
                    for fut in finished:
                        done += fut.result()
                    if progress and finished:
                        progress(done, height)
                    if cancel.is_set():
                        raise KeyboardInterrupt
            except BaseException:
                cancel.set()
                for fut in pending:
                    fut.cancel()
                raise
    frame.metadata = frame_metadata(prepared, samples, threads, time.perf_counter() - start)
    return frame


@dataclass
class RayResult:
    """The shading of one ray, term by term (what ``raycaster probe`` prints).

    Attributes
    ----------
    hit : bool
    t : float
        Distance along the unit ray; ``inf`` on a miss.
    point : (3,) float64
        World-space hit point (NaN on a miss).
    normal : (3,) float64
        Unit shading normal ``n``, facing the viewer.
    v : (3,) float64
        Unit vector to the eye.
    object : int
        Index into ``scene.objects`` (-1 on a miss).
    object_name : str
    triangle : int
    material : Material or None
    color, ambient, diffuse, specular : (3,) float64
        The beauty (background on a miss) and its three terms.
    lights : list of dict
        Per light: ``name``, ``type``, ``s``, ``r``, ``n_dot_s``, ``r_dot_v``,
        ``lambert``, ``phong``, ``attenuation``, ``spot``, ``ambient``,
        ``diffuse``, ``specular``.
    """

    hit: bool
    t: float
    point: np.ndarray
    normal: np.ndarray
    v: np.ndarray
    object: int
    object_name: str
    triangle: int
    material: Material | None
    color: np.ndarray
    ambient: np.ndarray
    diffuse: np.ndarray
    specular: np.ndarray
    lights: list[dict]


def shade_ray(
    scene: Scene,
    origin: np.ndarray,
    direction: np.ndarray,
    *,
    prepared: PreparedScene | None = None,
) -> RayResult:
    """Trace and shade one world-space ray with the renderer's own code.

    Parameters
    ----------
    scene : Scene
    origin : (3,) float
    direction : (3,) float
        Need not be unit length.
    prepared : PreparedScene, optional
        Tessellation to use; default: :func:`prepare` at the scene's resolution.

    Examples
    --------
    >>> import raycaster  # doctest: +SKIP
    >>> scene = raycaster.load_scene("scenes/lecture.toml")  # doctest: +SKIP
    >>> hit = raycaster.shade_ray(scene, scene.camera.eye, [0, 0, -1])  # doctest: +SKIP
    >>> hit.hit, hit.color  # doctest: +SKIP
    """
    prep = prepared or prepare(scene)
    d = np.asarray(direction, dtype=np.float64).reshape(1, 3)
    length = np.linalg.norm(d)
    if not (length > 0 and np.isfinite(length)):
        raise SceneError(f"direction: must be a finite non-zero vector, got {direction!r}")
    d = d / length
    o = np.asarray(origin, dtype=np.float64).reshape(1, 3) - prep.origin
    surf = trace(prep, o, d)
    background = scene.image.background.astype(np.float64)
    if surf.lanes.size == 0:
        nan3 = np.full(3, np.nan)
        zero3 = np.zeros(3)
        return RayResult(False, math.inf, nan3, nan3, -d[0], -1, "", -1, None, background, zero3, zero3, zero3, [])
    ambient, diffuse, specular, terms = shade_surface(prep, surf, d, keep_terms=True)
    k = int(surf.obj[0])
    per_light = []
    for light, term in zip(scene.lights, terms, strict=True):
        per_light.append(
            {
                "name": light.name,
                "type": light.type,
                "s": term.s[0].copy(),
                "r": term.r[0].copy(),
                "n_dot_s": float(term.n_dot_s[0]),
                "r_dot_v": float(term.r_dot_v[0]),
                "lambert": float(term.lambert[0]),
                "phong": float(term.phong[0]),
                "attenuation": float(term.attenuation[0]),
                "spot": float(term.spot[0]),
                "ambient": term.ambient[0].copy(),
                "diffuse": term.diffuse[0].copy(),
                "specular": term.specular[0].copy(),
            }
        )
    return RayResult(
        hit=True,
        t=float(surf.t[0]),
        point=surf.point[0] + prep.origin,
        normal=surf.normal[0],
        v=-d[0],
        object=k,
        object_name=scene.objects[k].name,
        triangle=int(surf.triangle[0]),
        material=prep.materials[int(surf.material[0])],
        color=ambient[0] + diffuse[0] + specular[0],
        ambient=ambient[0],
        diffuse=diffuse[0],
        specular=specular[0],
        lights=per_light,
    )
