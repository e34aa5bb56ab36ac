"""Shapes: the analytic primitives, their tessellation and their exact surfaces.

Every primitive is turned into triangles for Embree. The tessellation is chosen
from a tolerance: the largest distance allowed between the true surface and the
triangles, in the shape's own (object) space. The renderer derives that tolerance
from the camera and resolution (see :func:`raycaster.scene.object_tolerance`), so
a small or distant sphere gets few triangles and a close-up gets many.

Curved parts (sphere, cylinder and cone sides) also keep their exact surface: the
renderer moves each hit on them onto the true quadric (as pbrt refines sphere
hits) and shades it with the exact normal, so triangles decide only coverage.

Each triangle carries a *part*: ``FLAT`` triangles are exact (box faces, caps,
planes, meshes); ``CURVED`` triangles approximate the shape's quadric.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

FLAT = 0
CURVED = 1

#: What a shape's curved triangles approximate, for the compiled refinement
#: (:meth:`Shape.quadric`, ``raycaster.kernels_numba.refine_lane``).
QUADRIC_NONE, QUADRIC_SPHERE, QUADRIC_CYLINDER, QUADRIC_CONE = 0, 1, 2, 3

#: Fewest and most segments around a curved primitive. The cap keeps a close-up
#: (camera almost on the surface) to about a million triangles per sphere.
MIN_SEGMENTS = 8
MAX_SEGMENTS = 1024


@dataclass
class TriangleSet:
    """Triangles of one object, in its object (or world) space.

    Parameters
    ----------
    vertices : (V, 3) float64
    faces : (F, 3) int32
        Vertex indices, counter-clockwise seen from outside.
    normals : (V, 3) float64
        Unit vertex normals (exact for primitives, from the file or computed for meshes).
    part : (F,) int8
        ``FLAT`` or ``CURVED`` per triangle.
    flat : bool
        Shade with the geometric normal instead of interpolating ``normals``.
    face_material : (F,) int32 or None
        Index into ``materials`` per triangle (meshes with their own materials).
    materials : list
        The mesh's own materials (:class:`raycaster.materials.Material`).
    uv : (F, 3, 2) float64 or None
        Texture coordinates at each triangle's three corners, in the order of
        ``faces`` (per corner, not per vertex, so that smoothing normals, which
        merges vertices by position, cannot merge across a texture seam); None
        for a mesh without any. Triangles of a part without them have (0, 0).
    """

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    part: np.ndarray
    flat: bool = False
    face_material: np.ndarray | None = None
    materials: list = field(default_factory=list)
    uv: np.ndarray | None = None

    @property
    def triangle_count(self) -> int:
        return int(self.faces.shape[0])

    def positions(self) -> TriangleSet:
        """The same triangles in the same order, with ``vertices`` and ``faces`` ready now.

        The set itself; a mesh still computing its normals
        (:class:`raycaster.triangles.LoadingTriangleSet`) answers with its
        vertices before the split, so that what needs only where the triangles
        are (the BVH, the bounds) need not wait for it.
        """
        return self


def _vec(value) -> np.ndarray:
    return np.asarray(value, dtype=np.float64).reshape(3)


def _perpendicular_frame(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors that with ``axis`` (unit) form a right-handed frame."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(axis, helper)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(axis, e1)


def segments_for(radius: float, tolerance: float, *, triangle_factor: float = 2.0) -> int:
    """Segments around a circle of ``radius`` so that no chord errs by more than ``tolerance``.

    A chord spanning angle ``theta`` lies ``radius (1 - cos(theta / 2))`` inside the
    circle. ``triangle_factor`` is the ratio of the angle a segment spans to the
    largest angle a face's circumcircle covers: 2 for a band of cylinder
    quads (the chord alone), sqrt(2) for a sphere's near-square quads split into
    right triangles (circumradius theta / sqrt(2)).
    """
    if not (tolerance > 0 and math.isfinite(tolerance)):
        return MAX_SEGMENTS if tolerance <= 0 else MIN_SEGMENTS
    ratio = tolerance / radius
    if ratio >= 1.0:
        return MIN_SEGMENTS
    theta = triangle_factor * math.acos(1.0 - ratio)
    n = math.ceil(2.0 * math.pi / theta) if theta > 0 else MAX_SEGMENTS
    return int(min(max(n, MIN_SEGMENTS), MAX_SEGMENTS))


def _roots(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Both roots of ``a t^2 + 2 b t + c = 0``, smaller first, all (n,) float64.

    Uses the cancellation-free form of the quadratic formula; a negative
    discriminant (a ray that grazes the true surface but hit an inscribed triangle
    just inside it) is clamped to 0, the nearest real answer. A root that does not
    exist (``a = 0`` leaves the linear root ``c / q`` alone) is NaN.
    """
    disc = np.sqrt(np.maximum(b * b - a * c, 0.0))
    q = -(b + np.copysign(disc, b))
    with np.errstate(divide="ignore", invalid="ignore"):
        t0 = q / a
        t1 = c / q
    t0 = np.where(np.isfinite(t0), t0, np.nan)
    t1 = np.where(np.isfinite(t1), t1, np.nan)
    return np.fmin(t0, t1), np.fmax(t0, t1)


def _first_root(
    roots: tuple[np.ndarray, np.ndarray], on_surface: tuple[np.ndarray, np.ndarray], t_hint: np.ndarray
) -> np.ndarray:
    """The first root ahead of the ray (``t > 0``) that lies on the shape's surface.

    That is the exact hit an analytic ray caster finds. The root nearest ``t_hint`` is
    not: near an outline a ray can enter an inscribed triangle past the middle of its
    exact chord, and the nearest root is then the exit, on the far side. Where no root
    qualifies (rounding at a rim, say), the root nearest ``t_hint`` is taken instead.
    """
    near, far = roots
    ok_near, ok_far = (on_surface[0] & (near > 0.0), on_surface[1] & (far > 0.0))
    with np.errstate(invalid="ignore"):
        closest = np.where(~(np.abs(far - t_hint) < np.abs(near - t_hint)), near, far)
    closest = np.where(np.isnan(closest), np.where(np.isnan(near), far, near), closest)
    closest = np.where(np.isnan(closest), t_hint, closest)
    return np.where(ok_near, near, np.where(ok_far, far, closest))


class Shape:
    """Base class: a surface in object space."""

    kind = "shape"

    def bounding_sphere(self) -> tuple[np.ndarray, float]:
        """Centre (3,) and radius of a sphere enclosing the shape, in object space."""
        raise NotImplementedError

    def curvature_radius(self) -> float:
        """The smallest radius of curvature the tessellation must follow (inf if flat)."""
        return math.inf

    def tessellate(self, tolerance: float) -> TriangleSet:
        """Triangles within ``tolerance`` of the surface, in object space."""
        raise NotImplementedError

    def refine(self, origins: np.ndarray, directions: np.ndarray, t_hint: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Move hits on the curved part onto the exact surface.

        Parameters
        ----------
        origins, directions : (n, 3) float64
            Rays in object space (directions need not be unit length).
        t_hint : (n,) float64
            The ray parameter of the triangle hit.

        Returns
        -------
        t : (n,) float64
            Ray parameter of the first exact hit ahead of the ray (``t > 0``) on the
            curved part, as an analytic ray caster finds it.
        normal : (n, 3) float64
            Unit outward normal of the exact surface there, in object space.
        """
        raise NotImplementedError

    def quadric(self) -> tuple[int, list[float]] | None:
        """The exact surface of the curved part for the compiled :meth:`refine`: ``(QUADRIC_*, parameters)``.

        None for a shape with no curved part. ``raycaster.kernels_numba.refine_lane``
        reads the parameters in the order each shape gives them, and computes
        what the shape's :meth:`refine` does, step for step.
        """
        return None


@dataclass
class Sphere(Shape):
    """A sphere, ``|p - center| = radius``, in object space.

    Parameters
    ----------
    center : (3,) float
    radius : float
        Must be positive (the scene parser checks it).

    Examples
    --------
    >>> Sphere(radius=2.0).bounding_sphere()[1]
    2.0
    """

    center: np.ndarray = field(default_factory=lambda: np.zeros(3))
    radius: float = 1.0
    kind = "sphere"

    def __post_init__(self) -> None:
        self.center = _vec(self.center)
        self.radius = float(self.radius)

    def bounding_sphere(self) -> tuple[np.ndarray, float]:
        return self.center, self.radius

    def curvature_radius(self) -> float:
        return self.radius

    def tessellate(self, tolerance: float) -> TriangleSet:
        n_lon = segments_for(self.radius, tolerance, triangle_factor=math.sqrt(2.0))
        # Latitude steps pi / n_lat no longer than the longitude steps 2 pi / n_lon: the
        # triangle factor assumes square quads, and n_lon // 2 for an odd n_lon made them
        # taller than wide (gaps up to 8 % over the tolerance).
        n_lat = max(math.ceil(n_lon / 2), 4)
        # Rings of latitude between the poles; the poles themselves are single
        # vertices joined to the first and last ring by fans (no degenerate quads).
        theta = np.linspace(0.0, np.pi, n_lat + 1)[1:-1]
        phi = np.linspace(0.0, 2.0 * np.pi, n_lon, endpoint=False)
        st, ct = np.sin(theta)[:, None], np.cos(theta)[:, None]
        ring = np.stack(
            [st * np.cos(phi)[None, :], st * np.sin(phi)[None, :], np.broadcast_to(ct, (theta.size, n_lon))],
            axis=-1,
        ).reshape(-1, 3)
        unit = np.vstack([[0.0, 0.0, 1.0], ring, [0.0, 0.0, -1.0]])
        n_rings = theta.size
        north, south = 0, unit.shape[0] - 1
        j = np.arange(n_lon)
        jn = (j + 1) % n_lon
        faces = [np.stack([np.full(n_lon, north), 1 + j, 1 + jn], axis=1)]
        for r in range(n_rings - 1):
            a, b = 1 + r * n_lon + j, 1 + r * n_lon + jn
            c, d = a + n_lon, b + n_lon
            faces.append(np.stack([a, c, d], axis=1))
            faces.append(np.stack([a, d, b], axis=1))
        last = 1 + (n_rings - 1) * n_lon
        faces.append(np.stack([last + j, np.full(n_lon, south), last + jn], axis=1))
        faces = np.vstack(faces).astype(np.int32)
        return TriangleSet(
            vertices=self.center + self.radius * unit,
            faces=faces,
            normals=unit,
            part=np.full(faces.shape[0], CURVED, dtype=np.int8),
        )

    def quadric(self) -> tuple[int, list[float]]:
        return QUADRIC_SPHERE, [*self.center, self.radius]

    def refine(self, origins, directions, t_hint):
        oc = origins - self.center
        a = np.einsum("ij,ij->i", directions, directions)
        b = np.einsum("ij,ij->i", oc, directions)
        c = np.einsum("ij,ij->i", oc, oc) - self.radius**2
        roots = _roots(a, b, c)
        t = _first_root(roots, (np.isfinite(roots[0]), np.isfinite(roots[1])), t_hint)
        n = (oc + t[:, None] * directions) / self.radius
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        return t, n


def _flat_patch(corners: np.ndarray, normal: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A quad from 4 corners (counter-clockwise about ``normal``) as 2 triangles."""
    faces = np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int32)
    return corners, faces, np.broadcast_to(normal, (4, 3))


def _combine(parts: list[tuple[np.ndarray, np.ndarray, np.ndarray, int]]) -> TriangleSet:
    vertices, faces, normals, part = [], [], [], []
    offset = 0
    for v, f, n, kind in parts:
        vertices.append(v)
        faces.append(f + offset)
        normals.append(n)
        part.append(np.full(f.shape[0], kind, dtype=np.int8))
        offset += v.shape[0]
    return TriangleSet(
        vertices=np.vstack(vertices).astype(np.float64),
        faces=np.vstack(faces).astype(np.int32),
        normals=np.vstack(normals).astype(np.float64),
        part=np.concatenate(part),
    )


@dataclass
class Box(Shape):
    """An axis-aligned box in object space (turn it with the object's transform).

    Parameters
    ----------
    center : (3,) float
    size : (3,) float, or one float for a cube
        Edge lengths along x, y and z.
    """

    center: np.ndarray = field(default_factory=lambda: np.zeros(3))
    size: np.ndarray = field(default_factory=lambda: np.ones(3))
    kind = "box"

    def __post_init__(self) -> None:
        self.center = _vec(self.center)
        self.size = np.broadcast_to(np.asarray(self.size, dtype=np.float64), (3,)).copy()

    def bounding_sphere(self) -> tuple[np.ndarray, float]:
        return self.center, float(np.linalg.norm(self.size) / 2)

    def tessellate(self, tolerance: float) -> TriangleSet:
        h = self.size / 2
        parts = []
        # Each face: its outward axis and two in-face axes with e1 x e2 = normal,
        # so the corners run counter-clockwise seen from outside.
        for axis in range(3):
            for sign in (1.0, -1.0):
                nrm = np.zeros(3)
                nrm[axis] = sign
                e1 = np.zeros(3)
                e1[(axis + 1) % 3] = 1.0
                e2 = np.cross(nrm, e1)
                c = self.center + nrm * h
                a1, a2 = e1 * h, e2 * h
                corners = np.array([c - a1 - a2, c + a1 - a2, c + a1 + a2, c - a1 + a2])
                parts.append((*_flat_patch(corners, nrm), FLAT))
        return _combine(parts)


@dataclass
class Plane(Shape):
    """A finite square of side ``size`` centred on ``point``, facing ``normal``."""

    point: np.ndarray = field(default_factory=lambda: np.zeros(3))
    normal: np.ndarray = field(default_factory=lambda: np.array([0.0, 1.0, 0.0]))
    size: float = 10.0
    kind = "plane"

    def __post_init__(self) -> None:
        self.point = _vec(self.point)
        n = _vec(self.normal)
        self.normal = n / np.linalg.norm(n)
        self.size = float(self.size)

    def bounding_sphere(self) -> tuple[np.ndarray, float]:
        return self.point, self.size / math.sqrt(2.0)

    def tessellate(self, tolerance: float) -> TriangleSet:
        e1, e2 = _perpendicular_frame(self.normal)
        h = self.size / 2
        c = self.point
        corners = np.array([c - h * e1 - h * e2, c + h * e1 - h * e2, c + h * e1 + h * e2, c - h * e1 + h * e2])
        return _combine([(*_flat_patch(corners, self.normal), FLAT)])


def _disc(center: np.ndarray, normal: np.ndarray, e1, e2, radius: float, n: int):
    """A triangle fan closing a circle of ``n`` segments, facing ``normal``."""
    phi = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    ring = center + radius * (np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2)
    verts = np.vstack([center, ring])
    j = np.arange(n)
    faces = np.stack([np.zeros(n, dtype=np.int64), 1 + j, 1 + (j + 1) % n], axis=1)
    # e1 x e2 = axis; flip the winding for a disc facing against the axis.
    if np.dot(np.cross(e1, e2), normal) < 0:
        faces = faces[:, [0, 2, 1]]
    return verts, faces.astype(np.int32), np.broadcast_to(normal, verts.shape)


@dataclass
class Cylinder(Shape):
    """A circular cylinder from the centre of its ``base`` disc to that of its ``top``.

    Parameters
    ----------
    base, top : (3,) float
        Centres of the two end discs; the axis runs between them.
    radius : float
    capped : bool
        Close both ends with discs; uncapped, it is an open tube.
    """

    base: np.ndarray = field(default_factory=lambda: np.zeros(3))
    top: np.ndarray = field(default_factory=lambda: np.array([0.0, 1.0, 0.0]))
    radius: float = 1.0
    capped: bool = True
    kind = "cylinder"

    def __post_init__(self) -> None:
        self.base, self.top = _vec(self.base), _vec(self.top)
        self.radius = float(self.radius)
        self.capped = bool(self.capped)

    @property
    def axis(self) -> np.ndarray:
        a = self.top - self.base
        return a / np.linalg.norm(a)

    def bounding_sphere(self) -> tuple[np.ndarray, float]:
        half = np.linalg.norm(self.top - self.base) / 2
        return (self.base + self.top) / 2, float(math.hypot(half, self.radius))

    def curvature_radius(self) -> float:
        return self.radius

    def tessellate(self, tolerance: float) -> TriangleSet:
        n = segments_for(self.radius, tolerance, triangle_factor=2.0)
        a = self.axis
        e1, e2 = _perpendicular_frame(a)
        phi = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
        radial = np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2
        verts = np.vstack([self.base + self.radius * radial, self.top + self.radius * radial])
        j = np.arange(n)
        jn = (j + 1) % n
        faces = np.vstack([np.stack([j, jn, n + jn], 1), np.stack([j, n + jn, n + j], 1)]).astype(np.int32)
        parts = [(verts, faces, np.vstack([radial, radial]), CURVED)]
        if self.capped:
            parts.append((*_disc(self.top, a, e1, e2, self.radius, n), FLAT))
            parts.append((*_disc(self.base, -a, e1, e2, self.radius, n), FLAT))
        return _combine(parts)

    def quadric(self) -> tuple[int, list[float]]:
        height = float(np.linalg.norm(self.top - self.base))
        return QUADRIC_CYLINDER, [*self.base, *self.axis, self.radius, height, float(self.capped)]

    def refine(self, origins, directions, t_hint):
        a = self.axis
        oc = origins - self.base
        # Components perpendicular to the axis: the side is |perp(p)| = radius.
        op = oc - np.outer(oc @ a, a)
        dp = directions - np.outer(directions @ a, a)
        qa = np.einsum("ij,ij->i", dp, dp)
        qb = np.einsum("ij,ij->i", op, dp)
        qc = np.einsum("ij,ij->i", op, op) - self.radius**2
        roots = _roots(qa, qb, qc)
        # Capped, the solid is closed: a ray from outside meets the side where it enters
        # the infinite cylinder (just beyond an end only through the sliver between the
        # cap's triangles and the true rim, and that root is the nearest one), so every
        # root counts. An open tube is also entered through its ends, and then only the
        # roots between base and top are on its surface.
        oy, dy, height = oc @ a, directions @ a, np.linalg.norm(self.top - self.base)
        on_surface = tuple(self.capped | ((oy + r * dy >= 0.0) & (oy + r * dy <= height)) for r in roots)
        t = _first_root(roots, on_surface, t_hint)
        n = op + t[:, None] * dp
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        return t, n


@dataclass
class Cone(Shape):
    """A circular cone from the centre of its ``base`` disc to its ``apex``.

    Parameters
    ----------
    base, apex : (3,) float
    radius : float
        Radius of the base disc.
    capped : bool
        Close the base with a disc.
    """

    base: np.ndarray = field(default_factory=lambda: np.zeros(3))
    apex: np.ndarray = field(default_factory=lambda: np.array([0.0, 1.0, 0.0]))
    radius: float = 1.0
    capped: bool = True
    kind = "cone"

    def __post_init__(self) -> None:
        self.base, self.apex = _vec(self.base), _vec(self.apex)
        self.radius = float(self.radius)
        self.capped = bool(self.capped)

    @property
    def height(self) -> float:
        return float(np.linalg.norm(self.apex - self.base))

    @property
    def axis(self) -> np.ndarray:
        return (self.apex - self.base) / self.height

    def bounding_sphere(self) -> tuple[np.ndarray, float]:
        # The sphere about the axis midpoint through the base rim also holds the apex.
        half = self.height / 2
        return (self.base + self.apex) / 2, float(math.hypot(half, self.radius))

    def curvature_radius(self) -> float:
        return self.radius

    def _side_normal(self, radial: np.ndarray) -> np.ndarray:
        # Outward normal of the side along the generator at a unit radial direction:
        # proportional to h * radial + r * axis.
        n = self.height * radial + self.radius * self.axis
        return n / np.linalg.norm(n, axis=-1, keepdims=True)

    def tessellate(self, tolerance: float) -> TriangleSet:
        n = segments_for(self.radius, tolerance, triangle_factor=2.0)
        a = self.axis
        e1, e2 = _perpendicular_frame(a)
        phi = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
        radial = np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2
        # The apex is split per segment, each copy with the normal at the middle
        # of its segment: one averaged apex normal would point along the axis.
        mid = phi + np.pi / n
        radial_mid = np.cos(mid)[:, None] * e1 + np.sin(mid)[:, None] * e2
        verts = np.vstack([self.base + self.radius * radial, np.broadcast_to(self.apex, (n, 3))])
        normals = np.vstack([self._side_normal(radial), self._side_normal(radial_mid)])
        j = np.arange(n)
        faces = np.stack([j, (j + 1) % n, n + j], axis=1).astype(np.int32)
        parts = [(verts, faces, normals, CURVED)]
        if self.capped:
            parts.append((*_disc(self.base, -a, e1, e2, self.radius, n), FLAT))
        return _combine(parts)

    def quadric(self) -> tuple[int, list[float]]:
        h, r = self.height, self.radius
        return QUADRIC_CONE, [*self.apex, *self.axis, h, r, (r / h) ** 2, float(self.capped)]

    def refine(self, origins, directions, t_hint):
        a = self.axis
        h, r = self.height, self.radius
        k = (r / h) ** 2
        # With y the height above the base and q the perpendicular offset, the side
        # is |q|^2 = k (h - y)^2; measure y from the apex to keep it homogeneous.
        oc = origins - self.apex
        oy, dy = oc @ a, directions @ a
        op = oc - np.outer(oy, a)
        dp = directions - np.outer(dy, a)
        qa = np.einsum("ij,ij->i", dp, dp) - k * dy * dy
        qb = np.einsum("ij,ij->i", op, dp) - k * oy * dy
        qc = np.einsum("ij,ij->i", op, op) - k * oy * oy
        roots = _roots(qa, qb, qc)
        # The quadric's second nappe, beyond the apex (y > 0), is no part of the cone;
        # without its base cap the cone also ends at the base (y = -h).
        low = -np.inf if self.capped else -h
        on_surface = tuple((y <= 0.0) & (y >= low) for y in (oy + r * dy for r in roots))
        t = _first_root(roots, on_surface, t_hint)
        p = op + t[:, None] * dp
        length = np.linalg.norm(p, axis=1, keepdims=True)
        radial = np.divide(p, length, out=np.zeros_like(p), where=length > 0)
        return t, self._side_normal(radial)


@dataclass
class Mesh(Shape):
    """A triangle mesh loaded from a file (see :mod:`raycaster.meshes`)."""

    path: Path = field(default_factory=Path)
    triangles: TriangleSet | None = None
    kind = "mesh"

    def bounding_sphere(self) -> tuple[np.ndarray, float]:
        from .accel.embreex import box_bounds  # (accel imports this module)

        v = self.triangles.positions().vertices  # the same box, without waiting for a mesh's normals
        lo, hi = box_bounds(v)  # column by column: v.min(axis=0) took 0.1 s of a 2.6 M-vertex load
        return (lo + hi) / 2, float(np.linalg.norm(hi - lo) / 2)

    def tessellate(self, tolerance: float) -> TriangleSet:
        return self.triangles
