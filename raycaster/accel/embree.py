"""The Embree 4 C API backend: one BVH per shape, placed by instances.

Each shape's triangles go to Embree once, in the shape's own frame, recentred in
float64 on the centre of their box before the cast to float32 (so a mesh whose
file places it at 1e7 keeps its precision), and shared with Embree with no copy
(:class:`raycaster.accel.capi.TriangleBVH`). A top-level scene places them, one
instance per scene object, with the transform

    ``T = [A | A c + t - origin]``,

worked out in float64 from the object's world-from-object ``[A | t]``, the
shape's recentring ``c`` and the eye ``origin``, and rounded to float32 only
then. Moving the camera or an object therefore recommits the top level (a
fraction of a millisecond) and never rebuilds a BVH; the hits come back in the
eye's frame, as the embreex backend gives them.

Embree answers an instanced hit with the geometric normal in the shape's own
frame (``raycaster.accel.capi``'s docstring, tested there): :func:`trace`
turns it into the world by the inverse transpose of ``A``, which has the
orientation the embreex backend's flattened triangles give it (for a mirroring
``A`` too, where that backend reverses the winding instead). A ray exactly
through an edge shared by two triangles may report the other one of the two
after the float32 rounding of ``T``: both are hits of the triangle named at the
``t`` given (``tests/test_backends.py`` counts them).

The build quality is chosen by size (:func:`build_quality`):
``docs/performance.md`` gives the measurement.
"""

from __future__ import annotations

import itertools
import threading

import numpy as np

from ..shapes import TriangleSet
from ..transform import max_scale
from . import capi
from .embreex import RayHits, _box_and_sphere, box_bounds

#: From this many triangles up, a shape's BVH is built at Embree's LOW quality
#: under ``build_quality="auto"``: at 1.3 M triangles LOW builds in 0.13 s against
#: MEDIUM's 0.45 s and traces about 15 % slower, so it wins for any job of fewer
#: than about a dozen frames of the same shape (``benchmarks/embree_capi.py``).
LOW_QUALITY_FROM = 1_000_000

_QUALITY = {"low": capi.BUILD_QUALITY_LOW, "medium": capi.BUILD_QUALITY_MEDIUM, "high": capi.BUILD_QUALITY_HIGH}

_device_lock = threading.Lock()
_device: capi.Device | None = None
#: Embree's build threads for the device made next (``threads=N``); None is Embree's default, every hardware thread.
_device_threads: int | None = None


def device() -> capi.Device:
    """The process's one Embree device (made on first use)."""
    global _device
    with _device_lock:
        if _device is None:
            _device = capi.Device(_device_threads)
        return _device


def set_build_threads(threads: int | None) -> bool:
    """Embree's build threads (its ``threads=N`` device configuration) for this process.

    A sequence's worker renders with the threads it is given and no more
    (``docs/sequences.md``); Embree would otherwise build on every hardware
    thread of the machine. It takes effect when the device is made, so call it
    before the first render of the process.

    Returns
    -------
    bool
        False if the device was already made with other threads (it is kept:
        the BVHs built on it belong to it).
    """
    global _device_threads
    with _device_lock:
        if _device is not None:
            return threads == _device_threads
        _device_threads = threads
        return True


def available() -> bool:
    """Whether this backend can run: the library found and loaded, and numba to call it."""
    return capi.available() and capi.numba is not None


def unavailable_reason() -> str | None:
    """Why :func:`available` is False, or None."""
    if not capi.available():
        return capi.unavailable_reason()
    if capi.numba is None:
        return "numba is not installed"
    return None


def build_quality(option: str, triangles: int) -> int:
    """Embree's build quality for a shape of ``triangles``: ``option``, or by size for ``"auto"``."""
    if option == "auto":
        return capi.BUILD_QUALITY_LOW if triangles >= LOW_QUALITY_FROM else capi.BUILD_QUALITY_MEDIUM
    return _QUALITY[option]


class ShapeBVH:
    """One shape's triangles in its own frame, recentred on their box centre, and their BVH.

    Parameters
    ----------
    tris : TriangleSet
        Object-space triangles (float64 vertices).
    robust : bool
    quality : int
        Embree's build quality.

    Attributes
    ----------
    centre : (3,) float64
        What was taken off every vertex before the cast to float32.
    local_bounds : (10,) float64
        Box ``lo``, ``hi``, sphere ``centre``, ``radius`` of the float32 vertices
        Embree holds (:func:`raycaster.accel.embreex._box_and_sphere`).
    bvh : raycaster.accel.capi.TriangleBVH
    """

    def __init__(self, tris: TriangleSet, *, robust: bool, quality: int) -> None:
        v = np.asarray(tris.vertices, np.float64)
        if len(v):
            lo, hi = box_bounds(v)
            with np.errstate(over="ignore", invalid="ignore"):
                centre = 0.5 * lo + 0.5 * hi
            self.centre = np.where(np.isfinite(centre), centre, 0.0)
        else:
            self.centre = np.zeros(3)
        with np.errstate(over="ignore", invalid="ignore"):
            local = capi.padded_vertices(v, self.centre)
        self.local_bounds = _box_and_sphere(local)
        self.triangles = int(tris.faces.shape[0])
        self.bvh = capi.TriangleBVH(device(), local, tris.faces, robust=robust, quality=quality)


class EmbreeAccelerator:
    """The top level: one instance of a :class:`ShapeBVH` per scene object.

    Answers as :class:`raycaster.accel.Accelerator` does: ``geomID`` is the
    object's index, ``Ng`` the world-space geometric normal, everything relative
    to ``origin``.
    """

    def __init__(self, *, robust: bool) -> None:
        self.robust = robust
        self._top = capi.InstanceScene(device(), robust=robust)
        self._shapes: list[ShapeBVH] = []
        self.empty = True
        self.bounds = np.zeros((0, 10))
        self.normal_matrices = np.zeros((0, 3, 3))
        self.commits = 0

    def place(self, shapes: list[ShapeBVH], transforms: list[np.ndarray], origin: np.ndarray) -> None:
        """Place ``shapes[k]`` by world-from-object ``transforms[k]`` (4, 4), in the frame of ``origin``.

        Only the top level is committed; the shapes' BVHs are not touched. Do
        not call this while another thread traces (Embree's commits are not
        thread-safe): the renderer places before its bands start.
        """
        xfms, bounds, normals = [], [], []
        for shape, m in zip(shapes, transforms, strict=True):
            a = m[:3, :3]
            t = a @ shape.centre + m[:3, 3] - origin
            xfm = np.concatenate([a, t[:, None]], axis=1)
            xfms.append(xfm)
            normals.append(np.linalg.inv(a).T)
            bounds.append(_placed_bounds(shape.local_bounds, xfm))
        if len(shapes) == len(self._shapes) and all(a is b for a, b in zip(shapes, self._shapes, strict=True)):
            if xfms:
                self._top.update_transforms(xfms)
            self._top.commit()
        else:
            self._top.set_instances(list(zip([s.bvh for s in shapes], xfms, strict=True)))
        self.commits += 1
        self._shapes = list(shapes)
        self.empty = sum(s.triangles for s in shapes) == 0
        self.bounds = np.array(bounds, np.float64).reshape(len(bounds), 10)
        self.normal_matrices = np.ascontiguousarray(np.array(normals, np.float64).reshape(len(normals), 3, 3))

    @property
    def top_handle(self) -> int:
        """The committed top-level ``RTCScene``, for compiled loops that call Embree themselves."""
        return self._top.handle

    def run(self, origins: np.ndarray, directions: np.ndarray) -> dict:
        """The hits of (n, 3) float32 C-contiguous rays, as embreex's ``run(output=1)`` names them."""
        n = origins.shape[0]
        out = {
            "geomID": np.empty(n, np.int32),
            "primID": np.empty(n, np.int32),
            "u": np.empty(n, np.float32),
            "v": np.empty(n, np.float32),
            "Ng": np.empty((n, 3), np.float32),
            "tfar": np.empty(n, np.float32),
        }
        _trace(
            self._top.handle, origins, directions, self.normal_matrices,
            out["geomID"], out["primID"], out["u"], out["v"], out["Ng"], out["tfar"],
        )  # fmt: skip
        return out

    def intersect(self, origins: np.ndarray, directions: np.ndarray) -> RayHits:
        """Nearest hits of rays ``origins`` + t ``directions``, t > 0 (cast to float32 for Embree)."""
        o = np.ascontiguousarray(origins, np.float32)
        d = np.ascontiguousarray(directions, np.float32)
        out = self.run(o, d)
        return RayHits(t=out["tfar"], geom=out["geomID"], prim=out["primID"], u=out["u"], v=out["v"], ng=out["Ng"])


def _placed_bounds(local: np.ndarray, xfm: np.ndarray) -> np.ndarray:
    """(10,) box and sphere of ``local`` bounds (:func:`_box_and_sphere`) moved by ``xfm`` (3, 4)."""
    if local[9] < 0:  # no vertices: the empty box and radius -1 the cull skips
        return local.copy()
    a, t = xfm[:, :3], xfm[:, 3]
    with np.errstate(over="ignore", invalid="ignore"):
        corners = np.array(list(itertools.product(*zip(local[:3], local[3:6], strict=True))))
        placed = corners @ a.T + t
        # The local sphere holds every vertex, and so does its image: centre moved,
        # radius stretched by the transform's largest factor (grown a hair for rounding).
        radius = local[9] * max_scale(xfm) * (1.0 + 1e-6)
        return np.concatenate([placed.min(axis=0), placed.max(axis=0), a @ local[6:9] + t, [radius]])


if capi.numba is not None:

    @capi.inline
    def world_normal(normal_matrices, k, x, y, z):
        """Instance ``k``'s object-space ``Ng`` ``(x, y, z)`` in the world: its inverse transpose times it,
        in float64 and rounded to float32, as a band's hit arrays store it."""
        m = normal_matrices
        return (
            np.float32(m[k, 0, 0] * x + m[k, 0, 1] * y + m[k, 0, 2] * z),
            np.float32(m[k, 1, 0] * x + m[k, 1, 1] * y + m[k, 1, 2] * z),
            np.float32(m[k, 2, 0] * x + m[k, 2, 1] * y + m[k, 2, 2] * z),
        )

    @capi.jit
    def _trace(scene, origins, directions, normal_matrices, geom, prim, u, v, ng, tfar):
        """:func:`raycaster.accel.capi.intersect1` per ray; the object is the instance, ``Ng`` turned to world."""
        buf = capi.aligned_rayhit()
        words = buf.view(np.int32)
        for i in range(origins.shape[0]):
            capi.intersect1(
                scene, buf, origins[i, 0], origins[i, 1], origins[i, 2],
                directions[i, 0], directions[i, 1], directions[i, 2], np.float32(0.0), np.float32(np.inf),
            )  # fmt: skip
            k = words[capi.INST_ID]
            if words[capi.GEOM_ID] < 0 or k < 0:
                geom[i] = -1
                prim[i] = -1
                tfar[i] = np.inf
                continue
            geom[i] = k
            prim[i] = words[capi.PRIM_ID]
            u[i] = buf[capi.U]
            v[i] = buf[capi.V]
            tfar[i] = buf[capi.TFAR]
            ng[i, 0], ng[i, 1], ng[i, 2] = world_normal(
                normal_matrices, k,
                np.float64(buf[capi.NG_X]), np.float64(buf[capi.NG_Y]), np.float64(buf[capi.NG_Z]),
            )  # fmt: skip

else:  # pragma: no cover - the backend is not chosen without numba (available())

    def _trace(*args):
        raise ImportError("the embree backend needs numba")
