"""The integrator: camera rays -> intersect -> shade -> film, over one band of rows.

A band is a run of whole image rows, the unit of work that :mod:`raycaster.schedule`
hands to its threads. With numba, rays are shot only for the pixels that can hit
something: per row, the span of columns whose rays meet the box and sphere
around some object (``kernels_numba.ray_spans``); the others are misses, written
as such without asking Embree. Each band (:func:`_shade_rays`):

1. camera-relative rays through its samples, computed in float64 as
   :meth:`Camera.generate_rays` does and rounded to the float32 Embree traces;
2. :func:`trace` intersects them (:mod:`raycaster.accel`) and builds the
   surface record, in float64, for the lanes that hit only, moving hits on
   curved primitive parts onto the true quadric;
3. :func:`shade_surface` evaluates the lecture's model (:mod:`raycaster.shading`);
4. the samples are box-filtered into the band's rows of the :class:`Frame`.

Each stage is a numba loop when numba is available, else numpy. With numba, a
scene with nothing to refine runs 2-4 after the ray query as one fused loop
(``kernels_numba.render_band``). :mod:`raycaster.single_ray` runs :func:`trace`
and :func:`shade_surface` on one ray.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import kernels, textures
from .film import Frame
from .geometry import PreparedScene
from .shading import LightTerms, phong_model
from .transform import transform_normals, transform_points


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
    uv : (m, 2) float64 or None
        Texture coordinates at the hit, interpolated from the triangle's corners
        with the hit's barycentrics; None when the scene has no texture (the
        render then never works them out), or no UVs.
    """

    lanes: np.ndarray
    t: np.ndarray
    point: np.ndarray
    normal: np.ndarray
    geometric_normal: np.ndarray
    obj: np.ndarray
    triangle: np.ndarray
    material: np.ndarray
    uv: np.ndarray | None = None


def _unit(x: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """Rows of ``x`` normalised; rows of zero (or non-finite) length take ``fallback``."""
    length = np.linalg.norm(x, axis=1, keepdims=True)
    ok = (length > 0) & np.isfinite(length)
    return np.where(ok, x / np.where(ok, length, 1.0), fallback)


def _exact_hits(prep: PreparedScene, g, obj, o, d, t, u, v, ng):
    """Each hit triangle met by its ray again in float64: what ``kernels_numba.exact_hit`` does per lane.

    Returns ``t, u, v`` (m,) and the unnormalised geometric normal (m, 3),
    Embree's answers (the arguments) standing where the ray lies in the
    triangle's plane or an answer is not finite.
    """
    corners = prep.vertices[prep.faces[g]]  # (m, 3, 3) object space
    a = prep.placement[obj]  # (m, 3, 4)
    p = np.einsum("mij,mkj->mki", a[:, :, :3], corners) + a[:, None, :, 3]
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    h = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, h)
    s = o - p[:, 0]
    q = np.cross(s, e1)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        inv = 1.0 / det
        t2 = np.einsum("ij,ij->i", e2, q) * inv
        u2 = np.einsum("ij,ij->i", s, h) * inv
        v2 = np.einsum("ij,ij->i", d, q) * inv
        n2 = np.cross(e1, e2)
    ok = (det != 0.0) & np.isfinite(t2) & np.isfinite(u2) & np.isfinite(v2)
    good_n = np.all(np.isfinite(n2), axis=1) & np.any(n2 != 0.0, axis=1)
    return (
        np.where(ok, t2, t), np.where(ok, u2, u), np.where(ok, v2, v), np.where(good_n[:, None], n2, ng)
    )  # fmt: skip


def _surface_numpy(prep: PreparedScene, hits, origins: np.ndarray, directions: np.ndarray):
    """The surface record in numpy: what ``kernels_numba.surface`` computes in one loop."""
    lanes = np.flatnonzero(hits.mask)
    o = origins[lanes].astype(np.float64)
    d = directions[lanes].astype(np.float64)
    obj = hits.geom[lanes].astype(np.int64)
    tri = hits.prim[lanes].astype(np.int64)
    g = prep.offsets[obj] + tri
    t, u_hit, v_hit, ng = _exact_hits(
        prep, g, obj, o, d, hits.t[lanes].astype(np.float64), hits.u[lanes].astype(np.float64),
        hits.v[lanes].astype(np.float64), hits.ng[lanes].astype(np.float64),
    )  # fmt: skip
    v = -d
    ng = _unit(ng, v)
    n = ng.copy()
    if prep.vertex_normals.shape[0]:
        u_b = u_hit[:, None]
        v_b = v_hit[:, None]
        corners = prep.vertex_normals[prep.faces[g]].astype(np.float64)
        interpolated = (1.0 - u_b - v_b) * corners[:, 0] + u_b * corners[:, 1] + v_b * corners[:, 2]
        # A zero-length interpolated normal (opposite vertex normals, or zeros in a
        # file) has no direction: use the triangle's own.
        n = np.where(prep.flat[g][:, None], ng, _unit(interpolated, ng))
    # Two-sided surfaces: where the triangle faces away from the viewer, turn
    # both normals round, so open meshes seen from behind are lit like the front.
    back = np.einsum("ij,ij->i", ng, v) < 0.0
    ng[back] *= -1.0
    n[back] *= -1.0
    point = o + t[:, None] * d
    bary = np.stack([u_hit, v_hit], axis=1)
    return lanes, t, point, n, ng, obj, tri, prep.material[g], prep.curved[g], bary


def hit_uv(prep: PreparedScene, g: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """(m, 2) texture coordinates at hits on triangles ``g`` with barycentrics ``bary`` (m, 2).

    ``(1 - u - v) uv_0 + u uv_1 + v uv_2``, the corners in the order of
    ``prep.faces`` (a mirrored object's reversed with its faces), as the vertex
    normals are interpolated.
    """
    corners = prep.uv[g]  # (m, 3, 2)
    u, v = bary[:, 0:1], bary[:, 1:2]
    return (1.0 - u - v) * corners[:, 0] + u * corners[:, 1] + v * corners[:, 2]


def trace(
    prep: PreparedScene,
    origins: np.ndarray,
    directions: np.ndarray,
    *,
    want_uv: bool | None = None,
    curve: np.ndarray | None = None,
) -> SurfaceHits:
    """Intersect camera-relative rays and build the surface record of the hits.

    Embree traces the rays rounded to float32; the hit points, normals and the
    refinement onto curved surfaces are then worked out in float64 from the rays
    as given (the renderer gives float32 rays, the probe float64 ones).

    Parameters
    ----------
    prep : PreparedScene
    origins, directions : (n, 3) float32 or float64
        Relative to ``prep.origin``; directions of unit length.
    want_uv : bool, optional
        Work out the hits' texture coordinates (:attr:`SurfaceHits.uv`);
        default: when some material has a texture (``prep.textured``).
    curve : (n_objects, 35) float64, optional
        :func:`curve_table` of ``prep``, when the caller has it already.
    """
    o = _float_rays(origins)
    d = _float_rays(directions)
    hits = prep.accel.intersect(o, d)
    kern = kernels.get(prep.options)
    want_uv = (prep.textured if want_uv is None else want_uv) and prep.uv.shape[0] > 0
    if kern is not None and hits.t.shape[0]:
        # Refines the hits on curved parts itself (kernels_numba.refine_lane).
        lanes, t, point, n, ng, obj, tri, mat, uv = kern.surface(
            hits.geom, hits.prim, hits.u, hits.v, hits.ng, hits.t, o, d,
            prep.offsets, prep.vertex_normals, prep.flat, prep.curved, prep.material,
            prep.vertices, prep.faces, prep.placement, curve_table(prep) if curve is None else curve,
            prep.uv, want_uv,
        )  # fmt: skip
    else:
        lanes, t, point, n, ng, obj, tri, mat, refine, bary = _surface_numpy(prep, hits, o, d)
        uv = hit_uv(prep, prep.offsets[obj] + tri, bary) if want_uv else None
        if refine.any():
            _refine_curved(prep, o, d, lanes, t, point, n, obj, refine)
    uv = uv if want_uv else None
    return SurfaceHits(
        lanes=lanes, t=t, point=point, normal=n, geometric_normal=ng, obj=obj, triangle=tri, material=mat, uv=uv
    )


def _float_rays(a: np.ndarray) -> np.ndarray:
    a = np.asarray(a)
    return np.ascontiguousarray(a, a.dtype if a.dtype in (np.float32, np.float64) else np.float64)


def _refine_curved(prep, o, d, lanes, t, point, n, obj, refine) -> None:
    """Move hits on curved parts of primitives onto the true quadric, in place.

    Each takes the exact normal there, turned to face the viewer by its own
    facing (the two-sided rule applied to the true surface): the triangle's
    facing can differ, as when a ray through the sliver between a chord and the
    arc at a tube's open end meets a triangle's front but the tube's inner wall.
    The ray parameter is the same in object space because the object-space
    direction is not renormalised.
    """
    for k in np.unique(obj[refine]):
        sel = np.flatnonzero(refine & (obj == k))
        rays = lanes[sel]
        o_k = o[rays].astype(np.float64)
        d_k = d[rays].astype(np.float64)
        m_inv = prep.inverse[k]
        o_obj = transform_points(m_inv, o_k + prep.origin)
        d_obj = d_k @ m_inv[:3, :3].T
        shape = prep.scene.objects[k].shape
        t_exact, n_obj = shape.refine(o_obj, d_obj, t[sel])
        t[sel] = t_exact
        point[sel] = o_k + t_exact[:, None] * d_k
        n_world = transform_normals(prep.scene.objects[k].transform, n_obj)
        n_world[np.einsum("ij,ij->i", n_world, d_k) > 0.0] *= -1.0
        n[sel] = n_world


def curve_table(prep: PreparedScene) -> np.ndarray:
    """Per object, the quadric its curved triangles approximate, for ``kernels_numba.refine_lane``.

    Returns
    -------
    (n_objects, 35) float64
        Column 0 the kind (``shapes.QUADRIC_*``; 0 for an object with no
        curved part), 1-12 the top three rows of the inverse transform
        (``prep.inverse``), 13-21 the normal matrix (the inverse transpose of
        the linear part, as :func:`raycaster.transform.transform_normals`
        takes it), 22-24 ``prep.origin`` (the rays are relative to it), and
        25-34 the shape's :meth:`~raycaster.shapes.Shape.quadric` parameters.
    """
    table = np.zeros((len(prep.scene.objects), 35))
    for k, obj in enumerate(prep.scene.objects):
        quadric = obj.shape.quadric()
        if quadric is None:
            continue
        code, params = quadric
        table[k, 0] = code
        table[k, 1:13] = prep.inverse[k][:3, :4].ravel()
        table[k, 13:22] = np.linalg.inv(obj.transform[:3, :3]).T.ravel()
        table[k, 22:25] = prep.origin
        table[k, 25 : 25 + len(params)] = params
    return table


def shade_surface(
    prep: PreparedScene,
    surf: SurfaceHits,
    directions: np.ndarray,
    *,
    keep_terms: bool = False,
    ctx: _BandContext | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[LightTerms]]:
    """The ambient, diffuse and specular passes (each (m, 3)) at the hits of :func:`trace`.

    ``directions`` are the rays given to :func:`trace`. With ``keep_terms`` the
    per-light terms come from :func:`raycaster.shading.phong_model` as well (for the probe).
    ``ctx``, a render's :func:`_context`, saves working out its light and
    material tables again for every band.
    """
    d = _float_rays(directions)
    ctx = ctx or _context(prep)
    terms: list[LightTerms] = []
    coefficients = hit_coefficients(prep, surf) if prep.textured else None
    if ctx.kern is not None:
        if coefficients is None:
            ambient, diffuse, specular = ctx.kern.shade(
                surf.point, surf.normal, surf.lanes, d, surf.material,
                prep.rho_a, prep.rho_d, prep.rho_s, prep.alpha, ctx.power, ctx.total_ambient, ctx.codes, ctx.table,
            )  # fmt: skip
        else:
            # Textured: each hit is a material of its own, its coefficients
            # scaled by its texels, shaded by the same shade_lane.
            rho_a, rho_d, rho_s, _ = coefficients
            m = surf.material
            ambient, diffuse, specular = ctx.kern.shade(
                surf.point, surf.normal, surf.lanes, d, np.arange(m.shape[0], dtype=np.int32),
                rho_a, rho_d, rho_s, prep.alpha[m], ctx.power[m], ctx.total_ambient, ctx.codes, ctx.table,
            )  # fmt: skip
        if keep_terms:
            terms = _phong(prep, surf, d, keep_terms=True, coefficients=coefficients)[3]
        return ambient, diffuse, specular, terms
    return _phong(prep, surf, d, keep_terms=keep_terms, coefficients=coefficients)


def hit_coefficients(prep: PreparedScene, surf: SurfaceHits):
    """``rho_a, rho_d, rho_s`` (each (m, 3)) at the hits of a textured scene, and the texels taken.

    :func:`raycaster.textures.hit_coefficients` at the hits' UVs ((0, 0) where
    the scene has none).
    """
    uv = surf.uv if surf.uv is not None else np.zeros((surf.material.shape[0], 2))
    return textures.hit_coefficients(prep, surf.material, uv, prep.texture_filter, kernels.get(prep.options))


def _phong(prep: PreparedScene, surf: SurfaceHits, d: np.ndarray, *, keep_terms: bool, coefficients=None):
    m = surf.material
    rho_a, rho_d, rho_s = (prep.rho_a[m], prep.rho_d[m], prep.rho_s[m]) if coefficients is None else coefficients[:3]
    return phong_model(
        surf.point,
        surf.normal,
        -d[surf.lanes].astype(np.float64),
        rho_a,
        rho_d,
        rho_s,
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


@dataclass
class _BandContext:
    """What every band of one render shares, worked out once per render."""

    kern: object  # the compiled kernels, or None for the numpy path
    perspective: bool
    basis: np.ndarray  # (3, 3) rows u, v, w
    window: np.ndarray  # (4,) left, right, bottom, top
    near: float
    offset: np.ndarray  # camera eye relative to the BVH frame (zero when recentred)
    codes: np.ndarray
    table: np.ndarray
    power: np.ndarray
    total_ambient: np.ndarray
    fused: bool
    #: The top-level Embree scene, when bands go camera ray to film in one
    #: compiled loop calling Embree per ray (``kernels_numba.render_band_direct``:
    #: the embree backend, fused, one sample per pixel), else None.
    direct_scene: int | None
    #: The cull (``RenderOptions.cull``), or None: (K, 10) padded boxes and
    #: spheres (``kernels_numba._may_hit``), and (4,) int64 ``row0, row1, col0,
    #: col1``, the screen rectangle of their boxes, outside which nothing is tested.
    bounds: np.ndarray | None
    rect: np.ndarray | None
    #: :func:`curve_table`: the quadric each object's curved triangles approximate.
    curve: np.ndarray | None = None


def _context(prep: PreparedScene) -> _BandContext:
    cam = prep.scene.camera
    kern = kernels.get(prep.options)
    codes, table = kernels.pack_lights(prep.lights)
    bounds, rect = _cull(prep, cam) if kern is not None else (None, None)
    # A texture needs the hits' UVs between the surface record and the
    # shading, which the fused loops do not carry: a textured scene takes the
    # staged path (trace, shade_surface, film), an untextured one is untouched.
    fused = kern is not None and prep.options.fuse and not prep.accel.empty and not prep.textured
    direct = fused and hasattr(prep.accel, "top_handle")
    return _BandContext(
        kern=kern,
        perspective=cam.type == "perspective",
        basis=np.array(cam.basis()),
        window=np.array(cam.window_for(prep.width, prep.height)),
        near=cam.near_distance,
        offset=cam.eye - prep.origin,
        codes=codes,
        table=table,
        power=specular_powers(prep),
        total_ambient=_total_ambient(prep),
        # Surface (curved parts refined), shading and film in one compiled pass.
        fused=fused,
        direct_scene=prep.accel.top_handle if direct else None,
        bounds=bounds,
        rect=rect,
        curve=curve_table(prep) if kern is not None else None,
    )


def _cull(prep: PreparedScene, cam) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The padded bounds and their screen rectangle for ``ray_spans``; (None, None) for no cull."""
    if not prep.options.cull:
        return None, None
    # Objects with vertices (radius -1 marks none; a NaN radius, from a vertex
    # beyond float32's range, is kept so that the check below sees it).
    bounds = prep.accel.bounds[~(prep.accel.bounds[:, 9] < 0.0)]
    if not np.all(np.isfinite(bounds)):
        return None, None  # the tests would turn a NaN into a miss: do not cull at all
    if len(bounds) > prep.options.cull_max_objects:
        lo, hi = bounds[:, :3].min(axis=0), bounds[:, 3:6].max(axis=0)
        centre = 0.5 * (lo + hi)
        radius = np.max(np.linalg.norm(bounds[:, 6:9] - centre, axis=1) + bounds[:, 9])
        bounds = np.concatenate([lo, hi, centre, [radius]])[None, :]
    bounds = bounds.copy()
    # Grow each by far more than float32 rays and Embree's rounding can stray:
    # 1e-5 of the reach from the eye to its far side, plus 1e-5 of the size of
    # the rays' origins (the eye in Embree's frame, far from 0 when the scene is
    # not recentred, and the window for an orthographic camera), whose float32
    # rounding moves the whole ray.
    eye = cam.eye - prep.origin
    left, right, bottom, top = cam.window_for(prep.width, prep.height)
    window = max(abs(left), abs(right)) + max(abs(bottom), abs(top)) if cam.type == "orthographic" else 0.0
    reach = np.linalg.norm(bounds[:, 6:9] - eye, axis=1) + bounds[:, 9]
    pad = 1e-5 * (reach + np.linalg.norm(eye) + window)
    bounds[:, :3] -= pad[:, None]
    bounds[:, 3:6] += pad[:, None]
    bounds[:, 9] += pad
    rects = []  # the boxes' screen rectangles, of those in view
    for b in bounds:
        r = cam.pixel_bounds(b[:3] + prep.origin, b[3:6] + prep.origin, prep.width, prep.height)
        r = (0, prep.height, 0, prep.width) if r is None else r
        if r[0] < r[1] and r[2] < r[3]:
            rects.append(r)
    rects = np.array(rects, np.int64).reshape(-1, 4)
    rect = [rects[:, 0].min(), rects[:, 1].max(), rects[:, 2].min(), rects[:, 3].max()] if len(rects) else [0] * 4
    return np.ascontiguousarray(bounds), np.array(rect, np.int64)


def _band_rays(
    prep: PreparedScene,
    row0: int,
    row1: int,
    samples: int,
    seed: int,
    ctx: _BandContext,
    *,
    cull: bool = True,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Camera-relative float32 rays through the samples of rows ``row0 .. row1 - 1``.

    Returns
    -------
    origins, directions : (n, 3) float32
        Row-major, each pixel's samples consecutive: with the cull (numba,
        ``RenderOptions.cull``, and ``cull``), only columns ``first[i] ..
        last[i] - 1`` of row ``row0 + i``. A pixel's rays do not depend on that:
        the jitter is drawn for whole rows (:func:`pixel_samples`).
    first, last : (row1 - row0,) int64, or None on the numpy path (every column)
    """
    cam = prep.scene.camera
    width, height = prep.width, prep.height
    if ctx.kern is None:
        rows, cols = pixel_samples(row0, row1, width, samples, seed)
        origins, directions = cam.generate_rays(rows, cols, width, height, relative=True)
        origins += ctx.offset
        return origins.astype(np.float32), directions.astype(np.float32), None, None
    view = _view(prep, ctx)
    rows, cols, first, last = _band_spans(prep, row0, row1, samples, seed, ctx, cull=cull)
    n = int((last - first).sum()) * samples
    origins = np.empty((n, 3), np.float32)
    directions = np.empty((n, 3), np.float32)
    if samples == 1:
        ctx.kern.centre_rays(*view, row0, row1, first, last, origins, directions)
    else:
        if n < rows.shape[0]:
            keep = np.concatenate([
                np.arange((i * width + start) * samples, (i * width + stop) * samples)
                for i, (start, stop) in enumerate(zip(first, last, strict=True))
            ])  # fmt: skip
            rows, cols = rows[keep], cols[keep]
        ctx.kern.camera_rays(*view, rows, cols, origins, directions)
    return origins, directions, first, last


def _view(prep: PreparedScene, ctx: _BandContext) -> tuple:
    """The camera arguments of the compiled ray kernels."""
    return (ctx.perspective, ctx.basis, ctx.window, ctx.near, prep.width, prep.height, ctx.offset)


def _band_spans(prep: PreparedScene, row0: int, row1: int, samples: int, seed: int, ctx: _BandContext, *, cull=True):
    """The samples of rows ``row0 .. row1 - 1`` and, per row, the span of columns the cull shoots (compiled path).

    Returns ``rows, cols`` ((n,) float64 sample positions; empty with one
    sample, the pixel centres) and ``first, last`` ((row1 - row0,) int64).
    """
    rows = cols = np.empty(0)
    if samples > 1:
        rows, cols = pixel_samples(row0, row1, prep.width, samples, seed)
    first = np.zeros(row1 - row0, np.int64)
    last = np.full(row1 - row0, prep.width, np.int64)
    if cull and ctx.bounds is not None:
        ctx.kern.ray_spans(*_view(prep, ctx), row0, row1, ctx.rect, samples, rows, cols, ctx.bounds, first, last)
    return rows, cols, first, last


def _film_numpy(prep, surf, ambient, diffuse, specular, samples, count, out: Frame) -> None:
    """Box-filter a band's samples into its pixels: what ``kernels_numba.film`` does in one loop."""
    n_rays = count * samples
    _, _, w = prep.scene.camera.basis()
    cam_rel = prep.scene.camera.eye - prep.origin
    depth_hit = (cam_rel - surf.point) @ w  # distance in front of the eye along -w

    def gather(values: np.ndarray, fill: float) -> np.ndarray:
        full = np.full((n_rays, *values.shape[1:]), fill, dtype=np.float64)
        full[surf.lanes] = values
        return full.reshape((count, samples, *values.shape[1:]))

    hit = np.zeros(n_rays, bool)
    hit[surf.lanes] = True
    coverage = hit.reshape(count, samples).mean(axis=1)
    amb = gather(ambient, 0.0).mean(axis=1)
    dif = gather(diffuse, 0.0).mean(axis=1)
    spe = gather(specular, 0.0).mean(axis=1)
    out.color[:] = amb + dif + spe + (1.0 - coverage)[:, None] * prep.scene.image.background
    out.alpha[:] = coverage
    out.depth[:] = gather(depth_hit, np.inf).min(axis=1)
    out.normal[:] = _unit(gather(surf.normal, 0.0).sum(axis=1), np.zeros((count, 3)))
    out.ambient[:] = amb
    out.diffuse[:] = dif
    out.specular[:] = spe


def _band_views(frame: Frame, row0: int, row1: int) -> Frame:
    """Rows ``row0 .. row1 - 1`` of every pass as (pixels, ...) views, for the film to fill."""
    return frame.rows(row0, row1).map(lambda a: a.reshape((row1 - row0) * a.shape[1], *a.shape[2:]))


def direct_arguments(
    prep: PreparedScene, ctx: _BandContext, row0: int, row1: int, first: np.ndarray, last: np.ndarray, out: Frame
) -> tuple:
    """The arguments of ``kernels_numba.render_band_direct`` for rows ``row0 .. row1 - 1`` into the band views ``out``.

    The passes go flat (RGB as (3 N,)), as the kernel takes them.
    """
    return (
        ctx.direct_scene, *_view(prep, ctx), row0, row1, first, last,
        prep.accel.normal_matrices, prep.offsets, prep.vertex_normals, prep.flat, prep.material,
        prep.vertices, prep.faces, prep.placement, prep.curved, ctx.curve,
        prep.rho_a, prep.rho_d, prep.rho_s, prep.alpha, ctx.power, ctx.total_ambient, ctx.codes, ctx.table,
        ctx.basis[2], prep.scene.image.background,
        out.color.reshape(-1), out.alpha, out.depth, out.normal.reshape(-1), out.ambient.reshape(-1),
        out.diffuse.reshape(-1), out.specular.reshape(-1),
    )  # fmt: skip


def _render_band(
    prep: PreparedScene,
    frame: Frame,
    row0: int,
    row1: int,
    samples: int,
    seed: int,
    *,
    local: bool = False,
    ctx: _BandContext | None = None,
) -> None:
    """Render rows ``row0 .. row1 - 1`` into ``frame`` (or, with ``local``, into all of a band-sized frame).

    Every pixel of every pass is written but ``uv``, which only a textured
    scene writes: in an untextured one it must be 0 already
    (:meth:`Frame.allocate` gives zeros; :func:`raycaster.schedule.render`
    clears a frame it is given).
    """
    ctx = ctx or _context(prep)
    out = _band_views(frame, 0, row1 - row0) if local else _band_views(frame, row0, row1)
    if ctx.direct_scene is not None and samples == 1:
        _, _, first, last = _band_spans(prep, row0, row1, samples, seed, ctx)
        ctx.kern.render_band_direct(*direct_arguments(prep, ctx, row0, row1, first, last, out))
        return  # an untextured scene (the only kind this path sees): its uv pass stays 0
    origins, directions, first, last = _band_rays(prep, row0, row1, samples, seed, ctx)
    if origins.shape[0] == 0:  # culled whole
        out.fill_misses(prep.scene.image.background)
        return
    _shade_rays(prep, ctx, origins, directions, samples, out, spans=None if first is None else (first, last))


def _shade_rays(
    prep: PreparedScene,
    ctx: _BandContext,
    origins,
    directions,
    samples: int,
    out: Frame,
    *,
    spans: tuple[np.ndarray, np.ndarray] | None = None,
) -> None:
    """Trace, shade and box-filter float32 rays into the (pixels, ...) passes ``out``.

    With ``spans = (first, last)`` (compiled path only), ``out`` holds rows of
    ``prep.width`` pixels and the rays are those of columns ``first[i] ..
    last[i] - 1`` of row ``i``, every other pixel a miss; without, the rays are
    ``samples`` per pixel of ``out``.

    Scenes with curved primitive parts, and every scene without numba, go through
    :func:`trace` and :func:`shade_surface`, the functions :func:`shade_ray`
    calls. Other scenes take the fused loop ``kernels_numba.render_band``, which
    ``tests/test_performance_paths.py`` holds to the same answers.
    """
    kern = ctx.kern
    count = out.alpha.shape[0]
    if spans is None:
        first, last, width = np.zeros(1, np.int64), np.full(1, count, np.int64), count
    else:
        (first, last), width = spans, prep.width
    eye, w, background = ctx.offset, ctx.basis[2], prep.scene.image.background
    if ctx.fused:
        hits = prep.accel.run(origins, directions)
        kern.render_band(
            samples, hits["geomID"], hits["primID"], hits["u"], hits["v"], hits["Ng"], hits["tfar"],
            origins, directions, prep.offsets, prep.vertex_normals, prep.flat, prep.curved, prep.material,
            prep.rho_a, prep.rho_d, prep.rho_s, prep.alpha, ctx.power, ctx.total_ambient, ctx.codes, ctx.table,
            eye, w, background, first, last, width, prep.vertices, prep.faces, prep.placement, ctx.curve,
            out.color, out.alpha, out.depth, out.normal, out.ambient, out.diffuse, out.specular,
        )  # fmt: skip
        return  # untextured: the uv pass stays 0
    surf = trace(prep, origins, directions, curve=ctx.curve)
    ambient, diffuse, specular, _ = shade_surface(prep, surf, directions, ctx=ctx)
    _film_uv(surf, samples, count, out, None if spans is None else (first, last, width))
    if kern is None:
        _film_numpy(prep, surf, ambient, diffuse, specular, samples, count, out)
        return
    kern.film(
        samples, surf.lanes, surf.point, surf.normal, ambient, diffuse, specular, eye, w, background,
        first, last, width,
        out.color, out.alpha, out.depth, out.normal, out.ambient, out.diffuse, out.specular,
    )  # fmt: skip


def _film_uv(surf: SurfaceHits, samples: int, count: int, out: Frame, spans) -> None:
    """The ``uv`` pass of a band: per pixel, the mean UV of its samples that hit (0 where none did, or no UVs).

    ``spans``: ``(first, last, width)`` when the rays are those of the cull's
    spans (as :func:`_shade_rays` says), else None (``samples`` rays per pixel).
    """
    if surf.uv is None:
        out.uv[:] = 0.0
        return
    if spans is None:
        pixel = surf.lanes // samples
    else:
        first, last, width = spans
        per_row = (last - first).astype(np.int64)
        rows = np.repeat(np.arange(per_row.shape[0]), per_row)
        starts = np.repeat(np.cumsum(per_row) - per_row, per_row)
        cols = np.arange(rows.shape[0]) - starts + np.repeat(first, per_row)
        pixel = (rows * width + cols)[surf.lanes // samples]
    hits = np.bincount(pixel, minlength=count)
    for c in range(2):
        total = np.bincount(pixel, weights=surf.uv[:, c], minlength=count)
        out.uv[:, c] = np.divide(total, hits, out=np.zeros(count), where=hits > 0)


#: The largest integral shininess the compiled loops raise to by repeated squaring.
MAX_SQUARED_POWER = 1024


def specular_powers(prep: PreparedScene) -> np.ndarray:
    """How the compiled loops take each material's ``phong ** alpha``.

    Parameters
    ----------
    prep : PreparedScene
        Its ``alpha`` (K,) and ``rho_s`` (K, 3) material tables.

    Returns
    -------
    (K,) int64
        -2 where ``rho_s`` is zero (no specular term, no power at all); the
        integer ``alpha`` where it is integral and at most
        :data:`MAX_SQUARED_POWER` (by repeated squaring, see
        ``kernels_numba._power``); -1 otherwise (libm's pow).
    """
    alpha = prep.alpha
    integral = (alpha == np.floor(alpha)) & (alpha >= 0) & (alpha <= MAX_SQUARED_POWER)
    power = np.where(integral, np.where(integral, alpha, 0).astype(np.int64), -1)
    return np.where(np.any(prep.rho_s != 0, axis=1), power, -2).astype(np.int64)


def _total_ambient(prep: PreparedScene) -> np.ndarray:
    """The sum of every light's ``I_a``: the lecture's ambient term ignores where lights are."""
    return sum((light.ambient for light in prep.lights), np.zeros(3))
