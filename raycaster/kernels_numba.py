"""The compiled loops (numba); imported by :func:`raycaster.kernels.get` only.

The maths lives in per-lane functions, written once: :func:`exact_hit` (a
hit's triangle met again in float64) inside :func:`surface_core` (the surface
record of one hit, which :func:`surface_point_uv` gathers the triangle for),
:func:`refine_lane` (a hit on a curved primitive part moved onto its quadric),
:func:`_toward_light` and :func:`_phong` (the lecture's model for one light,
which :func:`shade_lane` sums over every light) and :func:`_write_pixel` (the
box filter's last step). Every compiled path is a loop around them:

- :func:`surface`, :func:`shade` and :func:`film`, the unfused stages of
  :func:`raycaster.integrator.trace` and :func:`~raycaster.integrator.shade_surface`
  (and of :func:`raycaster.single_ray.shade_ray`);
- :func:`render_band`, the three in one call per band of traced rays, for
  untextured scenes (a hit on a primitive's curved part is refined onto its
  quadric by :func:`refine_lane`, on every compiled path);
- :func:`render_band_direct`, camera ray to film per pixel with Embree called on
  packets of eight from the loop (the ``embree`` backend at one sample per pixel).

So every path gives the same image to the bit (``tests/test_performance_paths.py``
holds them to that and to the numpy code, which each function names and
transcribes). An earlier :func:`render_band` wrote the Phong terms out three
more times, once per light type, in structure-of-arrays passes that LLVM
vectorised; that was at most about 10 % faster on its paths and is gone, so
that the model is written once here (and once in numpy, :mod:`raycaster.shading`).

No ``fastmath``: the loops must round as the numpy code does. The one exception
is :func:`_power`, which raises to an integral shininess by repeated squaring
instead of libm's ``pow`` (relative error about 1e-13 at most).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .accel import capi
from .accel.embree import world_normal
from .lights import AMBIENT, DIRECTIONAL, SPOT
from .shapes import QUADRIC_CYLINDER, QUADRIC_SPHERE

jit = njit(nogil=True, cache=True, error_model="numpy")
inline = njit(nogil=True, cache=True, error_model="numpy", inline="always")


@inline
def _centre_xs(window, width):
    """(width,) float64: the window ``x`` of each column's pixel centre."""
    left, right = window[0], window[1]
    xs = np.empty(width)
    for c in range(width):
        xs[c] = left + (right - left) * ((c + 0.5) / width)
    return xs


@jit
def camera_rays(perspective, basis, window, near, width, height, offset, rows, cols, origins, directions):
    """Rays through positions ``(rows, cols)`` (pixel units); ``basis`` rows are ``u, v, w``."""
    left, right, bottom, top = window[0], window[1], window[2], window[3]
    nwx, nwy, nwz = near * basis[2, 0], near * basis[2, 1], near * basis[2, 2]
    for i in range(rows.shape[0]):
        x = left + (right - left) * (cols[i] / width)
        y = top - (top - bottom) * (rows[i] / height)
        ox, oy, oz, dx, dy, dz = _window_ray(
            perspective, basis, x, y * basis[1, 0], y * basis[1, 1], y * basis[1, 2], nwx, nwy, nwz, offset
        )
        origins[i, 0], origins[i, 1], origins[i, 2] = ox, oy, oz
        directions[i, 0], directions[i, 1], directions[i, 2] = dx, dy, dz


@inline
def _window_ray(perspective, basis, x, yx, yy, yz, nwx, nwy, nwz, offset):
    """The float32 camera ray ``(origin, direction)`` through the window point ``x u + y v``.

    :meth:`Camera.generate_rays` (``relative=True``) plus ``offset``, term for
    term, in float64 and rounded once; the caller passes ``y v`` as ``(yx, yy,
    yz)`` and ``near w`` as ``nw``, which a row of pixels shares.
    """
    if perspective:
        dx = x * basis[0, 0] + yx - nwx
        dy = x * basis[0, 1] + yy - nwy
        dz = x * basis[0, 2] + yz - nwz
        # One division and three products, as generate_rays scales by the reciprocal norm.
        inv = 1.0 / math.sqrt(dx * dx + dy * dy + dz * dz)
        return (
            np.float32(offset[0]), np.float32(offset[1]), np.float32(offset[2]),
            np.float32(dx * inv), np.float32(dy * inv), np.float32(dz * inv),
        )  # fmt: skip
    return (
        np.float32(x * basis[0, 0] + yx + offset[0]),
        np.float32(x * basis[0, 1] + yy + offset[1]),
        np.float32(x * basis[0, 2] + yz + offset[2]),
        np.float32(-basis[2, 0]), np.float32(-basis[2, 1]), np.float32(-basis[2, 2]),
    )  # fmt: skip


@jit
def centre_rays(perspective, basis, window, near, width, height, offset, row0, row1, first, last, origins, directions):
    """Rays through the pixel centres of rows ``row0 .. row1 - 1``, row-major.

    Row ``row0 + i`` gets rays for its columns ``first[i] .. last[i] - 1`` only
    (:func:`ray_spans`).

    :func:`_window_ray` (so bit for bit the rays of :func:`camera_rays` at the
    centres), with what a row or a column shares worked out once: the inner
    loop is then branch-free and numba vectorises it.
    """
    top, bottom = window[3], window[2]
    xs = _centre_xs(window, width)
    vx, vy, vz = basis[1, 0], basis[1, 1], basis[1, 2]
    nwx, nwy, nwz = near * basis[2, 0], near * basis[2, 1], near * basis[2, 2]
    i = 0
    for r in range(row0, row1):
        c0, c1 = first[r - row0], last[r - row0]
        i -= c0  # so that i + c is the ray of column c
        y = top - (top - bottom) * ((r + 0.5) / height)
        yx, yy, yz = y * vx, y * vy, y * vz
        # One loop per projection, each branch-free once _window_ray is inlined
        # with the projection fixed, so that numba vectorises it.
        if perspective:
            for c in range(c0, c1):
                ox, oy, oz, dx, dy, dz = _window_ray(True, basis, xs[c], yx, yy, yz, nwx, nwy, nwz, offset)
                origins[i + c, 0], origins[i + c, 1], origins[i + c, 2] = ox, oy, oz
                directions[i + c, 0], directions[i + c, 1], directions[i + c, 2] = dx, dy, dz
        else:
            for c in range(c0, c1):
                ox, oy, oz, dx, dy, dz = _window_ray(False, basis, xs[c], yx, yy, yz, nwx, nwy, nwz, offset)
                origins[i + c, 0], origins[i + c, 1], origins[i + c, 2] = ox, oy, oz
                directions[i + c, 0], directions[i + c, 1], directions[i + c, 2] = dx, dy, dz
        i += c1


@inline
def _may_hit(ox, oy, oz, dx, dy, dz, bounds):
    """Whether the half-line ``o + t d``, ``t >= 0``, meets one of the boxes and spheres of ``bounds``.

    ``bounds`` rows are ``lo (3), hi (3), centre (3), radius``: a box and a
    sphere around the same triangles; a ray that misses either misses them.
    """
    dd = dx * dx + dy * dy + dz * dz
    for j in range(bounds.shape[0]):
        cx, cy, cz = bounds[j, 6] - ox, bounds[j, 7] - oy, bounds[j, 8] - oz
        cc = cx * cx + cy * cy + cz * cz
        cd = cx * dx + cy * dy + cz * dz
        rr = bounds[j, 9] * bounds[j, 9]
        # From outside the sphere, the nearest point of the half-line is either
        # its origin (when the centre is behind) or the foot of the perpendicular.
        if cc > rr and (cd <= 0.0 or cc - cd * cd / dd > rr):
            continue
        # The slab test; t0 <= t1 at the end is a non-empty overlap with t >= 0.
        t0, t1 = 0.0, np.inf
        for a in range(3):
            o = ox if a == 0 else (oy if a == 1 else oz)
            d = dx if a == 0 else (dy if a == 1 else dz)
            lo, hi = bounds[j, a], bounds[j, 3 + a]
            if d == 0.0:
                if o < lo or o > hi:
                    t0 = np.inf
            else:
                ta, tb = (lo - o) / d, (hi - o) / d
                t0 = max(t0, min(ta, tb))
                t1 = min(t1, max(ta, tb))
        if t0 <= t1:
            return True
    return False


@jit
def _plane_misses(perspective, basis, near, offset, y, bounds, j):
    """Signed distance, over the radius, from sphere ``j`` to the plane of the rays at window height ``y``.

    A perspective row's rays lie in the plane through the COP spanned by ``u``
    and ``y v - near w``, whose normal is ``near v + y w``; an orthographic row's
    in the plane ``(p - eye) . v = y``. Greater than 1 or less than -1: the plane
    misses the sphere, on that side.
    """
    cx, cy, cz = bounds[j, 6] - offset[0], bounds[j, 7] - offset[1], bounds[j, 8] - offset[2]
    cv = cx * basis[1, 0] + cy * basis[1, 1] + cz * basis[1, 2]
    if perspective:
        cw = cx * basis[2, 0] + cy * basis[2, 1] + cz * basis[2, 2]
        distance = (near * cv + y * cw) / math.sqrt(near * near + y * y)
    else:
        distance = cv - y
    return distance / bounds[j, 9]


@jit
def _row_may_hit(perspective, basis, near, offset, y0, y1, bounds):
    """Whether a ray at a window height between ``y0`` and ``y1`` can hit one of the spheres of ``bounds``.

    The planes of the heights between are a wedge; a sphere on the same side
    of both of its planes, and clear of them, is outside it.
    """
    for j in range(bounds.shape[0]):
        a = _plane_misses(perspective, basis, near, offset, y0, bounds, j)
        b = _plane_misses(perspective, basis, near, offset, y1, bounds, j)
        if not ((a > 1.0 and b > 1.0) or (a < -1.0 and b < -1.0)):
            return True
    return False


@jit
def _scan(
    perspective, basis, window, near, width, height, offset, row, i, col, stop, step, samples, rows, cols, bounds
):
    """The first column from ``col`` towards ``stop`` (exclusive) by ``step`` with a sample that may hit; else ``stop``.

    Tests :func:`_window_ray`'s rays of row ``row`` (band row ``i``) in float64, not
    normalised (the same lines), with :func:`_may_hit`. One call scans a whole
    row end: a call per pixel cost several times the test itself.
    """
    left, right, bottom, top = window[0], window[1], window[2], window[3]
    ux, uy, uz = basis[0, 0], basis[0, 1], basis[0, 2]
    vx, vy, vz = basis[1, 0], basis[1, 1], basis[1, 2]
    wx, wy, wz = basis[2, 0], basis[2, 1], basis[2, 2]
    while col != stop:
        for k in range(samples):
            if samples == 1:
                y_pos, x_pos = row + 0.5, col + 0.5
            else:
                p = (i * width + col) * samples + k
                y_pos, x_pos = rows[p], cols[p]
            x = left + (right - left) * (x_pos / width)
            y = top - (top - bottom) * (y_pos / height)
            if perspective:
                ox, oy, oz = offset[0], offset[1], offset[2]
                dx, dy, dz = x * ux + y * vx - near * wx, x * uy + y * vy - near * wy, x * uz + y * vz - near * wz
            else:
                ox, oy, oz = x * ux + y * vx + offset[0], x * uy + y * vy + offset[1], x * uz + y * vz + offset[2]
                dx, dy, dz = -wx, -wy, -wz
            if _may_hit(ox, oy, oz, dx, dy, dz, bounds):
                return col
        col += step
    return stop


@jit
def ray_spans(
    perspective, basis, window, near, width, height, offset, row0, row1, rect, samples, rows, cols, bounds,
    first, last,
):  # fmt: skip
    """Per row of a band, the columns worth shooting: ``first[i] .. last[i] - 1`` for row ``row0 + i``.

    A row outside ``rect = (row0, row1, col0, col1)``, the screen rectangle of
    the boxes, or whose rays' plane misses every sphere (:func:`_row_may_hit`),
    gets none. Any other is scanned in from both ends of the rectangle to its
    first pixel with a sample ray that can hit ``bounds`` (:func:`_may_hit`).
    The rays of a row lie in one plane (or a thin wedge, jittered), and the
    bounds are convex, so a row's possible hits are one span, or nearly: the
    pixels between are shot whether they can hit or not. ``rows``, ``cols``:
    the band's sample positions when ``samples > 1``.
    """
    bottom, top = window[2], window[3]
    for r in range(row0, row1):
        i = r - row0
        a, b = 0, 0
        # Samples of row r lie at heights r .. r + 1 (its centre, with one).
        y0 = top - (top - bottom) * ((r + (0.5 if samples == 1 else 0.0)) / height)
        y1 = top - (top - bottom) * ((r + (0.5 if samples == 1 else 1.0)) / height)
        if rect[0] <= r < rect[1] and _row_may_hit(perspective, basis, near, offset, y0, y1, bounds):
            view = (perspective, basis, window, near, width, height, offset, r, i)
            a = _scan(*view, rect[2], rect[3], 1, samples, rows, cols, bounds)
            b = _scan(*view, rect[3] - 1, a - 1, -1, samples, rows, cols, bounds) + 1
        first[i], last[i] = a, b


@inline
def _corners(g, k, vertices, faces, vertex_normals, placement):
    """Triangle ``g``'s object-space corners (9), its corner normals in float64 (9), object ``k``'s placement (12)."""
    a, b, c = faces[g, 0], faces[g, 1], faces[g, 2]
    v, n, m = vertices, vertex_normals, placement[k]
    corners = (v[a, 0], v[a, 1], v[a, 2], v[b, 0], v[b, 1], v[b, 2], v[c, 0], v[c, 1], v[c, 2])
    normals = (
        np.float64(n[a, 0]), np.float64(n[a, 1]), np.float64(n[a, 2]),
        np.float64(n[b, 0]), np.float64(n[b, 1]), np.float64(n[b, 2]),
        np.float64(n[c, 0]), np.float64(n[c, 1]), np.float64(n[c, 2]),
    )  # fmt: skip
    place = (
        m[0, 0], m[0, 1], m[0, 2], m[0, 3], m[1, 0], m[1, 1], m[1, 2], m[1, 3], m[2, 0], m[2, 1], m[2, 2], m[2, 3]
    )  # fmt: skip
    return corners, normals, place


@inline
def exact_hit(ox, oy, oz, dx, dy, dz, corners, m, t, u, v, gx, gy, gz):
    """The hit triangle met by the ray ``o + t d`` again, in float64: ``t, u, v, Ng``.

    The numpy body of ``raycaster.integrator._exact_hits``. Embree answers in
    float32, in whatever frame its BVH holds the triangle (the eye's, or the
    shape's own under an instance); this answer depends on neither, so both
    backends shade a hit alike. The triangle's corners are its object-space
    float64 ``corners`` placed by ``m`` (:func:`_corners`) into the eye's
    frame; Moller-Trumbore then gives ``t``, ``u`` and ``v``, and ``Ng`` is
    ``(p1 - p0) x (p2 - p0)``. Where the ray lies in the triangle's plane, or an
    answer is not finite, Embree's (the arguments) stand.

    Written without branches (each choice a select), so that a loop over a
    packet's lanes vectorises (:func:`_packet_surface`).
    """
    ax, ay, az, bx, by, bz, cx, cy, cz = corners
    m00, m01, m02, m03, m10, m11, m12, m13, m20, m21, m22, m23 = m
    p0x = m00 * ax + m01 * ay + m02 * az + m03
    p0y = m10 * ax + m11 * ay + m12 * az + m13
    p0z = m20 * ax + m21 * ay + m22 * az + m23
    p1x = m00 * bx + m01 * by + m02 * bz + m03
    p1y = m10 * bx + m11 * by + m12 * bz + m13
    p1z = m20 * bx + m21 * by + m22 * bz + m23
    p2x = m00 * cx + m01 * cy + m02 * cz + m03
    p2y = m10 * cx + m11 * cy + m12 * cz + m13
    p2z = m20 * cx + m21 * cy + m22 * cz + m23
    e1x, e1y, e1z = p1x - p0x, p1y - p0y, p1z - p0z
    e2x, e2y, e2z = p2x - p0x, p2y - p0y, p2z - p0z
    hx, hy, hz = dy * e2z - dz * e2y, dz * e2x - dx * e2z, dx * e2y - dy * e2x
    det = e1x * hx + e1y * hy + e1z * hz
    sx, sy, sz = ox - p0x, oy - p0y, oz - p0z
    qx, qy, qz = sy * e1z - sz * e1y, sz * e1x - sx * e1z, sx * e1y - sy * e1x
    inv = 1.0 / det
    t2 = (e2x * qx + e2y * qy + e2z * qz) * inv
    u2 = (sx * hx + sy * hy + sz * hz) * inv
    v2 = (dx * qx + dy * qy + dz * qz) * inv
    # |x| < inf is isfinite(x) (False for NaN too), as a compare that vectorises.
    ok = (det != 0.0) & (abs(t2) < np.inf) & (abs(u2) < np.inf) & (abs(v2) < np.inf)
    t = t2 if ok else t
    u = u2 if ok else u
    v = v2 if ok else v
    nx, ny, nz = e1y * e2z - e1z * e2y, e1z * e2x - e1x * e2z, e1x * e2y - e1y * e2x
    ok = (abs(nx) < np.inf) & (abs(ny) < np.inf) & (abs(nz) < np.inf) & ((nx != 0.0) | (ny != 0.0) | (nz != 0.0))
    gx = nx if ok else gx
    gy = ny if ok else gy
    gz = nz if ok else gz
    return t, u, v, gx, gy, gz


@inline
def surface_core(ox, oy, oz, dx, dy, dz, t, u, v, gx, gy, gz, corners, normals, m, flat):
    """The surface record of one hit from its gathered data (:func:`_corners`), without branches.

    ``t, u, v, g``: Embree's answer (float64); ``flat``: the triangle's flag.
    Returns ``t, point (3), shading normal (3), geometric normal (3), u, v``,
    both normals turned to face the viewer; the body of :func:`surface_point_uv`
    but for the refinement onto a quadric.
    """
    vx, vy, vz = -dx, -dy, -dz
    t, u, v, gx, gy, gz = exact_hit(ox, oy, oz, dx, dy, dz, corners, m, t, u, v, gx, gy, gz)
    # Unit geometric normal; a zero or non-finite one falls back to v.
    length = math.sqrt(gx * gx + gy * gy + gz * gz)
    ok = (length > 0.0) & (length < np.inf)
    inv = 1.0 / length
    gx = gx * inv if ok else vx
    gy = gy * inv if ok else vy
    gz = gz * inv if ok else vz
    # The interpolated vertex normals at the hit (float32 as stored, in float64).
    n0x, n0y, n0z, n1x, n1y, n1z, n2x, n2y, n2z = normals
    w0 = 1.0 - u - v
    ix = w0 * n0x + u * n1x
    ix = ix + v * n2x
    iy = w0 * n0y + u * n1y
    iy = iy + v * n2y
    iz = w0 * n0z + u * n1z
    iz = iz + v * n2z
    length = math.sqrt(ix * ix + iy * iy + iz * iz)
    # A zero interpolated normal has no direction: keep the triangle's own.
    ok = (length > 0.0) & (length < np.inf) & (not flat)
    inv = 1.0 / length
    sx = ix * inv if ok else gx
    sy = iy * inv if ok else gy
    sz = iz * inv if ok else gz
    # Two-sided surfaces: turn both normals to face the viewer.
    f = -1.0 if gx * vx + gy * vy + gz * vz < 0.0 else 1.0
    px = ox + t * dx
    py = oy + t * dy
    pz = oz + t * dz
    return t, px, py, pz, sx * f, sy * f, sz * f, gx * f, gy * f, gz * f, u, v


# -- Curved primitive parts: hits moved onto the true quadric ---------------------------------


@inline
def _roots_lane(a, b, c):
    """:func:`raycaster.shapes._roots` of one ray: the roots of ``a t^2 + 2 b t + c``, smaller first, NaN if none."""
    disc = math.sqrt(max(b * b - a * c, 0.0))
    q = -(b + math.copysign(disc, b))
    t0 = q / a
    t1 = c / q
    if not math.isfinite(t0):
        t0 = np.nan
    if not math.isfinite(t1):
        t1 = np.nan
    # np.fmin / np.fmax: a NaN loses to a number.
    if math.isnan(t0):
        return t1, t1
    if math.isnan(t1):
        return t0, t0
    return min(t0, t1), max(t0, t1)


@inline
def _first_root_lane(near, far, ok_near, ok_far, t_hint):
    """:func:`raycaster.shapes._first_root` of one ray (``ok_*``: that root lies on the surface)."""
    ok_near = ok_near and near > 0.0
    ok_far = ok_far and far > 0.0
    closest = far if abs(far - t_hint) < abs(near - t_hint) else near
    if math.isnan(closest):
        closest = far if math.isnan(near) else near
    if math.isnan(closest):
        closest = t_hint
    if ok_near:
        return near
    if ok_far:
        return far
    return closest


@inline
def refine_lane(curve, k, ox, oy, oz, dx, dy, dz, t_hint):
    """A hit on a curved part of object ``k``'s primitive moved onto its quadric: ``t`` and the world normal.

    The compiled ``raycaster.integrator._refine_curved`` of one ray and the
    shape's ``refine`` (:class:`raycaster.shapes.Sphere`, ``Cylinder``,
    ``Cone``) in the same steps: the camera-relative ray (float64) taken into
    object space by the inverse transform, the first root ahead on the
    surface, the object-space normal there, turned into the world by the normal
    matrix, normalised and turned to face the viewer. ``curve`` is
    :func:`raycaster.integrator.curve_table`'s (rows: kind, the inverse
    transform's top three rows, the normal matrix, the origin, the shape's
    :meth:`~raycaster.shapes.Shape.quadric` parameters).
    """
    row = curve[k]
    kind = int(row[0])
    # World origin of the ray, then object space (rows 1..12: the inverse's [A | t]).
    wx, wy, wz = ox + row[22], oy + row[23], oz + row[24]
    qx = row[1] * wx + row[2] * wy + row[3] * wz + row[4]
    qy = row[5] * wx + row[6] * wy + row[7] * wz + row[8]
    qz = row[9] * wx + row[10] * wy + row[11] * wz + row[12]
    ex = row[1] * dx + row[2] * dy + row[3] * dz
    ey = row[5] * dx + row[6] * dy + row[7] * dz
    ez = row[9] * dx + row[10] * dy + row[11] * dz
    p = row[25:35]
    if kind == QUADRIC_SPHERE:
        cx, cy, cz = qx - p[0], qy - p[1], qz - p[2]
        a = ex * ex + ey * ey + ez * ez
        b = cx * ex + cy * ey + cz * ez
        c = (cx * cx + cy * cy + cz * cz) - p[3] * p[3]
        near, far = _roots_lane(a, b, c)
        t = _first_root_lane(near, far, True, True, t_hint)
        nx, ny, nz = (cx + t * ex) / p[3], (cy + t * ey) / p[3], (cz + t * ez) / p[3]
        length = math.sqrt(nx * nx + ny * ny + nz * nz)
        nx, ny, nz = nx / length, ny / length, nz / length
    elif kind == QUADRIC_CYLINDER:
        # p: base (3), unit axis (3), radius, height, capped.
        cx, cy, cz = qx - p[0], qy - p[1], qz - p[2]
        ax, ay, az = p[3], p[4], p[5]
        o_a = cx * ax + cy * ay + cz * az
        d_a = ex * ax + ey * ay + ez * az
        opx, opy, opz = cx - o_a * ax, cy - o_a * ay, cz - o_a * az
        dpx, dpy, dpz = ex - d_a * ax, ey - d_a * ay, ez - d_a * az
        qa = dpx * dpx + dpy * dpy + dpz * dpz
        qb = opx * dpx + opy * dpy + opz * dpz
        qc = (opx * opx + opy * opy + opz * opz) - p[6] * p[6]
        near, far = _roots_lane(qa, qb, qc)
        capped = p[8] != 0.0
        y0, y1 = o_a + near * d_a, o_a + far * d_a
        t = _first_root_lane(
            near, far, capped or (y0 >= 0.0 and y0 <= p[7]), capped or (y1 >= 0.0 and y1 <= p[7]), t_hint
        )
        nx, ny, nz = opx + t * dpx, opy + t * dpy, opz + t * dpz
        length = math.sqrt(nx * nx + ny * ny + nz * nz)
        nx, ny, nz = nx / length, ny / length, nz / length
    else:
        # QUADRIC_CONE; p: apex (3), unit axis (3), height h, radius r, (r / h)^2, capped.
        cx, cy, cz = qx - p[0], qy - p[1], qz - p[2]
        ax, ay, az = p[3], p[4], p[5]
        h, r, kk = p[6], p[7], p[8]
        o_a = cx * ax + cy * ay + cz * az
        d_a = ex * ax + ey * ay + ez * az
        opx, opy, opz = cx - o_a * ax, cy - o_a * ay, cz - o_a * az
        dpx, dpy, dpz = ex - d_a * ax, ey - d_a * ay, ez - d_a * az
        qa = (dpx * dpx + dpy * dpy + dpz * dpz) - kk * d_a * d_a
        qb = (opx * dpx + opy * dpy + opz * dpz) - kk * o_a * d_a
        qc = (opx * opx + opy * opy + opz * opz) - kk * o_a * o_a
        near, far = _roots_lane(qa, qb, qc)
        low = -np.inf if p[9] != 0.0 else -h
        y0, y1 = o_a + near * d_a, o_a + far * d_a
        t = _first_root_lane(near, far, y0 <= 0.0 and y0 >= low, y1 <= 0.0 and y1 >= low, t_hint)
        sx, sy, sz = opx + t * dpx, opy + t * dpy, opz + t * dpz
        length = math.sqrt(sx * sx + sy * sy + sz * sz)
        if length > 0.0:
            sx, sy, sz = sx / length, sy / length, sz / length
        else:
            sx, sy, sz = 0.0, 0.0, 0.0
        # Cone._side_normal: h * radial + r * axis, normalised.
        nx, ny, nz = h * sx + r * ax, h * sy + r * ay, h * sz + r * az
        length = math.sqrt(nx * nx + ny * ny + nz * nz)
        nx, ny, nz = nx / length, ny / length, nz / length
    # transform_normals: the inverse transpose (rows 13..21), then unit length (zero stays zero).
    mx = row[13] * nx + row[14] * ny + row[15] * nz
    my = row[16] * nx + row[17] * ny + row[18] * nz
    mz = row[19] * nx + row[20] * ny + row[21] * nz
    length = math.sqrt(mx * mx + my * my + mz * mz)
    if length > 0.0:
        mx, my, mz = mx / length, my / length, mz / length
    else:
        mx, my, mz = 0.0, 0.0, 0.0
    if mx * dx + my * dy + mz * dz > 0.0:
        mx, my, mz = -mx, -my, -mz
    return t, mx, my, mz


@inline
def surface_point_uv(
    k, prim, t, u, v, gx, gy, gz, ox, oy, oz, dx, dy, dz, offsets, vertex_normals, flat, vertices, faces, placement,
    curved, curve,
):  # fmt: skip
    """The surface record of one hit: the numpy body of ``raycaster.integrator._surface_numpy``.

    ``k, prim``: the object and its triangle Embree reports; ``t, u, v, g``:
    its answer (float64), met again in float64 (:func:`exact_hit`); ``o, d``:
    the ray (float64 of the float32 traced). Returns ``g, t, point (3),
    shading normal (3), geometric normal (3), u, v``: ``g`` the global
    triangle index, both normals turned to face the viewer, ``u, v`` the
    barycentrics on ``faces[g]`` (for texture coordinates).
    """
    g = offsets[k] + prim
    corners, normals, m = _corners(g, k, vertices, faces, vertex_normals, placement)
    t, px, py, pz, sx, sy, sz, gx, gy, gz, u, v = surface_core(
        ox, oy, oz, dx, dy, dz, t, u, v, gx, gy, gz, corners, normals, m, flat[g]
    )
    if curved[g]:
        # On a primitive's curved part: the true quadric's hit and normal
        # (the geometric normal stays the triangle's, as in the numpy path).
        t, sx, sy, sz = refine_lane(curve, k, ox, oy, oz, dx, dy, dz, t)
        px = ox + t * dx
        py = oy + t * dy
        pz = oz + t * dz
    return g, t, px, py, pz, sx, sy, sz, gx, gy, gz, u, v


@inline
def surface_lane(
    i, geom, prim, bu, bv, ng, tfar, origins, directions, offsets, vertex_normals, flat, vertices, faces, placement,
    curved, curve,
):  # fmt: skip
    """:func:`surface_point_uv` of hit ray ``i`` of a band's hit arrays (Embree's answers, float32)."""
    return surface_point_uv(
        geom[i], prim[i], np.float64(tfar[i]), np.float64(bu[i]), np.float64(bv[i]),
        np.float64(ng[i, 0]), np.float64(ng[i, 1]), np.float64(ng[i, 2]),
        np.float64(origins[i, 0]), np.float64(origins[i, 1]), np.float64(origins[i, 2]),
        np.float64(directions[i, 0]), np.float64(directions[i, 1]), np.float64(directions[i, 2]),
        offsets, vertex_normals, flat, vertices, faces, placement, curved, curve,
    )  # fmt: skip


@inline
def _spot(sx, sy, sz, table, j):
    """:func:`raycaster.lights.spot_factor` of light ``j`` for the unit vector ``s`` towards it."""
    cos_theta = -(sx * table[j, 3] + sy * table[j, 4] + sz * table[j, 5])
    cos_theta = min(max(cos_theta, -1.0), 1.0)
    theta_deg = math.degrees(math.acos(cos_theta))
    cutoff, exponent, penumbra = table[j, 15], table[j, 16], table[j, 17]
    spot = 1.0 if theta_deg <= cutoff else 0.0
    if exponent != 0.0:
        spot *= max(cos_theta, 0.0) ** exponent
    if penumbra > 0.0:
        ts = min(max((theta_deg - (cutoff - penumbra)) / penumbra, 0.0), 1.0)
        spot *= 1.0 - ts * ts * (3.0 - 2.0 * ts)
    # A zero s (light on the point) has no direction: no spot light there.
    if sx == 0.0 and sy == 0.0 and sz == 0.0:
        spot = 0.0
    return spot


@inline
def _power(x, a, power):
    """``x ** a`` for ``0 < x <= 1``: by repeated squaring when ``power >= 0`` (``a`` is that integer).

    ``power`` is :func:`raycaster.integrator.specular_powers`'s code. libm's ``pow``
    was a fifth of the fused loop. Squaring's relative error is at most about
    ``n`` units in the last place for exponent ``n`` (each squaring at most
    doubles the error so far, and adds half an ulp): about 1e-13 at n = 1024,
    far below the float32 the passes are kept in.
    """
    if power < 0:
        return x**a
    result = 1.0
    n = power
    while n > 0:
        if n & 1:
            result *= x
        x *= x
        n >>= 1
    return result


@inline
def _toward_light(code, light, px, py, pz):
    """A light (:func:`_light_row`) seen from ``p``: the unit ``s`` towards it and the attenuation ``f``.

    Written with selects on ``code`` (the same for every lane of a packet), not
    branches, so that a loop over lanes vectorises; each choice is computed as
    the branch it replaces would compute it.
    """
    lx, ly, lz, ldx, ldy, ldz, kc, kl, kq = light
    tx, ty, tz = lx - px, ly - py, lz - pz
    distance = math.sqrt(tx * tx + ty * ty + tz * tz)
    inv = 1.0 / distance
    there = distance > 0.0
    # f = min(1, 1 / (kc + kl d + kq d^2)): 1 wherever the denominator is <= 1.
    denom = kc + distance * (kl + kq * distance)
    f = 1.0 / denom if denom > 1.0 else 1.0
    # A directional light: s is minus its direction, unattenuated.
    directional = code == DIRECTIONAL
    sx = -ldx if directional else (tx * inv if there else 0.0)
    sy = -ldy if directional else (ty * inv if there else 0.0)
    sz = -ldz if directional else (tz * inv if there else 0.0)
    return sx, sy, sz, 1.0 if directional else f


@inline
def _light_row(table, j):
    """What :func:`_toward_light` reads of light ``j``: position, direction, attenuation (9 floats)."""
    return (
        table[j, 0], table[j, 1], table[j, 2], table[j, 3], table[j, 4], table[j, 5],
        table[j, 12], table[j, 13], table[j, 14],
    )  # fmt: skip


@inline
def _phong(sx, sy, sz, nx, ny, nz, vx, vy, vz):
    """The lecture's two cosines for one light: ``max(0, s.n)`` and ``max(0, r.v)`` (0 where ``s.n <= 0``)."""
    n_dot_s = sx * nx + sy * ny + sz * nz
    # max(x, 0.0) and min(x, 1.0) as Python (and numba) define them, x unless the
    # other is strictly beyond it (a NaN x stays), written as selects: numba's
    # builtin max and min kept LLVM from vectorising the packet's light loop.
    lambert = 0.0 if n_dot_s < 0.0 else n_dot_s
    # r = 2 (n.s) n - s: the mirror direction of s about n.
    rx = 2.0 * n_dot_s * nx - sx
    ry = 2.0 * n_dot_s * ny - sy
    rz = 2.0 * n_dot_s * nz - sz
    r_dot_v = rx * vx + ry * vy + rz * vz
    clipped = 0.0 if r_dot_v < 0.0 else r_dot_v
    clipped = 1.0 if clipped > 1.0 else clipped
    phong = clipped if n_dot_s > 0.0 else 0.0
    return lambert, phong


@inline
def shade_lane(px, py, pz, nx, ny, nz, vx, vy, vz, q, rho_a, rho_d, rho_s, alpha, power, total_ambient, codes, table):
    """:func:`raycaster.shading.phong_model` at one point, for every light, in float64.

    ``q`` is the material index; ``power[q]`` is -2 where its ``rho_s`` is zero, else
    how ``phong ** alpha`` is taken (:func:`_power`).
    Returns the ambient, diffuse and specular RGB (9 floats). :func:`_packet_shade`
    does the same for the 8 lanes of a packet at once, from the same pieces.
    """
    ar = rho_a[q, 0] * total_ambient[0]
    ag = rho_a[q, 1] * total_ambient[1]
    ab = rho_a[q, 2] * total_ambient[2]
    a = alpha[q]
    dr, dg, db = 0.0, 0.0, 0.0
    sr, sg, sb = 0.0, 0.0, 0.0
    for j in range(codes.shape[0]):
        code = codes[j]
        if code == AMBIENT:
            continue
        sx, sy, sz, f = _toward_light(code, _light_row(table, j), px, py, pz)
        spot = _spot(sx, sy, sz, table, j) if code == SPOT else 1.0
        lambert, phong = _phong(sx, sy, sz, nx, ny, nz, vx, vy, vz)
        scale = f * spot
        kd = scale * lambert
        dr += kd * (table[j, 6] * rho_d[q, 0])
        dg += kd * (table[j, 7] * rho_d[q, 1])
        db += kd * (table[j, 8] * rho_d[q, 2])
        # The pow is the dearest step: skip it where the term is 0 anyway (no
        # highlight, or a black I_s rho_s), which adds exactly nothing.
        if phong > 0.0 and power[q] != -2 and table[j, 18] != 0.0:
            ks = scale * _power(phong, a, power[q])
            sr += ks * (table[j, 9] * rho_s[q, 0])
            sg += ks * (table[j, 10] * rho_s[q, 1])
            sb += ks * (table[j, 11] * rho_s[q, 2])
    return ar, ag, ab, dr, dg, db, sr, sg, sb


@jit
def surface(
    geom, prim, bu, bv, ng, tfar, origins, directions, offsets, vertex_normals, flat, curved, material,
    vertices, faces, placement, curve, uv_table, want_uv,
):  # fmt: skip
    """:func:`surface_lane` over the lanes that hit; the arrays of ``raycaster.integrator._surface_numpy``.

    Hits on curved primitive parts are refined here, onto their quadrics
    (:func:`refine_lane`; ``curve`` from :func:`raycaster.integrator.curve_table`).

    With ``want_uv``, ``uv`` (m, 2) holds each hit's texture coordinates,
    ``raycaster.integrator.hit_uv`` of its barycentrics and the corner UVs
    ``uv_table`` (F, 3, 2); else it is (0, 2).
    """
    n = geom.shape[0]
    m = 0
    for i in range(n):
        if geom[i] >= 0:
            m += 1
    lanes = np.empty(m, np.int64)
    t = np.empty(m)
    point = np.empty((m, 3))
    normal = np.empty((m, 3))
    gnormal = np.empty((m, 3))
    obj = np.empty(m, np.int64)
    tri = np.empty(m, np.int64)
    mat = np.empty(m, np.int32)
    uv = np.empty((m if want_uv else 0, 2))
    k = 0
    for i in range(n):
        if geom[i] < 0:
            continue
        g, ti, px, py, pz, sx, sy, sz, gx, gy, gz, bu_k, bv_k = surface_lane(
            i, geom, prim, bu, bv, ng, tfar, origins, directions, offsets, vertex_normals, flat,
            vertices, faces, placement, curved, curve,
        )  # fmt: skip
        if want_uv:
            w0 = 1.0 - bu_k - bv_k
            for c in range(2):
                uv[k, c] = w0 * uv_table[g, 0, c] + bu_k * uv_table[g, 1, c] + bv_k * uv_table[g, 2, c]
        lanes[k] = i
        t[k] = ti
        point[k, 0], point[k, 1], point[k, 2] = px, py, pz
        normal[k, 0], normal[k, 1], normal[k, 2] = sx, sy, sz
        gnormal[k, 0], gnormal[k, 1], gnormal[k, 2] = gx, gy, gz
        obj[k] = geom[i]
        tri[k] = prim[i]
        mat[k] = material[g]
        k += 1
    return lanes, t, point, normal, gnormal, obj, tri, mat, uv


@jit
def shade(point, normal, lanes, directions, mat, rho_a, rho_d, rho_s, alpha, power, total_ambient, codes, table):
    """:func:`shade_lane` over the lanes of a surface record; ``v = -directions[lanes]``."""
    m = point.shape[0]
    ambient = np.empty((m, 3))
    diffuse = np.empty((m, 3))
    specular = np.empty((m, 3))
    for k in range(m):
        i = lanes[k]
        ar, ag, ab, dr, dg, db, sr, sg, sb = shade_lane(
            point[k, 0], point[k, 1], point[k, 2], normal[k, 0], normal[k, 1], normal[k, 2],
            -np.float64(directions[i, 0]), -np.float64(directions[i, 1]), -np.float64(directions[i, 2]),
            mat[k], rho_a, rho_d, rho_s, alpha, power, total_ambient, codes, table,
        )  # fmt: skip
        ambient[k, 0], ambient[k, 1], ambient[k, 2] = ar, ag, ab
        diffuse[k, 0], diffuse[k, 1], diffuse[k, 2] = dr, dg, db
        specular[k, 0], specular[k, 1], specular[k, 2] = sr, sg, sb
    return ambient, diffuse, specular


@inline
def _write_pixel(
    pix, samples, hits, acc, nx, ny, nz, depth, background,
    color_out, alpha_out, depth_out, normal_out, ambient_out, diffuse_out, specular_out,
):  # fmt: skip
    # Means over the samples; x / 1 is x, so one sample skips the divisions.
    coverage = hits / samples if samples > 1 else np.float64(hits)
    alpha_out[pix] = coverage
    depth_out[pix] = depth
    for c in range(3):
        amb, dif, spe = acc[c], acc[3 + c], acc[6 + c]
        if samples > 1:
            amb, dif, spe = amb / samples, dif / samples, spe / samples
        ambient_out[pix, c] = amb
        diffuse_out[pix, c] = dif
        specular_out[pix, c] = spe
        color_out[pix, c] = amb + dif + spe + (1.0 - coverage) * background[c]
    length = math.sqrt(nx * nx + ny * ny + nz * nz)
    if length > 0.0 and math.isfinite(length):
        inv = 1.0 / length
        normal_out[pix, 0], normal_out[pix, 1], normal_out[pix, 2] = nx * inv, ny * inv, nz * inv
    else:
        normal_out[pix, 0], normal_out[pix, 1], normal_out[pix, 2] = 0.0, 0.0, 0.0


@jit
def film(
    samples, lanes, point, normal, ambient, diffuse, specular, eye, w, background, first, last, width,
    color_out, alpha_out, depth_out, normal_out, ambient_out, diffuse_out, specular_out,
):  # fmt: skip
    """Box-filter ``samples`` consecutive rays per pixel into float32 pass buffers.

    The tail of ``raycaster.integrator._film_numpy``: means of the three passes over
    all samples (misses count 0), coverage, the nearest depth ``(eye - p) . w``
    and the normalised sum of the hit normals. Outputs are (count, 3) or (count,),
    rows of ``width`` pixels; the rays are those of columns ``first[i] ..
    last[i] - 1`` of each row ``i`` (:func:`ray_spans`), row-major, and the other
    pixels are misses.
    """
    count = alpha_out.shape[0]
    acc = np.zeros(9)
    k = 0
    m = lanes.shape[0]
    r = 0
    base = 0  # pixels with rays in the rows before row r
    for pix in range(count):
        acc[:] = 0.0
        hits = 0
        nx, ny, nz = 0.0, 0.0, 0.0
        depth = np.inf
        # The pixel's (row, column), counted rather than divided out.
        col = pix - r * width
        if col == width:
            base += last[r] - first[r]
            r += 1
            col = 0
        inside = first[r] <= col < last[r]
        end = (base + col - first[r] + 1) * samples
        while inside and k < m and lanes[k] < end:
            hits += 1
            for c in range(3):
                acc[c] += ambient[k, c]
                acc[3 + c] += diffuse[k, c]
                acc[6 + c] += specular[k, c]
            nx += normal[k, 0]
            ny += normal[k, 1]
            nz += normal[k, 2]
            z = (eye[0] - point[k, 0]) * w[0] + (eye[1] - point[k, 1]) * w[1] + (eye[2] - point[k, 2]) * w[2]
            depth = min(depth, z)
            k += 1
        _write_pixel(
            pix, samples, hits, acc, nx, ny, nz, depth, background,
            color_out, alpha_out, depth_out, normal_out, ambient_out, diffuse_out, specular_out,
        )  # fmt: skip


#: The corner UVs the fused loop never reads.
_NO_UV = np.zeros((0, 3, 2))


@jit
def render_band(
    samples, geom, prim, bu, bv, ng, tfar, origins, directions,
    offsets, vertex_normals, flat, curved, material, rho_a, rho_d, rho_s, alpha, power, total_ambient, codes, table,
    eye, w, background, first, last, width, vertices, faces, placement, curve,
    color_out, alpha_out, depth_out, normal_out, ambient_out, diffuse_out, specular_out,
):  # fmt: skip
    """:func:`surface`, :func:`shade` and :func:`film` in one compiled call per band of traced rays.

    For untextured scenes, on the paths that trace a band's rays first: the
    embreex backend, and several samples per pixel. The rays are those of the spans ``first``, ``last`` of the band's
    rows of ``width`` pixels, as in :func:`film`. The very loops the unfused
    stages run, so the image is theirs to the bit; what it saves is the Python
    between them (about 8 % of a 1024^2 render).
    """
    lanes, _, point, normal, _, _, _, mat, _ = surface(
        geom, prim, bu, bv, ng, tfar, origins, directions, offsets, vertex_normals, flat, curved, material,
        vertices, faces, placement, curve, _NO_UV, False,
    )  # fmt: skip
    ambient, diffuse, specular = shade(
        point, normal, lanes, directions, mat, rho_a, rho_d, rho_s, alpha, power, total_ambient, codes, table
    )
    film(
        samples, lanes, point, normal, ambient, diffuse, specular, eye, w, background, first, last, width,
        color_out, alpha_out, depth_out, normal_out, ambient_out, diffuse_out, specular_out,
    )  # fmt: skip


#: Rows of a packet's lane scratch (:func:`_packet_surface`), 8 lanes each: the inputs of
#: :func:`surface_core` (ray 6, Embree's t, u, v and Ng 6, corners 9, corner normals 9,
#: placement 12, flat 1), then its outputs (t, point 3, shading normal 3, geometric normal 3, u, v).
PACKET_IN, PACKET_OUT = 43, 12


@inline
def _packet_gather(w, j, ray, hit, corners, normals, flat):
    """Lane ``j``'s inputs of :func:`surface_core` into the scratch ``w`` (row ``f``, lane ``j``: ``w[8 f + j]``),
    but for the placement rows (:func:`_packet_place`)."""
    for f in range(6):
        w[8 * f + j] = ray[f]
    for f in range(6):
        w[8 * (6 + f) + j] = hit[f]
    for f in range(9):
        w[8 * (12 + f) + j] = corners[f]
        w[8 * (21 + f) + j] = normals[f]
    w[8 * 42 + j] = 1.0 if flat else 0.0


@inline
def _packet_place(w, j, k, placement):
    """Object ``k``'s placement (12) into the scratch's placement rows at lane ``j``."""
    for f in range(12):
        w[8 * (30 + f) + j] = placement[k, f // 4, f % 4]


@inline
def _packet_surface(w):
    """:func:`surface_core` on all 8 lanes of the scratch ``w`` (:data:`PACKET_IN` rows in, :data:`PACKET_OUT` out).

    One loop over the lanes with no branch in it (the core is written with
    selects), which LLVM turns into vector code, four lanes at a time on this
    machine's AVX2 width: the surface record then costs about a third of what
    lane by lane did (``docs/performance.md``). The arithmetic is the scalar
    core's, operation for operation, and no ``fastmath``: the same bits.
    Lanes without a hit compute on stale inputs; their outputs are not read.
    """
    for j in range(8):
        ox, oy, oz, dx, dy, dz = w[j], w[8 + j], w[16 + j], w[24 + j], w[32 + j], w[40 + j]
        t, u, v = w[48 + j], w[56 + j], w[64 + j]
        gx, gy, gz = w[72 + j], w[80 + j], w[88 + j]
        corners = (
            w[96 + j], w[104 + j], w[112 + j], w[120 + j], w[128 + j], w[136 + j], w[144 + j], w[152 + j], w[160 + j]
        )  # fmt: skip
        normals = (
            w[168 + j], w[176 + j], w[184 + j], w[192 + j], w[200 + j], w[208 + j], w[216 + j], w[224 + j], w[232 + j]
        )  # fmt: skip
        m = (
            w[240 + j], w[248 + j], w[256 + j], w[264 + j], w[272 + j], w[280 + j],
            w[288 + j], w[296 + j], w[304 + j], w[312 + j], w[320 + j], w[328 + j],
        )  # fmt: skip
        out = surface_core(ox, oy, oz, dx, dy, dz, t, u, v, gx, gy, gz, corners, normals, m, w[336 + j] != 0.0)
        for f in range(12):
            w[344 + 8 * f + j] = out[f]


#: Rows of the packet scratch that the shading adds after the surface record's
#: (:func:`_packet_shade`): ambient, diffuse and specular RGB (9), then its working rows
#: (each lane's phong, spot times attenuation, phong ** alpha, and the power's base).
SHADE_ROW, SHADE_ROWS = PACKET_IN + PACKET_OUT, 13
_A, _D, _S = 8 * SHADE_ROW, 8 * (SHADE_ROW + 3), 8 * (SHADE_ROW + 6)
_PH, _SC, _RES, _X = 8 * (SHADE_ROW + 9), 8 * (SHADE_ROW + 10), 8 * (SHADE_ROW + 11), 8 * (SHADE_ROW + 12)


@inline
def _packet_light(w, j, code, light, spot_table, light_index, is_spot, idr, idg, idb):
    """One light's diffuse term at lane ``j`` of the scratch, as :func:`shade_lane` adds it; phong and scale kept."""
    # The lane's point and normal (surface record, refined) and v = -d.
    px, py, pz = w[352 + j], w[360 + j], w[368 + j]
    nx, ny, nz = w[376 + j], w[384 + j], w[392 + j]
    vx, vy, vz = -w[24 + j], -w[32 + j], -w[40 + j]
    sx, sy, sz, f = _toward_light(code, light, px, py, pz)
    spot = _spot(sx, sy, sz, spot_table, light_index) if is_spot else 1.0
    lambert, phong = _phong(sx, sy, sz, nx, ny, nz, vx, vy, vz)
    scale = f * spot
    kd = scale * lambert
    w[_D + j] += kd * idr
    w[_D + 8 + j] += kd * idg
    w[_D + 16 + j] += kd * idb
    w[_PH + j] = phong
    w[_SC + j] = scale


@inline
def _packet_shade(w, lanes, q, rho_a, rho_d, rho_s, alpha, power, total_ambient, codes, table):
    """:func:`shade_lane` on lanes ``0 .. lanes - 1`` of the scratch at once, all of material ``q``.

    The results go to rows ``_A``, ``_D`` and ``_S`` (ambient, diffuse, specular RGB).

    The same pieces in the same order per lane (:func:`_toward_light`,
    :func:`_phong`, the sums light by light, ``phong ** alpha`` by the same
    squarings), so the same bits; but each light's loop runs over the lanes,
    which LLVM vectorises for ambient, point and directional lights (a spot's
    ``acos`` keeps its loop scalar; a loop of a count known only at run time is
    not unrolled whole, which would keep LLVM from vectorising it). Lanes
    without a hit compute on stale inputs; their outputs are not read.
    """
    ar = rho_a[q, 0] * total_ambient[0]
    ag = rho_a[q, 1] * total_ambient[1]
    ab = rho_a[q, 2] * total_ambient[2]
    a = alpha[q]
    pw = power[q]
    for j in range(lanes):
        w[_A + j], w[_A + 8 + j], w[_A + 16 + j] = ar, ag, ab
        w[_D + j], w[_D + 8 + j], w[_D + 16 + j] = 0.0, 0.0, 0.0
        w[_S + j], w[_S + 8 + j], w[_S + 16 + j] = 0.0, 0.0, 0.0
    for k in range(codes.shape[0]):
        code = codes[k]
        if code == AMBIENT:
            continue
        light = _light_row(table, k)
        idr, idg, idb = table[k, 6] * rho_d[q, 0], table[k, 7] * rho_d[q, 1], table[k, 8] * rho_d[q, 2]
        if code == SPOT:
            for j in range(lanes):
                _packet_light(w, j, code, light, table, k, True, idr, idg, idb)
        else:
            for j in range(lanes):
                _packet_light(w, j, code, light, table, k, False, idr, idg, idb)
        if pw == -2 or table[k, 18] == 0.0:
            continue  # no specular term: nothing is added
        # phong ** alpha for every lane: _power's squarings, the exponent shared.
        if pw >= 0:
            for j in range(lanes):
                w[_RES + j] = 1.0
                w[_X + j] = w[_PH + j]
            n = pw
            while n > 0:
                if n & 1:
                    for j in range(lanes):
                        w[_RES + j] *= w[_X + j]
                for j in range(lanes):
                    w[_X + j] *= w[_X + j]
                n >>= 1
        else:
            for j in range(lanes):
                w[_RES + j] = w[_PH + j] ** a
        isr, isg, isb = table[k, 9] * rho_s[q, 0], table[k, 10] * rho_s[q, 1], table[k, 11] * rho_s[q, 2]
        for j in range(lanes):
            # Added only where there is a highlight, as shade_lane adds it.
            on = w[_PH + j] > 0.0
            ks = w[_SC + j] * w[_RES + j]
            w[_S + j] = w[_S + j] + ks * isr if on else w[_S + j]
            w[_S + 8 + j] = w[_S + 8 + j] + ks * isg if on else w[_S + 8 + j]
            w[_S + 16 + j] = w[_S + 16 + j] + ks * isb if on else w[_S + 16 + j]


#: Rows the film adds after the shading's (:func:`_packet_film`): the hit flag, then
#: each lane's pixel as :func:`_write_pixel` writes it (colour 3, coverage, depth, normal 3).
FILM_ROW, FILM_ROWS = SHADE_ROW + SHADE_ROWS, 9
_HIT, _COL, _ALP, _DEP, _NRM = (
    8 * FILM_ROW,
    8 * (FILM_ROW + 1),
    8 * (FILM_ROW + 4),
    8 * (FILM_ROW + 5),
    8 * (FILM_ROW + 6),
)


@inline
def _packet_film(w, lanes, eye, view_w, background):
    """:func:`_write_pixel` (one sample) for lanes ``0 .. lanes - 1`` of the scratch, into its film rows.

    A lane without a hit (row ``_HIT`` 0) is written as :func:`_write_pixel`
    writes a pixel with no hit (coverage 0, depth inf, colour ``0 + 0 + 0 + 1 *
    background``): its terms and normal are taken as 0, which the same
    formulas turn into those values. One loop over the lanes with selects, vectorised;
    the caller copies the rows into the passes.
    """
    for j in range(lanes):
        hit = w[_HIT + j] != 0.0
        coverage = 1.0 if hit else 0.0
        w[_ALP + j] = coverage
        for c in range(3):
            amb = w[_A + 8 * c + j] if hit else 0.0
            dif = w[_D + 8 * c + j] if hit else 0.0
            spe = w[_S + 8 * c + j] if hit else 0.0
            w[_A + 8 * c + j], w[_D + 8 * c + j], w[_S + 8 * c + j] = amb, dif, spe
            w[_COL + 8 * c + j] = amb + dif + spe + (1.0 - coverage) * background[c]
        px, py, pz = w[352 + j], w[360 + j], w[368 + j]
        depth = (eye[0] - px) * view_w[0] + (eye[1] - py) * view_w[1] + (eye[2] - pz) * view_w[2]
        # min(inf, depth) as Python defines it (a NaN depth gives inf), inf on a miss.
        w[_DEP + j] = (depth if depth < np.inf else np.inf) if hit else np.inf
        nx = w[376 + j] if hit else 0.0
        ny = w[384 + j] if hit else 0.0
        nz = w[392 + j] if hit else 0.0
        length = math.sqrt(nx * nx + ny * ny + nz * nz)
        ok = (length > 0.0) & (length < np.inf)
        inv = 1.0 / length
        w[_NRM + j] = nx * inv if ok else 0.0
        w[_NRM + 8 + j] = ny * inv if ok else 0.0
        w[_NRM + 16 + j] = nz * inv if ok else 0.0


@inline
def _miss_run(p0, p1, background, color_out, alpha_out, depth_out, normal_out, ambient_out, diffuse_out, specular_out):
    """Pixels ``p0 .. p1 - 1`` written as misses, as :func:`_packet_film` writes one, a pass at a time (flat passes)."""
    if p1 <= p0:
        return
    alpha_out[p0:p1] = 0.0
    depth_out[p0:p1] = np.inf
    normal_out[3 * p0 : 3 * p1] = 0.0
    ambient_out[3 * p0 : 3 * p1] = 0.0
    diffuse_out[3 * p0 : 3 * p1] = 0.0
    specular_out[3 * p0 : 3 * p1] = 0.0
    r = 0.0 + 0.0 + 0.0 + 1.0 * background[0]
    g = 0.0 + 0.0 + 0.0 + 1.0 * background[1]
    b = 0.0 + 0.0 + 0.0 + 1.0 * background[2]
    for pix in range(p0, p1):
        color_out[3 * pix], color_out[3 * pix + 1], color_out[3 * pix + 2] = r, g, b


@inline
def _copy_rgb(w, row, out, pix0, lanes):
    """Scratch rows ``row``, ``row + 8``, ``row + 16`` of lanes ``0 .. lanes - 1`` into a flat RGB pass at ``pix0``."""
    for j in range(lanes):
        out[3 * (pix0 + j)] = w[row + j]
        out[3 * (pix0 + j) + 1] = w[row + 8 + j]
        out[3 * (pix0 + j) + 2] = w[row + 16 + j]


#: A hit this close to an edge of its triangle, in barycentrics, is traced again by
#: itself (:func:`render_band_direct`): a tie with the neighbour there is decided as a
#: single ray decides it. Embree's float32 barycentrics are good to about 1e-7 of
#: the triangle; the lanes this catches are about 0.06 % of the hits (``benchmarks/embree_capi.py``).
EDGE_BARYCENTRIC = np.float32(1e-4)


@jit
def render_band_direct(
    scene, perspective, basis, window, near, width, height, offset, row0, row1, first, last,
    normal_matrices, offsets, vertex_normals, flat, material, vertices, faces, placement, curved, curve,
    rho_a, rho_d, rho_s, alpha, power, total_ambient, codes, table, w, background,
    color_out, alpha_out, depth_out, normal_out, ambient_out, diffuse_out, specular_out,
):  # fmt: skip
    """One band, one ray per pixel, from camera ray to film, Embree called on packets of 8 pixels.

    The ``embree`` backend's path for an untextured scene at one sample per
    pixel. Per row ``r`` of ``row0 .. row1 - 1``, the pixels outside
    the cull's span ``first[i] .. last[i] - 1`` are misses; those inside go to
    Embree eight neighbours at a time (``rtcIntersect8``,
    :func:`raycaster.accel.capi.intersect8` with Embree's flag for coherent
    rays: primary rays share their traversal), each the ray of
    :func:`centre_rays` (the same arithmetic, rounded to the same float32); a
    hit within :data:`EDGE_BARYCENTRIC` of an edge is traced again alone, so
    that a tie across a shared edge goes as a single ray's does. The packet is
    then worked on a stage at a
    time over its lanes, in a scratch of rows of 8 (so that LLVM vectorises
    each stage's loop): the surface record (:func:`_packet_surface`), the
    curved lanes refined (:func:`refine_lane`), the shading
    (:func:`_packet_shade`, or :func:`shade_lane` lane by lane when the
    materials differ) and the pixels (:func:`_packet_film`), copied into the
    passes. The per-lane maths is that of the unfused stages, operation for
    operation, so the image is theirs to the bit, with no arrays of rays or
    hits in between. ``normal_matrices[k]`` turns instance ``k``'s
    object-space ``Ng`` into the world (:func:`exact_hit`'s fallback). The
    passes are flat: ``color_out`` and the other RGB passes (3 N,), ``alpha_out``
    and ``depth_out`` (N,), for the band's N pixels (flat, their stores vectorise).
    """
    top, bottom = window[3], window[2]
    xs = _centre_xs(window, width)
    bvx, bvy, bvz = basis[1, 0], basis[1, 1], basis[1, 2]
    nwx, nwy, nwz = near * basis[2, 0], near * basis[2, 1], near * basis[2, 2]
    buf, valid = capi.aligned_packet8()
    coherent = capi.coherent_arguments()
    single = capi.aligned_rayhit()
    words = buf.view(np.int32)
    rays = np.empty((8, 6), np.float32)
    scratch = np.zeros(8 * (PACKET_IN + PACKET_OUT + SHADE_ROWS + FILM_ROWS))
    lane_g = np.empty(8, np.int64)
    # Which object's placement fills the placement rows of all 8 lanes (-1: none, or
    # mixed). Most packets hit one object, and then the rows are written only when
    # that object changes: 12 stores a lane fewer (the surface record's stage went
    # from 57 to 43-47 ms per Mpix, docs/performance.md).
    placed = -1
    for r in range(row0, row1):
        i = r - row0
        c0, c1 = first[i], last[i]
        y = top - (top - bottom) * ((r + 0.5) / height)
        yx, yy, yz = y * bvx, y * bvy, y * bvz
        # The culled pixels either side of the span, pass by pass (loops over one
        # array each, which compile to vector stores), written as misses.
        _miss_run(
            i * width, i * width + min(max(c0, 0), width), background,
            color_out, alpha_out, depth_out, normal_out, ambient_out, diffuse_out, specular_out,
        )  # fmt: skip
        _miss_run(
            i * width + min(max(c1, c0), width), (i + 1) * width, background,
            color_out, alpha_out, depth_out, normal_out, ambient_out, diffuse_out, specular_out,
        )  # fmt: skip
        for base in range(c0, c1, 8):
            lanes = min(8, c1 - base)
            for j in range(8):
                if j >= lanes:
                    valid[j] = 0
                    continue
                valid[j] = -1
                ox32, oy32, oz32, dx32, dy32, dz32 = _window_ray(
                    perspective, basis, xs[base + j], yx, yy, yz, nwx, nwy, nwz, offset
                )
                rays[j, 0], rays[j, 1], rays[j, 2] = ox32, oy32, oz32
                rays[j, 3], rays[j, 4], rays[j, 5] = dx32, dy32, dz32
                capi.packet8_ray(
                    buf, j, rays[j, 0], rays[j, 1], rays[j, 2], rays[j, 3], rays[j, 4], rays[j, 5],
                    np.float32(0.0), np.float32(np.inf),
                )  # fmt: skip
            capi.intersect8(scene, buf, valid, coherent)
            # A hit on (or within rounding of) a triangle's edge may tie with the
            # neighbour across it, and the coherent traversal may name the other one
            # of the two than a single ray's does. Those few lanes are traced again one
            # by one, so that every path names the triangle rtcIntersect1 names.
            for j in range(lanes):
                if valid[j] != 0 and words[8 * capi.GEOM_ID + j] >= 0:
                    u, v = buf[8 * capi.U + j], buf[8 * capi.V + j]
                    if min(u, v, np.float32(1.0) - u - v) < EDGE_BARYCENTRIC:
                        capi.retrace_lane(
                            scene,
                            buf,
                            j,
                            single,
                            rays[j, 0],
                            rays[j, 1],
                            rays[j, 2],
                            rays[j, 3],
                            rays[j, 4],
                            rays[j, 5],
                        )
            # Which lanes hit, decided once (lane_g: the global triangle, -1 for a
            # miss); each hit lane's triangle gathered; then the surface record of all 8.
            # First, whether the hits are all on one object, k0 (for the placement rows).
            k0, one_object = -1, True
            for j in range(lanes):
                k = words[8 * capi.INST_ID + j]
                hit = words[8 * capi.GEOM_ID + j] >= 0 and k >= 0
                if hit:
                    k0 = k if k0 < 0 else k0
                    one_object = one_object and k == k0
            if one_object and k0 >= 0 and k0 != placed:
                for j in range(8):
                    _packet_place(scratch, j, k0, placement)
                placed = k0
            elif not one_object:
                placed = -1
            for j in range(lanes):
                k = words[8 * capi.INST_ID + j]
                hit = words[8 * capi.GEOM_ID + j] >= 0 and k >= 0
                scratch[_HIT + j] = 1.0 if hit else 0.0
                lane_g[j] = offsets[k] + words[8 * capi.PRIM_ID + j] if hit else -1
                if not hit:
                    continue
                if not one_object:
                    _packet_place(scratch, j, k, placement)
                g = lane_g[j]
                gx, gy, gz = world_normal(
                    normal_matrices, k,
                    np.float64(buf[8 * capi.NG_X + j]), np.float64(buf[8 * capi.NG_Y + j]),
                    np.float64(buf[8 * capi.NG_Z + j]),
                )  # fmt: skip
                ray = (
                    np.float64(rays[j, 0]), np.float64(rays[j, 1]), np.float64(rays[j, 2]),
                    np.float64(rays[j, 3]), np.float64(rays[j, 4]), np.float64(rays[j, 5]),
                )  # fmt: skip
                hit = (
                    np.float64(buf[8 * capi.TFAR + j]), np.float64(buf[8 * capi.U + j]),
                    np.float64(buf[8 * capi.V + j]), np.float64(gx), np.float64(gy), np.float64(gz),
                )  # fmt: skip
                corners, normals, _ = _corners(g, k, vertices, faces, vertex_normals, placement)
                _packet_gather(scratch, j, ray, hit, corners, normals, flat[g])
            _packet_surface(scratch)
            # The curved lanes refined, and whether every hit lane has one material.
            q0, uniform, any_hit = -1, True, False
            for j in range(lanes):
                g = lane_g[j]
                if g < 0:
                    continue
                q = material[g]
                if not any_hit:
                    q0, any_hit = q, True
                uniform = uniform and q == q0
                if curved[g]:
                    # As surface_point_uv: the quadric's hit and normal.
                    ox, oy, oz = np.float64(rays[j, 0]), np.float64(rays[j, 1]), np.float64(rays[j, 2])
                    dx, dy, dz = np.float64(rays[j, 3]), np.float64(rays[j, 4]), np.float64(rays[j, 5])
                    t, sx, sy, sz = refine_lane(
                        curve, words[8 * capi.INST_ID + j], ox, oy, oz, dx, dy, dz, scratch[344 + j]
                    )
                    scratch[344 + j] = t
                    scratch[352 + j], scratch[360 + j], scratch[368 + j] = ox + t * dx, oy + t * dy, oz + t * dz
                    scratch[376 + j], scratch[384 + j], scratch[392 + j] = sx, sy, sz
            if any_hit and uniform:
                _packet_shade(scratch, lanes, q0, rho_a, rho_d, rho_s, alpha, power, total_ambient, codes, table)
            elif any_hit:
                for j in range(lanes):
                    g = lane_g[j]
                    if g < 0:
                        continue
                    ar, ag, ab, dr, dg, db, sr, sg, sb = shade_lane(
                        scratch[352 + j], scratch[360 + j], scratch[368 + j],
                        scratch[376 + j], scratch[384 + j], scratch[392 + j],
                        -scratch[24 + j], -scratch[32 + j], -scratch[40 + j], material[g],
                        rho_a, rho_d, rho_s, alpha, power, total_ambient, codes, table,
                    )  # fmt: skip
                    scratch[_A + j], scratch[_A + 8 + j], scratch[_A + 16 + j] = ar, ag, ab
                    scratch[_D + j], scratch[_D + 8 + j], scratch[_D + 16 + j] = dr, dg, db
                    scratch[_S + j], scratch[_S + 8 + j], scratch[_S + 16 + j] = sr, sg, sb
            _packet_film(scratch, lanes, offset, w, background)
            pix0 = i * width + base
            for j in range(lanes):
                alpha_out[pix0 + j] = scratch[_ALP + j]
            for j in range(lanes):
                depth_out[pix0 + j] = scratch[_DEP + j]
            # One loop per pass, each a stride-3 interleave of three scratch rows.
            _copy_rgb(scratch, _COL, color_out, pix0, lanes)
            _copy_rgb(scratch, _NRM, normal_out, pix0, lanes)
            _copy_rgb(scratch, _A, ambient_out, pix0, lanes)
            _copy_rgb(scratch, _D, diffuse_out, pix0, lanes)
            _copy_rgb(scratch, _S, specular_out, pix0, lanes)


# -- Texture maps ----------------------------------------------------------------------------


@inline
def _wrap_texel(i, n, mode):
    """:func:`raycaster.textures._wrap` of one index: mode 0 repeat, 1 clamp, 2 mirror."""
    if mode == 1:
        return min(max(i, 0), n - 1)
    if mode == 2:
        k = i % (2 * n)  # Python's modulo, as np.mod: never negative for n > 0
        return 2 * n - 1 - k if k >= n else k
    return i % n


@inline
def _fold_texel(x, n, mode):
    """:func:`raycaster.textures._fold` of one coordinate."""
    if mode == 1:
        return min(max(x, -1.0), n + 1.0)
    period = float(2 * n if mode == 2 else n)
    return x - math.floor(x / period) * period


@jit
def sample_texture(data, uv, sel, wrap_s, wrap_t, nearest, flip_v, out):
    """:func:`raycaster.textures.sample` for the hits ``sel``: ``out[sel[k]] = texel at uv[sel[k]]``.

    ``data`` (H, W, 3) float32 linear texels; ``wrap_s``, ``wrap_t`` 0 repeat,
    1 clamp, 2 mirror. The numpy code's arithmetic step for step (a non-finite
    UV as 0, the fold by whole periods, then nearest or bilinear), so the
    texels are the same bits; it saves the numpy code's temporaries, which were
    half of a textured render.
    """
    h, w = data.shape[0], data.shape[1]
    for k in range(sel.shape[0]):
        i = sel[k]
        u, v = uv[i, 0], uv[i, 1]
        if not math.isfinite(u):
            u = 0.0
        if not math.isfinite(v):
            v = 0.0
        x = u * w
        y = (1.0 - v) * h if flip_v else v * h
        x = _fold_texel(x, w, wrap_s)
        y = _fold_texel(y, h, wrap_t)
        if nearest:
            jj = _wrap_texel(np.int64(math.floor(x)), w, wrap_s)
            ii = _wrap_texel(np.int64(math.floor(y)), h, wrap_t)
            for c in range(3):
                out[i, c] = np.float64(data[ii, jj, c])
            continue
        x -= 0.5
        y -= 0.5
        x0, y0 = math.floor(x), math.floor(y)
        fx, fy = x - x0, y - y0
        xi, yi = np.int64(x0), np.int64(y0)
        j0, j1 = _wrap_texel(xi, w, wrap_s), _wrap_texel(xi + 1, w, wrap_s)
        i0, i1 = _wrap_texel(yi, h, wrap_t), _wrap_texel(yi + 1, h, wrap_t)
        for c in range(3):
            top = np.float64(data[i0, j0, c]) * (1.0 - fx) + np.float64(data[i0, j1, c]) * fx
            bottom = np.float64(data[i1, j0, c]) * (1.0 - fx) + np.float64(data[i1, j1, c]) * fx
            out[i, c] = top * (1.0 - fy) + bottom * fy


# -- Mesh loading --------------------------------------------------------------------------


@jit
def _root(parent, i):
    while parent[i] != i:
        parent[i] = parent[parent[i]]  # path halving
        i = parent[i]
    return i


@jit
def crease_fans(vertices, faces, ids, order, cos_crease):
    """:func:`raycaster.triangles._smooth_normals` after its sort, on one thread.

    Transcribes the numpy code step for step, without its temporaries (each a
    full pass over 3 F corners through new memory): face normals
    (:func:`face_normals`); the sorted half-edges, of which neighbours with the
    same two positions share an edge, marked where the edge is soft
    (:func:`soft_edges`); the connected fans, labelled by their lowest corner as
    scipy's ``connected_components`` labels them (:func:`join_fans`); the corner
    angles (:func:`corner_angles`); and the corner-angle weighted normals, summed
    in corner order as ``np.bincount`` sums them (:func:`fan_normals`).
    ``triangles._crease_fans`` runs the same stages with the independent ones
    split between two threads, which gives the same bits.

    Parameters
    ----------
    vertices : (V, 3) float64
    faces : (F, 3) int32 or int64
    ids : (V,) int64
        The position id of each vertex (:func:`raycaster.triangles._positions`);
        a corner's is ``ids[faces[f, k]]``, read where it is needed (an (F, 3)
        gather of them was 0.3 s of fresh memory at 5 M triangles).
    order : (3 F,) int32 or int64
        The half-edges (edge k of face f is ``3 f + k``, from corner k to k + 1)
        sorted stably by (lower, higher) position id of their ends.
    cos_crease : float
        Faces meeting with normals closer than this are smooth across their edge.

    Returns
    -------
    out_vertices : (fans, 3) float64
    fan : (3 F,) of order's type
        Each corner's fan, which becomes its vertex.
    normals : (fans, 3) float64
    """
    count = faces.shape[0]
    face_n = np.empty((count, 3))
    face_normals(vertices, faces, face_n, 0, count)
    soft = np.empty(3 * count, np.uint8)
    soft_edges(faces, ids, order, face_n, cos_crease, soft, 0, 3 * count)
    fan, fans = join_fans(order, soft)
    angle = np.empty(3 * count)
    corner_angles(vertices, faces, angle, 0, 3 * count)
    return fan_normals(vertices, faces, face_n, fan, fans, angle)


@jit
def face_normals(vertices, faces, face_n, start, stop):
    """``face_n[f]`` = the unit normal of face f, zero where its area is, for f in ``[start, stop)``.

    Parameters
    ----------
    vertices : (V, 3) float64
    faces : (F, 3) int32 or int64
    face_n : (F, 3) float64
        Written in rows ``start .. stop``.
    start, stop : int
    """
    for f in range(start, stop):
        va, vb, vc = vertices[faces[f, 0]], vertices[faces[f, 1]], vertices[faces[f, 2]]
        e1x, e1y, e1z = vb[0] - va[0], vb[1] - va[1], vb[2] - va[2]
        e2x, e2y, e2z = vc[0] - va[0], vc[1] - va[1], vc[2] - va[2]
        nx, ny, nz = e1y * e2z - e1z * e2y, e1z * e2x - e1x * e2z, e1x * e2y - e1y * e2x
        length = math.sqrt(nx * nx + ny * ny + nz * nz)
        if length > 0:
            face_n[f, 0], face_n[f, 1], face_n[f, 2] = nx / length, ny / length, nz / length
        else:
            face_n[f, 0], face_n[f, 1], face_n[f, 2] = 0.0, 0.0, 0.0


#: :func:`soft_edges`' marks: the two half-edges share a soft edge; the first,
#: the second, runs from its lower position to its higher.
_SOFT, _H_UP, _G_UP = 1, 2, 4


@jit
def soft_edges(faces, ids, order, face_n, cos_crease, soft, start, stop):
    """``soft[i]``, i in ``[start, stop)``: whether sorted half-edges i and i + 1 share a soft edge, and how they run.

    Neighbours in ``order`` with the same two positions lie on one edge; it is
    soft where their faces' normals are closer than ``cos_crease``. The mark
    also records which way each runs (``_H_UP``, ``_G_UP``: from its lower
    position id to its higher), so that :func:`join_fans` can join their
    corners without reading the faces again.

    Parameters
    ----------
    faces : (F, 3) int32 or int64
    ids : (V,) int64
    order : (3 F,) int32 or int64
    face_n : (F, 3) float64
        :func:`face_normals`.
    cos_crease : float
    soft : (3 F,) uint8
        Written at ``start .. stop``; the last half-edge has no neighbour and is 0.
    start, stop : int
    """
    last = order.shape[0] - 1
    if start >= stop:
        return
    h = order[start]
    fh, kh = h // 3, h % 3
    ah, bh = ids[faces[fh, kh]], ids[faces[fh, (kh + 1) % 3]]
    for i in range(start, stop):
        soft[i] = 0
        if i >= last:
            continue
        # Half-edge i + 1 is read once: as g here, as h (carried over) at i + 1.
        g = order[i + 1]
        fg, kg = g // 3, g % 3
        ag, bg = ids[faces[fg, kg]], ids[faces[fg, (kg + 1) % 3]]
        if min(ah, bh) == min(ag, bg) and max(ah, bh) == max(ag, bg):
            dot = face_n[fh, 0] * face_n[fg, 0] + face_n[fh, 1] * face_n[fg, 1] + face_n[fh, 2] * face_n[fg, 2]
            if dot > cos_crease:
                soft[i] = _SOFT | (_H_UP if ah <= bh else 0) | (_G_UP if ag <= bg else 0)
        fh, kh, ah, bh = fg, kg, ag, bg


@jit
def join_fans(order, soft):
    """The fans: corners joined through soft edges (:func:`soft_edges`), labelled as scipy labels components.

    At a soft edge the two faces' corners at its lower position's end join, and
    those at its higher's. Each fan is numbered by its lowest corner, in corner
    order, as ``connected_components`` numbers them.

    Parameters
    ----------
    order : (3 F,) int32 or int64
    soft : (3 F,) uint8

    Returns
    -------
    fan : (3 F,) of order's type
    fans : int
    """
    corners = order.shape[0]
    parent = np.empty(corners, order.dtype)  # int32 on a big mesh: 63 MB less fresh memory at 5 M faces
    for i in range(corners):
        parent[i] = i
    for i in range(corners - 1):
        mark = soft[i]
        if mark == 0:
            continue
        h, g = order[i], order[i + 1]
        fh, kh, fg, kg = h // 3, h % 3, g // 3, g % 3
        h_lo, h_hi = (3 * fh + kh, 3 * fh + (kh + 1) % 3) if mark & _H_UP else (3 * fh + (kh + 1) % 3, 3 * fh + kh)
        g_lo, g_hi = (3 * fg + kg, 3 * fg + (kg + 1) % 3) if mark & _G_UP else (3 * fg + (kg + 1) % 3, 3 * fg + kg)
        for x, y in ((h_lo, g_lo), (h_hi, g_hi)):
            rx, ry = _root(parent, x), _root(parent, y)
            if rx != ry:
                parent[max(rx, ry)] = min(rx, ry)
    # Each root is its fan's lowest corner (a union points the higher root at the
    # lower, and path halving keeps every pointer pointing lower): what
    # number_in_place takes.
    return parent, number_in_place(parent)


@jit
def corner_angles(vertices, faces, angle, start, stop):
    """``angle[i]``, for corners i in ``[start, stop)``: the angle of face ``i // 3`` at its corner ``i % 3``.

    ``atan2(|a x b|, a . b)`` of the two edges leaving the corner, as the numpy
    code computes it (accurate for any angle, where ``acos`` of the dot is not
    near 0 and pi).

    Parameters
    ----------
    vertices : (V, 3) float64
    faces : (F, 3) int32 or int64
    angle : (3 F,) float64
        Written at ``start .. stop``.
    start, stop : int
    """
    for i in range(start, stop):
        f, k = i // 3, i % 3
        p, q, r = vertices[faces[f, k]], vertices[faces[f, (k + 1) % 3]], vertices[faces[f, (k + 2) % 3]]
        ax, ay, az = q[0] - p[0], q[1] - p[1], q[2] - p[2]
        bx, by, bz = r[0] - p[0], r[1] - p[1], r[2] - p[2]
        cx, cy, cz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
        angle[i] = math.atan2(math.sqrt(cx * cx + cy * cy + cz * cz), ax * bx + ay * by + az * bz)


@jit
def fan_normals(vertices, faces, face_n, fan, fans, angle):
    """Each fan's vertex and unit normal: its faces' normals weighted by their corner angles, summed in corner order.

    Parameters
    ----------
    vertices : (V, 3) float64
    faces : (F, 3) int32 or int64
    face_n : (F, 3) float64
        :func:`face_normals`.
    fan : (3 F,) int32 or int64
        :func:`join_fans`.
    fans : int
    angle : (3 F,) float64
        :func:`corner_angles`.

    Returns
    -------
    out_vertices : (fans, 3) float64
    fan : (3 F,) int32 or int64
        ``fan`` itself.
    normals : (fans, 3) float64
    """
    normals = np.zeros((fans, 3))
    out_vertices = np.empty((fans, 3))
    fan_normals_of(vertices, faces, face_n, fan, angle, normals, out_vertices, 0, fans)
    return out_vertices, fan, normals


@jit
def fan_normals_of(vertices, faces, face_n, fan, angle, normals, out_vertices, first, end):
    """:func:`fan_normals` of the fans numbered ``first .. end`` only, into ``normals`` and ``out_vertices``.

    Every corner is visited in order and those of other fans skipped, so each
    fan's sum runs in corner order, as ``np.bincount`` sums: the bits of the
    numpy code, however the fans are shared out between threads.

    Parameters
    ----------
    normals : (fans, 3) float64
        Zero in rows ``first .. end``, where the unit normals are written.
    out_vertices : (fans, 3) float64
        Rows ``first .. end`` written.
    first, end : int
    """
    for i in range(fan.shape[0]):
        j = fan[i]
        if j < first or j >= end:
            continue
        f, k = i // 3, i % 3
        w = angle[i]
        for d in range(3):
            normals[j, d] += face_n[f, d] * w
            out_vertices[j, d] = vertices[faces[f, k], d]
    for j in range(first, end):
        n = normals[j]
        length = math.sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2])
        for d in range(3):
            n[d] = n[d] / length if length > 0 else 0.0


_MIX_1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX_2 = np.uint64(0x94D049BB133111EB)
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)


@inline
def _mix(h):
    """splitmix64's finaliser: every input bit moves about half the output bits."""
    h = (h ^ (h >> np.uint64(30))) * _MIX_1
    h = (h ^ (h >> np.uint64(27))) * _MIX_2
    return h ^ (h >> np.uint64(31))


@jit
def position_ids(vertices):
    """:func:`raycaster.triangles._positions` by hashing instead of sorting.

    The same partition of the rows as ``triangles._row_groups`` (rows equal as
    numbers share an id, and only they), numbered by first appearance instead
    of in sorted order, which no caller depends on: a lexsort of 2.6 M rows
    took about a second, one pass through an open-addressed table a tenth of it.
    In two steps, which ``triangles._positions`` runs on two threads for a
    large mesh: each row's first equal row (:func:`first_equal_rows`), then the
    numbering (:func:`number_in_place`).

    Parameters
    ----------
    vertices : (V, 3) float64

    Returns
    -------
    ids : (V,) int64
    groups : int
        How many distinct positions (ids run from 0 to ``groups - 1``).
    """
    n = vertices.shape[0]
    ids = np.empty(n, np.int64)
    first_equal_rows(vertices, np.full(position_table_size(n), -1, np.int64), 0, 1, ids)
    return ids, number_in_place(ids)


@jit
def position_table_size(n):
    """Slots of :func:`first_equal_rows`' table for ``n`` rows: at least half empty, so probes stay short."""
    size = 16
    while size < 2 * n:
        size *= 2
    return size


@jit
def first_equal_rows(vertices, table, part, parts, first):
    """``first[i]`` = the lowest index of a row equal to row i, for the rows of hash part ``part`` of ``parts``.

    Rows are hashed by the bits of their coordinates plus 0.0 (which turns
    -0.0 into 0.0, so that equal numbers have equal bits) and compared as
    numbers, so 0.0 and -0.0 are one position; a row with a NaN equals
    nothing, itself included, and is its own first (part 0 takes those).
    A row belongs to the part its hash's top bits name, and each part probes
    its own slice of ``table``, so parts run on threads at once without
    touching the same slot; rows are visited in order, so the first row stored
    in a slot is the lowest of its position. (An earlier version took the rows
    plus 0.0 as an array: 0.15 s of fresh memory at 2.6 M vertices.)

    Parameters
    ----------
    vertices : (V, 3) float64
    table : (S,) int64
        -1 everywhere, S a power of two at least ``2 V`` (:func:`position_table_size`);
        part ``part`` uses slots ``part * S / parts ..`` of it.
    part, parts : int
        ``parts`` a power of two.
    first : (V,) int64
        Written for this part's rows.
    """
    n = vertices.shape[0]
    size = table.shape[0] // parts
    base = part * size
    mask = np.uint64(size - 1)
    shift = np.uint64(0)
    while (np.uint64(1) << shift) < np.uint64(parts):
        shift += np.uint64(1)
    scratch = np.empty(3, np.float64)
    bits = scratch.view(np.int64)  # a row's coordinates' bits, through one small array
    for i in range(n):
        x, y, z = vertices[i, 0], vertices[i, 1], vertices[i, 2]
        if x != x or y != y or z != z:
            if part == 0:
                first[i] = i  # NaN equals nothing, itself included, as in the sort
            continue
        scratch[0], scratch[1], scratch[2] = x + 0.0, y + 0.0, z + 0.0
        b0, b1, b2 = bits[0], bits[1], bits[2]
        h = _mix(np.uint64(b0) + _GOLDEN)
        h = _mix(h ^ np.uint64(b1))
        h = _mix(h ^ np.uint64(b2))
        if shift > 0 and np.int64(h >> (np.uint64(64) - shift)) != part:
            continue
        slot = np.int64(h & mask)
        while True:
            j = table[base + slot]
            if j < 0:
                table[base + slot] = i
                first[i] = i
                break
            if vertices[j, 0] == x and vertices[j, 1] == y and vertices[j, 2] == z:
                first[i] = j
                break
            slot = (slot + 1) & (size - 1)


@jit
def number_in_place(links):
    """Groups numbered in order of their lowest member, written over ``links``.

    ``links[i]`` is ``i`` for the lowest member of its group and a lower member
    of the same group otherwise (:func:`first_equal_rows`' ``first``,
    :func:`join_fans`' union-find parents). A lowest member takes the next
    number; any other takes that of the lower member it links to, numbered
    already (only entries below the one read have been overwritten).

    Parameters
    ----------
    links : (n,) int32 or int64
        Overwritten with the group numbers, 0 .. groups - 1.

    Returns
    -------
    groups : int
    """
    groups = 0
    for i in range(links.shape[0]):
        r = links[i]
        if r == i:
            links[i] = groups
            groups += 1
        else:
            links[i] = links[r]
    return groups


#: Buckets longer than this are sorted by merge sort, shorter ones by insertion.
_SHORT_BUCKET = 16


@jit
def lexsort2(lo, hi, buckets, order):
    """``np.lexsort((hi, lo))`` for ``0 <= lo < buckets``, by buckets instead of comparisons.

    A stable counting sort on ``lo`` puts each bucket's rows in index order;
    a stable sort of each bucket on ``hi`` then gives the lexsort's order
    exactly. Buckets hold a few rows each on a mesh (the half-edges leaving one
    position), sorted by insertion; a long one (a fan of many triangles round
    one position) by merge sort, so that it costs n log n, not n^2.

    Parameters
    ----------
    lo : (n,) int64
        The primary key, each in ``[0, buckets)``.
    hi : (n,) int64
        The secondary key, any values.
    buckets : int
    order : (n,) int32 or int64
        Overwritten with the order; its type (one that holds ``n``) is also
        the bucket counts' (int32 halves their fresh memory on a big mesh).

    Returns
    -------
    order : (n,)
        The array passed.
    """
    n = lo.shape[0]
    start = np.zeros(buckets + 1, order.dtype)
    for i in range(n):
        start[lo[i] + 1] += 1
    for b in range(buckets):
        start[b + 1] += start[b]
    fill = start[:-1].copy()
    for i in range(n):
        order[fill[lo[i]]] = i
        fill[lo[i]] += 1
    for b in range(buckets):
        s, e = start[b], start[b + 1]
        if e - s <= _SHORT_BUCKET:
            for x in range(s + 1, e):
                row = order[x]
                key = hi[row]
                y = x - 1
                while y >= s and hi[order[y]] > key:  # strictly greater: equal keys keep their order
                    order[y + 1] = order[y]
                    y -= 1
                order[y + 1] = row
        else:
            rows = order[s:e].copy()
            keys = np.empty(e - s, np.int64)
            for x in range(e - s):
                keys[x] = hi[rows[x]]
            by = np.argsort(keys, kind="mergesort")  # stable
            for x in range(e - s):
                order[s + x] = rows[by[x]]
    return order


@jit
def edge_order(faces, ids, groups):
    """The half-edges of ``faces`` sorted as :func:`raycaster.triangles._smooth_normals` sorts them.

    Edge k of face f (half-edge ``3 f + k``) runs from corner k to corner k + 1;
    the order is ``np.lexsort((hi, lo))`` of the lower and higher position id of
    its two ends (:func:`lexsort2`), the ``order`` :func:`crease_fans` takes.

    Parameters
    ----------
    faces : (F, 3) int32 or int64
        Int32 only if ``3 F`` fits it (:func:`raycaster.triangles.index_array`).
    ids : (V,) int64
        The position id of each vertex, each in ``[0, groups)``.
    groups : int

    Returns
    -------
    order : (3 F,) of faces' type
    """
    count = faces.shape[0]
    order = np.empty(3 * count, faces.dtype)
    if groups <= 2**31 - 1:
        # int32 keys whenever the ids fit (any mesh memory holds): 126 MB less
        # fresh memory at 5 M triangles, and the sort about 15 % faster.
        lo32, hi32 = np.empty(3 * count, np.int32), np.empty(3 * count, np.int32)
        _half_edge_keys(faces, ids, lo32, hi32)
        return lexsort2(lo32, hi32, groups, order)
    lo, hi = np.empty(3 * count, np.int64), np.empty(3 * count, np.int64)
    _half_edge_keys(faces, ids, lo, hi)
    return lexsort2(lo, hi, groups, order)


@jit
def _half_edge_keys(faces, ids, lo, hi):
    """``lo``, ``hi`` (3 F,) = the lower and higher position id of each half-edge's two ends."""
    for f in range(faces.shape[0]):
        for k in range(3):
            a, b = ids[faces[f, k]], ids[faces[f, (k + 1) % 3]]
            lo[3 * f + k], hi[3 * f + k] = min(a, b), max(a, b)


@jit
def kept_order(order, keep):
    """:func:`edge_order` of ``faces[keep]``, from :func:`edge_order` of all the ``faces``.

    The sort is stable, so dropping the half-edges of the faces not kept leaves
    the others in the order a sort of them alone gives; each is renumbered to
    its face's place among the kept ones.

    Parameters
    ----------
    order : (3 F,) int32 or int64
    keep : (F,) bool

    Returns
    -------
    (3 K,) of order's type
        K the number of faces kept.
    """
    count = keep.shape[0]
    place = np.empty(count, order.dtype)
    kept = 0
    for f in range(count):
        place[f] = kept
        kept += 1 if keep[f] else 0
    out = np.empty(3 * kept, order.dtype)
    j = 0
    for i in range(order.shape[0]):
        h = order[i]
        f = h // 3
        if keep[f]:
            out[j] = 3 * place[f] + h % 3
            j += 1
    return out


@jit
def keep_triangles(vertices, faces, ids, groups):
    """:func:`raycaster.triangles.validate_triangles` after its checks: the faces worth keeping.

    A face is kept if its area is not zero (``|(b - a) x (c - a)| > 0`` in
    float64, as the numpy code computes it) and no face before it has the same
    three positions in any order. The duplicates are found as the numpy code's
    ``_row_groups`` of the sorted position triples finds them, the first of each
    group being the one kept: here the triples are sorted by :func:`lexsort2`
    on (lowest id, the other two as one number).

    Parameters
    ----------
    vertices : (V, 3) float64
    faces : (F, 3) int32 or int64
        Indices already checked to be in range; int32 only if the vertex count fits it.
    ids : (V,) int64
        The position id of each vertex (:func:`position_ids`), in ``[0, groups)``.
    groups : int

    Returns
    -------
    keep : (F,) bool
    """
    count = faces.shape[0]
    keep = np.empty(count, np.bool_)
    lo = np.empty(count, faces.dtype)  # position ids, below the vertex count
    rest = np.empty(count, np.int64)
    for f in range(count):
        i0, i1, i2 = faces[f, 0], faces[f, 1], faces[f, 2]
        va, vb, vc = vertices[i0], vertices[i1], vertices[i2]
        e1x, e1y, e1z = vb[0] - va[0], vb[1] - va[1], vb[2] - va[2]
        e2x, e2y, e2z = vc[0] - va[0], vc[1] - va[1], vc[2] - va[2]
        cx, cy, cz = e1y * e2z - e1z * e2y, e1z * e2x - e1x * e2z, e1x * e2y - e1y * e2x
        # The squared norm, not the norm: sqrt(s) > 0 exactly when s > 0, and
        # tiny components underflow to zero in the square as they do in numpy's.
        keep[f] = cx * cx + cy * cy + cz * cz > 0.0
        a, b, c = ids[i0], ids[i1], ids[i2]
        if a > b:
            a, b = b, a
        if b > c:
            b, c = c, b
        if a > b:
            a, b = b, a
        lo[f] = a
        rest[f] = b * groups + c  # below groups^2, far inside int64 for any mesh memory can hold
    order = lexsort2(lo, rest, groups, np.empty(count, faces.dtype))
    for x in range(1, count):
        if lo[order[x]] == lo[order[x - 1]] and rest[order[x]] == rest[order[x - 1]]:
            keep[order[x]] = False  # the first of its group is earlier in the order, and in the file
    return keep


@jit
def orient_to_normals(vertices, faces, normals, out):
    """:func:`raycaster.triangles.orient_to_normals` in one pass: ``out`` = ``faces``, each face whose winding
    normal points against the sum of its corner normals with its last two corners swapped.

    Parameters
    ----------
    vertices, normals : (V, 3) float64
    faces, out : (F, 3) int64
        ``out`` may be ``faces`` itself.

    Returns
    -------
    int
        How many faces were turned round.
    """
    turned = 0
    for f in range(faces.shape[0]):
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        ax, ay, az = vertices[a, 0], vertices[a, 1], vertices[a, 2]
        e1x, e1y, e1z = vertices[b, 0] - ax, vertices[b, 1] - ay, vertices[b, 2] - az
        e2x, e2y, e2z = vertices[c, 0] - ax, vertices[c, 1] - ay, vertices[c, 2] - az
        wx, wy, wz = e1y * e2z - e1z * e2y, e1z * e2x - e1x * e2z, e1x * e2y - e1y * e2x
        sx = normals[a, 0] + normals[b, 0] + normals[c, 0]
        sy = normals[a, 1] + normals[b, 1] + normals[c, 1]
        sz = normals[a, 2] + normals[b, 2] + normals[c, 2]
        out[f, 0] = a
        if wx * sx + wy * sy + wz * sz < 0.0:
            out[f, 1], out[f, 2] = c, b
            turned += 1
        else:
            out[f, 1], out[f, 2] = b, c
    return turned


@jit
def unit_rows(n, out):
    """``out`` = the rows of ``n`` divided by their length, zero where it is not positive (or is NaN).

    :func:`raycaster.triangles._stacked`'s ``np.divide(n, np.linalg.norm(n, axis=1,
    keepdims=True), where=length > 0)`` to the bit (numpy sums a row's three
    squares left to right, ``(x x + y y) + z z``, as here;
    ``tests/test_big_mesh.py`` holds the two equal), in one pass and with no
    temporaries; ``out`` may be ``n`` itself, or float32 (each quotient
    rounded once, as ``astype`` rounds it: :func:`raycaster.geometry._world_normals`).

    Parameters
    ----------
    n : (V, 3) float64
    out : (V, 3) float64 or float32
    """
    for i in range(n.shape[0]):
        x, y, z = n[i, 0], n[i, 1], n[i, 2]
        length = math.sqrt(x * x + y * y + z * z)
        if length > 0:
            out[i, 0], out[i, 1], out[i, 2] = x / length, y / length, z / length
        else:
            out[i, 0], out[i, 1], out[i, 2] = 0.0, 0.0, 0.0
