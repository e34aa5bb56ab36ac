"""Embree 4 through its C API: the library the ``embreex`` wheel ships, called from numba.

embreex's ``run`` is a Cython loop over whole batches; a numba kernel cannot
call it ray by ray, and its ``TriangleMesh`` copies every vertex. This module
binds the same shared library directly:

- setup (device, scenes, geometry, commits) through :mod:`ctypes`, each call
  followed by ``rtcGetDeviceError``, so that a failure is a ``RuntimeError``
  naming the call;
- the per-ray query, ``rtcIntersect1``, as a numba ``ExternalFunction`` of a
  library loaded with ``llvmlite.binding.load_library_permanently``. Compiled
  code then names the symbol rather than a ctypes object, so ``cache=True``
  works (a ctypes global is a "dynamic global" that numba refuses to cache).

Objects: :class:`Device`, :class:`TriangleBVH` (one scene, one triangle
geometry, the caller's arrays shared with Embree, no copy) and
:class:`InstanceScene` (a top level placing BVHs by affine transforms, whose
transforms can be changed and recommitted without rebuilding the BVHs).
Kernels: :func:`intersect1` (one ray into a :func:`aligned_rayhit` buffer, for
use inside other njit code) and :func:`intersect_batch` (a drop-in for embreex's
``scene.run(o, d, output=1)``).

The ``RTCRayHit`` buffer, in 32-bit words (float32; the int fields are read
through an int32 view, where ``RTC_INVALID_GEOMETRY_ID`` is -1):

====  ===================  =========================================
word  field                after :func:`intersect1`
====  ===================  =========================================
0-2   ``org_x/y/z``        as given
3     ``tnear``            as given
4-6   ``dir_x/y/z``        as given
7     ``time``             0
8     ``tfar``             hit distance; on a miss the ``tfar`` given
9     ``mask``             0xFFFFFFFF (-1)
10    ``id``, 11 ``flags`` 0
12-14 ``Ng_x/y/z``         unnormalised geometric normal; 0 on a miss
15-16 ``u``, ``v``         barycentrics; 0 on a miss
17    ``primID``           triangle index; -1 on a miss
18    ``geomID``           -1 on a miss
19    ``instID[0]``        -1 on a miss or a hit not inside an instance
20    ``instPrimID[0]``    0 for a hit inside an instance, else -1
====  ===================  =========================================

(Layout from Embree 4's ``rtcore_ray.h``, ``RTC_MAX_INSTANCE_LEVEL_COUNT`` = 1 as
embreex's ``rtcore_ray.pxd`` declares it, and the project's notes for this
build; ``tests/test_embree_capi.py`` checks the words past 20 are left alone.)

Facts about instances, as checked by ``tests/test_embree_capi.py``
(``test_instance_*``) with world-from-object ``[A | t]``, ``A`` a rotation by
0.9 rad about the skew axis (1, -2, 0.7) times the non-uniform scale
(0.5, 1.5, 2.5), ``t`` = (0.3, -1.2, 2.0), on a 5,120-triangle icosphere, against
the same triangles moved to world space in float64 (rounded once to float32)
and built as a plain :class:`TriangleBVH`:

- ``Ng`` of a hit inside an instance is in the instanced BVH's **object space**:
  it equals ``(p1 - p0) x (p2 - p0)`` of the untransformed triangle (cosine
  > 1 - 1e-6; components to 1e-4 of the largest, Embree forming it from
  vertices taken relative to the ray origin in float32), while its cosine with
  the world-space normal falls below 0.5. ``Ng @ inv(A)`` (that is
  ``inv(A).T @ Ng``) is the world normal's direction (cosine > 1 - 1e-4).
  Embree's instancing tutorial transforms it the same way.
- ``tfar`` is in the **world ray's parameter**, in units of the direction given:
  Embree maps origin and direction by the inverse transform without
  renormalising, so ``o + tfar d`` is the world hit point. Against the
  world-space build: the hit points agree along the normal to 2e-6 of
  ``|o| + |p|`` (2e-7 seen), and ``t`` to 1e-5 relative wherever the ray is not
  grazing (cosine > 0.1) and the hit not within 0.5 of the origin (median 7e-8,
  99.9th percentile 1e-6); grazing rays and tiny ``t`` differ more, as any
  float32 rounding of the ray would.
- ``geomID`` is the triangle geometry's id *inside* the instanced BVH (always 0,
  one geometry per :class:`TriangleBVH`), ``primID`` the triangle's index in
  that BVH's ``faces``, and ``instID[0]`` the instance's index in the list given
  to :meth:`InstanceScene.set_instances` (Embree's documentation: instID "is set
  to the geometry ID of the instance in the top-level scene", and instance
  ``i`` is attached as geometry ``i``); ``instPrimID[0]`` is 0. Outside any
  instance ``instID[0]`` stays -1.
- Which neighbour a ray exactly through a shared edge hits is decided by float32
  rounding, and the instance rounds differently: of random rays 0-2 in 1e5
  name the other triangle; of rays aimed at edge midpoints about 45%. Both
  answers are hits of the triangle named at the ``t`` given (checked in
  float64). A ray grazing a silhouette edge may touch the mesh in one build
  and miss in the other; nowhere else did hit/miss differ.

Threads: queries are thread-safe and the kernels are ``nogil``. Commits are
not: do not commit a scene (``InstanceScene.commit``) while another thread
traces it.
"""

from __future__ import annotations

import ctypes
import ctypes.util
from pathlib import Path

import numpy as np

try:  # numba is optional in raycaster; the setup classes work without it, the kernels do not.
    import numba
    from numba import types as _nbtypes
except ImportError:  # pragma: no cover - exercised only on installs without numba
    numba = None

# ---------------------------------------------------------------------------
# Constants (Embree 4 public headers: rtcore_common.h, rtcore_scene.h,
# rtcore_geometry.h, rtcore_buffer.h). A wrong one does not error, it misbehaves.
RTC_GEOMETRY_TYPE_TRIANGLE = 0
RTC_GEOMETRY_TYPE_INSTANCE = 121
RTC_BUFFER_TYPE_INDEX = 0
RTC_BUFFER_TYPE_VERTEX = 1
RTC_FORMAT_UINT3 = 0x5003
RTC_FORMAT_FLOAT3 = 0x9003
RTC_FORMAT_FLOAT3X4_COLUMN_MAJOR = 0x9234  # 12 floats; 0x9244 would read 16
RTC_SCENE_FLAG_DYNAMIC = 1 << 0
RTC_SCENE_FLAG_ROBUST = 1 << 2
RTC_INVALID_GEOMETRY_ID = 0xFFFFFFFF

#: ``enum RTCBuildQuality``.
BUILD_QUALITY_LOW = 0
BUILD_QUALITY_MEDIUM = 1
BUILD_QUALITY_HIGH = 2

_ERROR_NAMES = {
    1: "RTC_ERROR_UNKNOWN",
    2: "RTC_ERROR_INVALID_ARGUMENT",
    3: "RTC_ERROR_INVALID_OPERATION",
    4: "RTC_ERROR_OUT_OF_MEMORY",
    5: "RTC_ERROR_UNSUPPORTED_CPU",
    6: "RTC_ERROR_CANCELLED",
}

# Word offsets into an RTCRayHit buffer (see the module docstring).
ORG_X, ORG_Y, ORG_Z, TNEAR = 0, 1, 2, 3
DIR_X, DIR_Y, DIR_Z, TIME = 4, 5, 6, 7
TFAR, MASK, RAY_ID, FLAGS = 8, 9, 10, 11
NG_X, NG_Y, NG_Z, U, V = 12, 13, 14, 15, 16
PRIM_ID, GEOM_ID, INST_ID, INST_PRIM_ID = 17, 18, 19, 20
#: Words in a buffer from :func:`aligned_rayhit`. Embree uses words 0-20 (RTCRayHit is 96 bytes with its
#: 16-byte padding, by the header); 32 leaves room, and the tests check words 21-31 stay untouched.
RAYHIT_WORDS = 32

# ---------------------------------------------------------------------------
# Finding and loading the library


def library_path() -> Path | None:
    """Where the Embree 4 shared library is, or None.

    Looked for beside the installed ``embreex`` package, where each wheel tool
    puts it: ``embreex.libs/libembree4-<hash>.so.4`` (Linux, auditwheel),
    ``embreex/.dylibs/libembree4*.dylib`` (macOS, delocate),
    ``embreex.libs/embree4*.dll`` (Windows, delvewheel); then the system's
    ``ctypes.util.find_library("embree4")``, which may return a bare name for
    the loader to resolve rather than a path.
    """
    try:
        import embreex
    except Exception:  # not installed, or its own libraries failed to load
        embreex = None
    if embreex is not None and getattr(embreex, "__file__", None):
        package = Path(embreex.__file__).resolve().parent
        for folder, pattern in (
            (package.parent / "embreex.libs", "libembree4-*.so.4"),
            (package.parent / "embreex.libs", "libembree4*.so*"),
            (package / ".dylibs", "libembree4*.dylib"),
            (package.parent / "embreex.libs", "embree4*.dll"),
        ):
            found = sorted(folder.glob(pattern))
            if found:
                return found[0]
    name = ctypes.util.find_library("embree4")
    return Path(name) if name else None


_c = ctypes.c_size_t  # every pointer and handle crosses as an integer
_SIGNATURES = {
    # name: (restype, argtypes)
    "rtcNewDevice": (_c, [ctypes.c_char_p]),
    "rtcReleaseDevice": (None, [_c]),
    "rtcGetDeviceError": (ctypes.c_int, [_c]),
    "rtcGetDeviceLastErrorMessage": (ctypes.c_char_p, [_c]),
    "rtcNewScene": (_c, [_c]),
    "rtcReleaseScene": (None, [_c]),
    "rtcSetSceneFlags": (None, [_c, ctypes.c_int]),
    "rtcSetSceneBuildQuality": (None, [_c, ctypes.c_int]),
    "rtcCommitScene": (None, [_c]),
    "rtcNewGeometry": (_c, [_c, ctypes.c_int]),
    "rtcReleaseGeometry": (None, [_c]),
    "rtcCommitGeometry": (None, [_c]),
    "rtcSetGeometryBuildQuality": (None, [_c, ctypes.c_int]),
    "rtcSetSharedGeometryBuffer": (None, [_c, ctypes.c_int, ctypes.c_uint, ctypes.c_int, _c, _c, _c, _c]),
    "rtcAttachGeometryByID": (None, [_c, _c, ctypes.c_uint]),
    "rtcDetachGeometry": (None, [_c, ctypes.c_uint]),
    "rtcSetGeometryInstancedScene": (None, [_c, _c]),
    "rtcSetGeometryTransform": (None, [_c, ctypes.c_uint, ctypes.c_int, _c]),
}


def _load():
    """(ctypes library, None) or (None, why not). Also makes ``rtcIntersect1`` visible to numba's linker."""
    try:
        import embreex  # noqa: F401  (loads the libtbb that libembree4 links against)
    except Exception as exc:  # available() must answer, never raise
        return None, f"embreex is not importable: {exc}"
    path = library_path()
    if path is None:
        return None, "no Embree 4 library found beside embreex or on the system"
    try:
        lib = ctypes.CDLL(str(path))
        for name, (restype, argtypes) in _SIGNATURES.items():
            fn = getattr(lib, name)
            fn.restype, fn.argtypes = restype, argtypes
        if numba is not None:
            import llvmlite.binding

            llvmlite.binding.load_library_permanently(str(path))
    except Exception as exc:  # available() must answer, never raise
        return None, f"{path}: {type(exc).__name__}: {exc}"
    return lib, None


_LIB, _LOAD_ERROR = _load()


def available() -> bool:
    """Whether the library was found and loaded (never raises)."""
    return _LIB is not None


def unavailable_reason() -> str | None:
    """Why :func:`available` is False, or None when it is True."""
    return _LOAD_ERROR


def _lib():
    if _LIB is None:
        raise RuntimeError(f"Embree 4 C API unavailable: {_LOAD_ERROR}")
    return _LIB


# ---------------------------------------------------------------------------
# Setup objects


class Device:
    """An Embree device (``rtcNewDevice``), released by :meth:`close` or when collected.

    Parameters
    ----------
    threads : int, optional
        Build threads (Embree's ``threads=N`` configuration); Embree's default,
        every hardware thread, when None. Queries run on the caller's threads.
    """

    def __init__(self, threads: int | None = None) -> None:
        self._ptr = 0
        lib = _lib()
        config = None
        if threads is not None:
            if int(threads) != threads or threads < 1:
                raise ValueError(f"threads: expected a positive integer, got {threads!r}")
            config = f"threads={int(threads)}".encode()
        ptr = lib.rtcNewDevice(config)
        if not ptr:
            raise RuntimeError(f"rtcNewDevice: {self._error_text(0) or 'returned NULL'}")
        self._ptr = ptr

    @property
    def handle(self) -> int:
        """The ``RTCDevice`` pointer."""
        if not self._ptr:
            raise RuntimeError("Device is closed")
        return self._ptr

    @staticmethod
    def _error_text(ptr: int) -> str | None:
        code = _LIB.rtcGetDeviceError(ptr)
        if code == 0:
            return None
        message = _LIB.rtcGetDeviceLastErrorMessage(ptr) or b""
        return f"{_ERROR_NAMES.get(code, f'error {code}')}: {message.decode(errors='replace')}"

    def call(self, name: str, *args):
        """Call Embree's ``name(*args)``, then raise ``RuntimeError`` naming it if the device holds an error."""
        result = getattr(_lib(), name)(*args)
        # A call on a NULL handle records its error per thread, not on the device.
        text = self._error_text(self.handle) or self._error_text(0)
        if text is not None:
            raise RuntimeError(f"{name}: {text}")
        return result

    def close(self) -> None:
        """Release the device (the scenes made on it hold their own references, in Embree)."""
        if self._ptr and _LIB is not None:
            _LIB.rtcReleaseDevice(self._ptr)
        self._ptr = 0

    def __enter__(self) -> Device:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:
        self.close()


def padded_vertices(vertices: np.ndarray, offset: np.ndarray | None = None) -> np.ndarray:
    """(V, 3) float32 C-contiguous copy of ``vertices`` (less ``offset``), viewing a (V + 1, 3) array.

    Embree reads each vertex with a 16-byte SSE load, so the buffer must be
    readable 4 bytes past the last vertex. :class:`TriangleBVH` shares an array
    made here with Embree as it is; pass it to avoid the copy in the constructor.

    ``offset`` (3,) is subtracted in the inputs' precision (float64 for float64
    vertices) and each difference rounded once to float32, as
    ``(vertices - offset).astype(np.float32)`` rounds it, without that
    expression's full-size temporary (63 MB at 2.6 M vertices).
    """
    vertices = np.asarray(vertices)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise ValueError(f"vertices: expected shape (V, 3), got {vertices.shape}")
    padded = np.zeros((vertices.shape[0] + 1, 3), np.float32)
    if offset is None:
        padded[:-1] = vertices
    else:
        np.subtract(vertices, offset, out=padded[:-1], casting="unsafe")
    return padded[:-1]


def _readable_past_end(a: np.ndarray, extra: int) -> bool:
    """Whether ``extra`` bytes after C-contiguous ``a``'s data lie inside the memory of the array that owns it."""
    owner = a
    while isinstance(owner.base, np.ndarray):
        owner = owner.base
    if owner.base is not None and not isinstance(owner.base, np.ndarray):
        return False  # memory from a buffer numpy does not own (mmap, bytes): its extent is not ours to assume
    start = a.__array_interface__["data"][0]
    own_start = owner.__array_interface__["data"][0]
    return start + a.nbytes + extra <= own_start + owner.nbytes


def _check_quality(quality: int) -> int:
    if quality not in (BUILD_QUALITY_LOW, BUILD_QUALITY_MEDIUM, BUILD_QUALITY_HIGH):
        raise ValueError(f"quality: expected BUILD_QUALITY_LOW, _MEDIUM or _HIGH (0, 1, 2), got {quality!r}")
    return int(quality)


class TriangleBVH:
    """One committed Embree scene holding one triangle geometry (geomID 0).

    Parameters
    ----------
    device : Device
    vertices : (V, 3) float
        Shared with Embree without a copy when float32, C-contiguous and
        readable 4 bytes past the end (an array from :func:`padded_vertices`, or
        any view into a larger array); copied into such an array otherwise.
    faces : (F, 3) int
        Vertex indices; shared as they are when uint32 or int32 and C-contiguous,
        copied to uint32 otherwise. Checked to lie in ``[0, V)``.
    robust : bool
        ``RTC_SCENE_FLAG_ROBUST``: watertight traversal, so that rays through
        shared edges of a closed mesh cannot slip through.
    quality : int
        ``BUILD_QUALITY_LOW``, ``_MEDIUM`` (Embree's default) or ``_HIGH``.

    An empty mesh (F = 0) gives a committed scene with no geometry, which every
    ray misses (:attr:`empty` is True).

    Examples
    --------
    >>> import numpy as np
    >>> from raycaster.accel import capi as ec
    >>> device = ec.Device()
    >>> bvh = ec.TriangleBVH(device, [[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    >>> out = ec.intersect(bvh.handle, np.array([[0.2, 0.2, 1.0]]), np.array([[0.0, 0.0, -1.0]]))
    >>> int(out["geomID"][0]), float(out["tfar"][0])
    (0, 1.0)
    """

    def __init__(
        self,
        device: Device,
        vertices: np.ndarray,
        faces: np.ndarray,
        *,
        robust: bool = True,
        quality: int = BUILD_QUALITY_MEDIUM,
    ) -> None:
        self.device = device
        self._scene = 0
        quality = _check_quality(quality)
        vertices = np.asarray(vertices)
        faces = np.asarray(faces)
        if vertices.ndim != 2 or vertices.shape[1] != 3:
            raise ValueError(f"vertices: expected shape (V, 3), got {vertices.shape}")
        if faces.ndim != 2 or faces.shape[1] != 3:
            raise ValueError(f"faces: expected shape (F, 3), got {faces.shape}")
        if len(faces) and not np.issubdtype(faces.dtype, np.integer):
            raise TypeError(f"faces: expected integers, got {faces.dtype}")
        if not (vertices.dtype == np.float32 and vertices.flags.c_contiguous and _readable_past_end(vertices, 4)):
            vertices = padded_vertices(vertices)
        if len(faces):
            lo, hi = int(faces.min()), int(faces.max())
            if lo < 0 or hi >= len(vertices):
                raise ValueError(f"faces: indices must lie in [0, {len(vertices)}), got [{lo}, {hi}]")
        if not (faces.dtype in (np.uint32, np.int32) and faces.flags.c_contiguous):
            faces = np.ascontiguousarray(faces, np.uint32)
        #: The arrays Embree reads; kept alive as long as this object.
        self.vertices, self.faces = vertices, faces
        self.robust, self.quality = robust, quality
        self.empty = len(faces) == 0

        self._scene = device.call("rtcNewScene", device.handle)
        device.call("rtcSetSceneFlags", self._scene, RTC_SCENE_FLAG_ROBUST if robust else 0)
        device.call("rtcSetSceneBuildQuality", self._scene, quality)
        if not self.empty:
            geom = device.call("rtcNewGeometry", device.handle, RTC_GEOMETRY_TYPE_TRIANGLE)
            try:
                # Per-geometry quality counts only in a LOW scene's two-level build; keep it the same.
                device.call("rtcSetGeometryBuildQuality", geom, quality)
                device.call(
                    "rtcSetSharedGeometryBuffer",
                    geom,
                    RTC_BUFFER_TYPE_VERTEX,
                    0,
                    RTC_FORMAT_FLOAT3,
                    vertices.ctypes.data,
                    0,
                    12,
                    len(vertices),
                )
                device.call(
                    "rtcSetSharedGeometryBuffer",
                    geom,
                    RTC_BUFFER_TYPE_INDEX,
                    0,
                    RTC_FORMAT_UINT3,
                    faces.ctypes.data,
                    0,
                    12,
                    len(faces),
                )
                device.call("rtcCommitGeometry", geom)
                device.call("rtcAttachGeometryByID", self._scene, geom, 0)
            finally:
                _LIB.rtcReleaseGeometry(geom)  # the scene holds its own reference
        device.call("rtcCommitScene", self._scene)

    @property
    def handle(self) -> int:
        """The committed ``RTCScene`` pointer, for :func:`intersect1` and :func:`intersect_batch`."""
        if not self._scene:
            raise RuntimeError("TriangleBVH is closed")
        return self._scene

    def close(self) -> None:
        """Release this handle on the scene (an :class:`InstanceScene` placing it holds Embree's own reference)."""
        if self._scene and _LIB is not None:
            _LIB.rtcReleaseScene(self._scene)
        self._scene = 0

    def __del__(self) -> None:
        self.close()


def instance_transform(xfm) -> np.ndarray:
    """(12,) float32, ``RTC_FORMAT_FLOAT3X4_COLUMN_MAJOR``, of a world-from-object affine matrix.

    Parameters
    ----------
    xfm : (3, 4) or (4, 4) float
        Row-major as numpy holds it: ``world = xfm[:3, :3] @ object + xfm[:3, 3]``.
        A (4, 4) matrix must have the last row ``0 0 0 1``.

    Raises ``ValueError`` on another shape, a projective last row, non-finite
    entries (also after rounding to float32) or a singular 3x3 part: Embree does
    not check, and a bad matrix can make a query spin.
    """
    m = np.asarray(xfm, dtype=np.float64)
    if m.shape not in ((3, 4), (4, 4)):
        raise ValueError(f"transform: expected shape (3, 4) or (4, 4), got {m.shape}")
    if not np.isfinite(m).all():
        raise ValueError("transform: entries must be finite")
    if m.shape == (4, 4) and not np.allclose(m[3], [0.0, 0.0, 0.0, 1.0], rtol=0.0, atol=1e-9):
        raise ValueError(f"transform: the last row of a (4, 4) matrix must be 0 0 0 1 (affine), got {m[3]}")
    with np.errstate(over="ignore"):
        column_major = np.ascontiguousarray(m[:3, :4].T, dtype=np.float32).ravel()
    if not np.isfinite(column_major).all():
        raise ValueError("transform: entries overflow float32")
    a = column_major[:9].reshape(3, 3).T.astype(np.float64)
    with np.errstate(all="ignore"):
        det = np.linalg.det(a)
        inverse_ok = det != 0.0 and np.isfinite(np.linalg.inv(a).astype(np.float32)).all()
    if not inverse_ok:
        raise ValueError(f"transform: the 3x3 part is singular (det {det:.3g})")
    return column_major


class InstanceScene:
    """A top-level scene of instances of :class:`TriangleBVH` (instance ``i`` has instID ``i``).

    Parameters
    ----------
    device : Device
        The device the BVHs were built on.
    robust : bool
        ``RTC_SCENE_FLAG_ROBUST`` for the top level.

    The top level is flagged ``RTC_SCENE_FLAG_DYNAMIC``: :meth:`update_transforms`
    then :meth:`commit` rebuild only it, over its few instance boxes, never the
    BVHs.

    Examples
    --------
    >>> import numpy as np
    >>> from raycaster.accel import capi as ec
    >>> device = ec.Device()
    >>> bvh = ec.TriangleBVH(device, [[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    >>> top = ec.InstanceScene(device)
    >>> top.set_instances([(bvh, np.eye(4)), (bvh, [[1, 0, 0, 5], [0, 1, 0, 0], [0, 0, 1, 0]])])
    >>> out = ec.intersect(top.handle, np.array([[5.2, 0.2, 1.0]]), np.array([[0.0, 0.0, -1.0]]))
    >>> int(out["instID"][0]), int(out["primID"][0])
    (1, 0)
    """

    def __init__(self, device: Device, *, robust: bool = True) -> None:
        self.device = device
        self._scene = 0
        self._geoms: list[int] = []
        self._bvhs: list[TriangleBVH] = []
        self._xfms: list[np.ndarray] = []
        self._dirty = False
        self._scene = device.call("rtcNewScene", device.handle)
        flags = RTC_SCENE_FLAG_DYNAMIC | (RTC_SCENE_FLAG_ROBUST if robust else 0)
        device.call("rtcSetSceneFlags", self._scene, flags)
        device.call("rtcCommitScene", self._scene)  # an empty, traceable top level

    def __len__(self) -> int:
        return len(self._geoms)

    def set_instances(self, instances) -> None:
        """Replace the instances by ``[(bvh, world_from_object), ...]`` and commit.

        Each transform as :func:`instance_transform` takes it; all are checked
        before anything changes.
        """
        instances = list(instances)
        for i, item in enumerate(instances):
            if not (isinstance(item, tuple | list) and len(item) == 2 and isinstance(item[0], TriangleBVH)):
                raise TypeError(f"instances[{i}]: expected a (TriangleBVH, transform) pair")
            if item[0].device is not self.device:
                raise ValueError(f"instances[{i}]: the BVH was built on another Device")
        xfms = [instance_transform(x) for _, x in instances]
        self._dirty = True  # until the commit below: a failure on the way leaves handle refusing
        self._detach_all()
        device = self.device
        for i, ((bvh, _), xfm) in enumerate(zip(instances, xfms, strict=True)):
            geom = device.call("rtcNewGeometry", device.handle, RTC_GEOMETRY_TYPE_INSTANCE)
            self._geoms.append(geom)  # released in _detach_all
            device.call("rtcSetGeometryInstancedScene", geom, bvh.handle)
            device.call("rtcSetGeometryTransform", geom, 0, RTC_FORMAT_FLOAT3X4_COLUMN_MAJOR, xfm.ctypes.data)
            device.call("rtcCommitGeometry", geom)
            device.call("rtcAttachGeometryByID", self._scene, geom, i)
        self._bvhs = [bvh for bvh, _ in instances]
        self._xfms = xfms
        self.commit()

    def update_transforms(self, xfms) -> None:
        """New world-from-object transforms, one per instance in order; then call :meth:`commit`.

        All are checked before any is set. Until :meth:`commit`, :attr:`handle`
        raises: Embree must not be queried between the two.
        """
        xfms = [instance_transform(x) for x in xfms]
        if len(xfms) != len(self._geoms):
            raise ValueError(f"update_transforms: expected {len(self._geoms)} transforms, got {len(xfms)}")
        self._dirty = True
        for geom, xfm in zip(self._geoms, xfms, strict=True):
            self.device.call("rtcSetGeometryTransform", geom, 0, RTC_FORMAT_FLOAT3X4_COLUMN_MAJOR, xfm.ctypes.data)
            self.device.call("rtcCommitGeometry", geom)
        self._xfms = xfms

    def commit(self) -> None:
        """Rebuild the top level (``rtcCommitScene``); not while another thread traces this scene."""
        self.device.call("rtcCommitScene", self._scene)
        self._dirty = False

    @property
    def transforms(self) -> list[np.ndarray]:
        """The (12,) float32 column-major transforms handed to Embree, per instance."""
        return list(self._xfms)

    @property
    def handle(self) -> int:
        """The committed top-level ``RTCScene`` pointer."""
        if not self._scene:
            raise RuntimeError("InstanceScene is closed")
        if self._dirty:
            raise RuntimeError("InstanceScene: transforms changed since the last commit(); call commit() first")
        return self._scene

    def _detach_all(self) -> None:
        for i, geom in enumerate(self._geoms):
            if self._scene:
                self.device.call("rtcDetachGeometry", self._scene, i)
            _LIB.rtcReleaseGeometry(geom)
        self._geoms, self._bvhs, self._xfms = [], [], []

    def close(self) -> None:
        """Release the top level and its instances (the BVHs stay valid)."""
        if _LIB is None:
            return
        for geom in self._geoms:
            _LIB.rtcReleaseGeometry(geom)
        self._geoms, self._bvhs, self._xfms = [], [], []
        if self._scene:
            _LIB.rtcReleaseScene(self._scene)
        self._scene = 0

    def __del__(self) -> None:
        self.close()


# ---------------------------------------------------------------------------
# Kernels (numba)

if numba is not None:
    jit = numba.njit(nogil=True, cache=True)
    inline = numba.njit(nogil=True, cache=True, inline="always")
    #: ``void rtcIntersect1(RTCScene, RTCRayHit*, RTCIntersectArguments*)``, resolved by name at link time.
    _rtc_intersect1 = _nbtypes.ExternalFunction(
        "rtcIntersect1", _nbtypes.void(_nbtypes.uintp, _nbtypes.uintp, _nbtypes.uintp)
    )
    #: ``void rtcIntersect8(const int* valid, RTCScene, RTCRayHit8*, RTCIntersectArguments*)``.
    _rtc_intersect8 = _nbtypes.ExternalFunction(
        "rtcIntersect8", _nbtypes.void(_nbtypes.uintp, _nbtypes.uintp, _nbtypes.uintp, _nbtypes.uintp)
    )
else:  # pragma: no cover - plain Python: aligned_rayhit works, a query raises

    def jit(fn):
        return fn

    inline = jit

    def _rtc_intersect1(scene, rayhit, args):
        raise ImportError("raycaster.accel.capi: queries need numba")

    def _rtc_intersect8(valid, scene, rayhit, args):
        raise ImportError("raycaster.accel.capi: queries need numba")


@inline
def aligned_rayhit():
    """A (32,) float32 RTCRayHit buffer, 16-byte aligned; works in numba code and from Python.

    Over-allocates by 4 words and starts the view at the first aligned word, as
    no allocator here promises more than 8-byte alignment.
    """
    raw = np.zeros(RAYHIT_WORDS + 4, np.float32)
    first = ((16 - (raw.ctypes.data & 15)) & 15) >> 2
    return raw[first : first + RAYHIT_WORDS]


@inline
def intersect1(scene, buf, ox, oy, oz, dx, dy, dz, tnear, tfar):
    """Nearest hit of the ray ``o + t d``, ``tnear <= t <= tfar``, into ``buf`` (numba code only).

    Parameters
    ----------
    scene : int
        ``TriangleBVH.handle`` or ``InstanceScene.handle``.
    buf : (>= 32,) float32, C-contiguous
        16-byte aligned (:func:`aligned_rayhit`); raises ``ValueError`` otherwise
        (Embree loads it with aligned SSE instructions and writes up to word 20).
        Read the answer at the word offsets ``GEOM_ID``, ``INST_ID``, ``PRIM_ID``
        (through ``buf.view(np.int32)``), ``U``, ``V``, ``NG_X..NG_Z``, ``TFAR``;
        or with :func:`hit_geom_id` and the other accessors.
    """
    if buf.ctypes.data & 15 or buf.shape[0] < RAYHIT_WORDS:
        raise ValueError("intersect1: the rayhit buffer must be 16-byte aligned and 32 words (use aligned_rayhit())")
    words = buf.view(np.int32)
    buf[ORG_X] = ox
    buf[ORG_Y] = oy
    buf[ORG_Z] = oz
    buf[TNEAR] = tnear
    buf[DIR_X] = dx
    buf[DIR_Y] = dy
    buf[DIR_Z] = dz
    buf[TIME] = 0.0
    buf[TFAR] = tfar
    words[MASK] = -1  # 0xFFFFFFFF: every geometry
    words[RAY_ID] = 0
    words[FLAGS] = 0
    buf[NG_X] = 0.0
    buf[NG_Y] = 0.0
    buf[NG_Z] = 0.0
    buf[U] = 0.0
    buf[V] = 0.0
    words[PRIM_ID] = -1
    words[GEOM_ID] = -1  # RTC_INVALID_GEOMETRY_ID
    words[INST_ID] = -1
    words[INST_PRIM_ID] = -1
    _rtc_intersect1(scene, buf.ctypes.data, 0)


#: ``RTCRayHit8``, structure of arrays: field ``f`` of lane ``j`` is word ``8 f + j``,
#: the fields in the order of ``RTCRayHit`` (``ORG_X`` ... ``INST_PRIM_ID``, 21 of
#: them; Embree 4's ``rtcore_ray.h``). 32-byte aligned.
RAYHIT8_WORDS = 8 * 21


@inline
def aligned_packet8():
    """(168,) float32 ``RTCRayHit8`` and (8,) int32 ``valid`` buffers, each 32-byte aligned.

    The fields Embree reads but never writes (``time``, ``mask``, ``id``,
    ``flags``) are set here, once: :func:`packet8_ray` then sets only what a
    query changes.
    """
    raw = np.zeros(RAYHIT8_WORDS + 8, np.float32)
    first = ((32 - (raw.ctypes.data & 31)) & 31) >> 2
    buf = raw[first : first + RAYHIT8_WORDS]
    words = buf.view(np.int32)
    for j in range(8):
        buf[8 * TIME + j] = 0.0
        words[8 * MASK + j] = -1
        words[8 * RAY_ID + j] = 0
        words[8 * FLAGS + j] = 0
    vraw = np.zeros(16, np.int32)
    vfirst = ((32 - (vraw.ctypes.data & 31)) & 31) >> 2
    return buf, vraw[vfirst : vfirst + 8]


@inline
def packet8_ray(buf, j, ox, oy, oz, dx, dy, dz, tnear, tfar):
    """Lane ``j`` of an :func:`aligned_packet8` buffer set to the ray ``o + t d``, ``tnear <= t <= tfar``,
    its hit reset (``geomID``, ``instID`` invalid), as :func:`intersect1` sets its one ray."""
    words = buf.view(np.int32)
    buf[8 * ORG_X + j] = ox
    buf[8 * ORG_Y + j] = oy
    buf[8 * ORG_Z + j] = oz
    buf[8 * TNEAR + j] = tnear
    buf[8 * DIR_X + j] = dx
    buf[8 * DIR_Y + j] = dy
    buf[8 * DIR_Z + j] = dz
    buf[8 * TFAR + j] = tfar
    words[8 * PRIM_ID + j] = -1
    words[8 * GEOM_ID + j] = -1
    words[8 * INST_ID + j] = -1
    words[8 * INST_PRIM_ID + j] = -1


#: ``RTC_RAY_QUERY_FLAG_COHERENT`` (``rtcore_ray.h``): the rays of a query are coherent.
RAY_QUERY_FLAG_COHERENT = 1 << 16


@inline
def coherent_arguments():
    """An ``RTCIntersectArguments`` for coherent rays: (16,) int32, 8-byte aligned, for :func:`intersect8`.

    As ``rtcInitIntersectArguments`` makes it (every feature, Embree's default
    query context, no filter or intersect callback: null pointers) but with
    the flag :data:`RAY_QUERY_FLAG_COHERENT`. The struct is ``flags`` (int32),
    ``feature_mask`` (uint32), then three pointers (``context``, ``filter``,
    ``intersect``), 32 bytes; the rest is room for a build with the optional
    ``minWidthDistanceFactor``.
    """
    args = np.zeros(8, np.int64).view(np.int32)
    args[0] = RAY_QUERY_FLAG_COHERENT
    args[1] = -1  # RTC_FEATURE_FLAG_ALL, 0xffffffff
    return args


@inline
def intersect8(scene, buf, valid, args):
    """``rtcIntersect8`` on the lanes of ``buf`` whose ``valid`` word is -1 (the others 0).

    ``args``: :func:`coherent_arguments`. Primary rays through neighbouring
    pixels share most of their traversal: a packet of 8 traced 18 % faster
    here than the same rays one by one, and Embree's packet traversal for
    coherent rays (the flag) takes less than half the time again: Embree's
    stage of ``benchmarks/direct_stages.py``'s 1 Mpix full frame went from
    134-145 to 58-63 ms. The hits are the same
    (``tests/test_embree_capi.py``), but for which of two triangles a ray
    exactly through their shared edge names (``kernels_numba.EDGE_BARYCENTRIC``).
    """
    _rtc_intersect8(valid.ctypes.data, scene, buf.ctypes.data, args.ctypes.data)


@inline
def retrace_lane(scene, buf, j, single, ox, oy, oz, dx, dy, dz):
    """Lane ``j`` of the packet ``buf`` traced again alone (:func:`intersect1` into ``single``), its answer copied in.

    Every field of the hit is replaced: ids, ``tfar``, ``u``, ``v`` and ``Ng``.
    """
    intersect1(scene, single, ox, oy, oz, dx, dy, dz, np.float32(0.0), np.float32(np.inf))
    words, one = buf.view(np.int32), single.view(np.int32)
    for f in (GEOM_ID, INST_ID, PRIM_ID, INST_PRIM_ID):
        words[8 * f + j] = one[f]
    for f in (TFAR, U, V, NG_X, NG_Y, NG_Z):
        buf[8 * f + j] = single[f]


@inline
def hit_geom_id(buf):
    """geomID of the last :func:`intersect1` into ``buf``; -1 on a miss."""
    return buf.view(np.int32)[GEOM_ID]


@inline
def hit_inst_id(buf):
    """instID[0]; -1 on a miss or a hit outside any instance."""
    return buf.view(np.int32)[INST_ID]


@inline
def hit_prim_id(buf):
    """primID; -1 on a miss."""
    return buf.view(np.int32)[PRIM_ID]


@inline
def _same_lengths(n, directions, geom, inst, prim, u, v, ng, tfar):
    """Whether every array of :func:`intersect_batch`'s signature holds ``n`` rows."""
    return (
        directions.shape[0] == n
        and geom.shape[0] == n
        and inst.shape[0] == n
        and prim.shape[0] == n
        and u.shape[0] == n
        and v.shape[0] == n
        and ng.shape[0] == n
        and tfar.shape[0] == n
    )


@jit
def intersect_batch(scene, origins, directions, geom, inst, prim, u, v, ng, tfar):
    """Nearest hits of ``n`` rays ``origins[i] + t directions[i]``, ``0 <= t``, into the outputs.

    Parameters
    ----------
    scene : int
        ``TriangleBVH.handle`` or ``InstanceScene.handle``.
    origins, directions : (n, 3) float32
    geom, inst, prim : (n,) int32
        Written: geomID, instID[0], primID; -1 on a miss (``inst`` also -1 for a
        hit outside any instance).
    u, v : (n,) float32
        Barycentrics; 0 on a miss.
    ng : (n, 3) float32
        Unnormalised geometric normal (object space inside an instance); 0 on a miss.
    tfar : (n,) float32
        Hit distance in units of ``directions``; ``inf`` on a miss.
    """
    n = origins.shape[0]
    if not _same_lengths(n, directions, geom, inst, prim, u, v, ng, tfar):
        raise ValueError("intersect_batch: every array must have the same length n as origins")
    buf = aligned_rayhit()
    words = buf.view(np.int32)
    for i in range(n):
        intersect1(
            scene,
            buf,
            origins[i, 0],
            origins[i, 1],
            origins[i, 2],
            directions[i, 0],
            directions[i, 1],
            directions[i, 2],
            np.float32(0.0),
            np.float32(np.inf),
        )
        geom[i] = words[GEOM_ID]
        inst[i] = words[INST_ID]
        prim[i] = words[PRIM_ID]
        u[i] = buf[U]
        v[i] = buf[V]
        ng[i, 0] = buf[NG_X]
        ng[i, 1] = buf[NG_Y]
        ng[i, 2] = buf[NG_Z]
        tfar[i] = buf[TFAR]


@jit
def intersect_packets(scene, origins, directions, coherent, geom, inst, prim, u, v, ng, tfar):
    """:func:`intersect_batch`'s answers, traced in packets of 8 consecutive rays (:func:`intersect8`).

    As the direct loop calls Embree (``raycaster.kernels_numba.render_band_direct``),
    but for its tracing again of hits at an edge: so rays ``8 k .. 8 k + 7``
    go together, which for a camera's row-major rays are neighbours in a row.
    ``coherent`` passes :func:`coherent_arguments`; False passes none, Embree's
    incoherent default. The outputs are :func:`intersect_batch`'s.
    """
    n = origins.shape[0]
    if not _same_lengths(n, directions, geom, inst, prim, u, v, ng, tfar):
        raise ValueError("intersect_packets: every array must have the same length n as origins")
    buf, valid = aligned_packet8()
    args = coherent_arguments()
    args_ptr = args.ctypes.data if coherent else 0
    words = buf.view(np.int32)
    for base in range(0, n, 8):
        lanes = min(8, n - base)
        for j in range(8):
            valid[j] = -1 if j < lanes else 0
            if j < lanes:
                i = base + j
                packet8_ray(
                    buf, j, origins[i, 0], origins[i, 1], origins[i, 2],
                    directions[i, 0], directions[i, 1], directions[i, 2], np.float32(0.0), np.float32(np.inf),
                )  # fmt: skip
        _rtc_intersect8(valid.ctypes.data, scene, buf.ctypes.data, args_ptr)
        for j in range(lanes):
            i = base + j
            hit = words[8 * GEOM_ID + j] >= 0
            geom[i] = words[8 * GEOM_ID + j]
            inst[i] = words[8 * INST_ID + j]
            prim[i] = words[8 * PRIM_ID + j]
            # A miss leaves a lane's u, v and Ng as they were: zeros, as intersect_batch gives.
            u[i] = buf[8 * U + j] if hit else 0.0
            v[i] = buf[8 * V + j] if hit else 0.0
            ng[i, 0] = buf[8 * NG_X + j] if hit else 0.0
            ng[i, 1] = buf[8 * NG_Y + j] if hit else 0.0
            ng[i, 2] = buf[8 * NG_Z + j] if hit else 0.0
            tfar[i] = buf[8 * TFAR + j]


def hit_arrays(n: int) -> dict:
    """Empty outputs for ``n`` rays, in :func:`intersect_batch`'s argument order, under :func:`intersect`'s keys."""
    return {
        "geomID": np.empty(n, np.int32),
        "instID": np.empty(n, np.int32),
        "primID": np.empty(n, np.int32),
        "u": np.empty(n, np.float32),
        "v": np.empty(n, np.float32),
        "Ng": np.empty((n, 3), np.float32),
        "tfar": np.empty(n, np.float32),
    }


def intersect(scene: int, origins, directions, *, packets: str | None = None) -> dict:
    """:func:`intersect_batch` with its outputs allocated: embreex's ``run(o, d, output=1)`` keys, plus ``instID``.

    Parameters
    ----------
    scene : int
        A scene ``handle``.
    origins, directions : (n, 3) float
        Cast to float32 C-contiguous.
    packets : {None, "incoherent", "coherent"}
        None traces ray by ray (:func:`intersect_batch`); otherwise in packets
        of 8 consecutive rays (:func:`intersect_packets`), with or without the
        coherent flag.

    Returns
    -------
    dict
        ``geomID``, ``instID``, ``primID`` (n,) int32; ``u``, ``v``, ``tfar``
        (n,) float32; ``Ng`` (n, 3) float32. Misses: ids -1, ``tfar`` inf
        (embreex leaves its 1e37), ``u``, ``v``, ``Ng`` 0.
    """
    if packets not in (None, "incoherent", "coherent"):
        raise ValueError(f"packets: expected None, 'incoherent' or 'coherent', got {packets!r}")
    origins = np.ascontiguousarray(origins, np.float32)
    directions = np.ascontiguousarray(directions, np.float32)
    if origins.ndim != 2 or origins.shape[1] != 3 or directions.shape != origins.shape:
        raise ValueError(f"origins, directions: expected two (n, 3) arrays, got {origins.shape}, {directions.shape}")
    out = hit_arrays(len(origins))
    if packets is None:
        intersect_batch(scene, origins, directions, *out.values())
    else:
        intersect_packets(scene, origins, directions, packets == "coherent", *out.values())
    return out
