"""Auto-framing: a camera that shows a whole set of points, centred, from a named view.

What ``raycaster render mesh.obj`` and a glTF file without a camera use
(:func:`raycaster.meshview.mesh_document`, :func:`raycaster.gltf.default_camera`).

The views are named in the frame of the *up* axis (+y by default, the
convention of OBJ, PLY and glTF; ``--up z`` for CAD and STL files that stand on
z). With up ``U``, *front* ``F`` (+z for y-up, -y for z-up) and *right*
``R = U x F``: ``front`` looks from ``+F`` (along ``-F``), ``back`` from ``-F``,
``right`` from ``+R``, ``left`` from ``-R``, ``top`` from ``+U`` (front at the
bottom of the image), ``bottom`` from ``-U``, and ``iso``, the default, from
``0.5 R + 0.5 U + F``: in front, above and to the right, a three-quarter view.

The fit is exact for the points given (a mesh's convex-hull vertices, or its
box's corners): the eye is moved back along the view until every point lies
inside the field of view shrunk by :data:`MARGIN`, and across the view until
their projection is centred. A ray caster has no near or far clipping plane to
choose: the camera's window is at distance 1 (the ``fov`` form), and rays reach
any depth, so a mesh 1e-6 across and one at 1e7 frame alike (the renderer
traces relative to the eye).
"""

from __future__ import annotations

import math

import numpy as np

from .camera import Camera
from .errors import SceneError

#: The named views, in the order ``--view`` lists them.
VIEWS = ("iso", "front", "back", "left", "right", "top", "bottom")
#: The up axes ``--up`` accepts.
UP_AXES = ("y", "z", "x", "-y", "-z", "-x")
#: Vertical field of view of a framed camera, degrees (as glTF's default camera).
FOV_DEG = 45.0
#: The points fill this fraction of the image's half-width or half-height, whichever is tighter.
MARGIN = 0.9
#: Above this many points the fit uses the box's eight corners, not the convex hull
#: (qhull is about 1 s per million points; the corners are a looser fit but instant).
HULL_LIMIT = 2_000_000

_AXES = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}


def up_vector(up: str | np.ndarray | tuple = "y") -> np.ndarray:
    """The unit up vector of ``up``: an axis name of :data:`UP_AXES` or a (3,) vector."""
    if isinstance(up, str):
        name = up.strip().lower().lstrip("+")
        sign = -1.0 if name.startswith("-") else 1.0
        axis = _AXES.get(name.lstrip("-"))
        if axis is None:
            raise SceneError(f"--up: expected one of {', '.join(UP_AXES)}, got {up!r}")
        return sign * np.asarray(axis)
    v = np.asarray(up, dtype=np.float64).reshape(3)
    length = float(np.linalg.norm(v))
    if not (length > 0 and math.isfinite(length)):
        raise SceneError(f"up: expected a finite nonzero vector, got {up!r}")
    return v / length


def view_axes(up: str | np.ndarray | tuple = "y") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(R, U, F)``: right, up and front unit vectors of the view frame (module docstring)."""
    u = up_vector(up)
    # Front is +z unless up is (nearly) along z; then it is -y for +z up and +y for -z up.
    front = np.array([0.0, 0.0, 1.0]) if abs(u[2]) < 0.9 else np.array([0.0, -math.copysign(1.0, u[2]), 0.0])
    front = front - u * float(front @ u)
    front /= np.linalg.norm(front)
    right = np.cross(u, front)
    return right, u, front


def view_direction(view: str, up: str | np.ndarray | tuple = "y") -> tuple[np.ndarray, np.ndarray]:
    """For a named view: the unit direction from the target to the eye, and the camera's up vector.

    Examples
    --------
    >>> d, up = view_direction("front")
    >>> d.tolist(), up.tolist()
    ([0.0, 0.0, 1.0], [0.0, 1.0, 0.0])
    >>> [round(x, 3) for x in view_direction("top")[1]]
    [0.0, 0.0, -1.0]
    """
    right, u, front = view_axes(up)
    table = {
        "front": (front, u),
        "back": (-front, u),
        "right": (right, u),
        "left": (-right, u),
        "top": (u, -front),  # the front of the object at the bottom of the image
        "bottom": (-u, front),
        "iso": (0.5 * right + 0.5 * u + front, u),
    }
    if view not in table:
        raise SceneError(f"--view: expected one of {', '.join(VIEWS)}, got {view!r}")
    d, cam_up = table[view]
    return d / np.linalg.norm(d), cam_up


def fit_points(vertices: np.ndarray) -> np.ndarray:
    """The points a fit needs: the convex hull's vertices, or the box's corners for a huge or flat set.

    Parameters
    ----------
    vertices : (n, 3) float
        World-space points, finite.

    Returns
    -------
    (m, 3) float64
        Points whose projection bounds that of every vertex from any view.
    """
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    if v.shape[0] == 0:
        raise SceneError("nothing to frame: no vertices")
    lo, hi = v.min(axis=0), v.max(axis=0)
    corners = np.array([(x, y, z) for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    if v.shape[0] <= 8:
        return v
    if v.shape[0] > HULL_LIMIT:
        return corners
    from scipy.spatial import ConvexHull, QhullError

    scale = float(np.max(hi - lo))
    if not scale > 0:
        return corners
    # Recentred and scaled to about 1, so that qhull's tolerances suit a mesh of any size or place.
    unit = (v - (lo + hi) / 2) / scale
    for options in (None, "QJ"):  # QJ (joggled input) makes a hull of a flat set too: its outline
        try:
            return v[ConvexHull(unit, qhull_options=options).vertices]
        except (QhullError, ValueError):
            continue
    return corners


def frame_points(
    points: np.ndarray,
    aspect: float,
    *,
    view: str = "iso",
    up: str | np.ndarray | tuple = "y",
    fov_deg: float = FOV_DEG,
    margin: float = MARGIN,
    direction: np.ndarray | None = None,
) -> Camera:
    """A perspective camera that shows every point, centred, from ``view``.

    Parameters
    ----------
    points : (n, 3) float
        World-space points to frame (:func:`fit_points` of a mesh's vertices).
    aspect : float
        Image width over height.
    view : str
        One of :data:`VIEWS`.
    up : str or (3,) float
        The up axis (:data:`UP_AXES`) the views are named in.
    fov_deg : float
        Vertical field of view.
    margin : float
        The points fill at most this fraction of the half-width and half-height.
    direction : (3,) float, optional
        From the target towards the eye, instead of ``view``'s (the camera's up is then ``up``).

    Returns
    -------
    Camera

    Raises
    ------
    SceneError
        When the points are all one point (or not finite): there is no size to frame.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if p.shape[0] == 0 or not np.isfinite(p).all():
        raise SceneError("nothing to frame: no finite points")
    lo, hi = p.min(axis=0), p.max(axis=0)
    center = (lo + hi) / 2
    size = float(np.linalg.norm(hi - lo))
    # Relative to the coordinates' magnitude: points that differ only in the last bits are one point.
    if not size > 64 * np.finfo(np.float64).eps * max(1.0, float(np.abs(center).max())):
        raise SceneError(f"a single point at {_show(center)}: it has no size to frame (the mesh has no extent)")
    if direction is None:
        w, cam_up = view_direction(view, up)
    else:
        w, cam_up = np.asarray(direction, np.float64) / np.linalg.norm(direction), up_vector(up)
    u = np.cross(cam_up, w)
    if not np.linalg.norm(u) > 1e-9:
        raise SceneError("up: parallel to the view direction")
    u /= np.linalg.norm(u)
    v = np.cross(w, u)
    tan_v = math.tan(math.radians(fov_deg) / 2) * margin
    tan_h = math.tan(math.radians(fov_deg) / 2) * aspect * margin
    rel = p - center
    a, b, c = rel @ u, rel @ v, rel @ w  # across, up the image, towards the eye
    # The target moves across the view by (da, db) and the eye sits at distance D
    # behind it: a point is inside when |a - da| <= tan_h (D - c), and likewise for b.
    # A few rounds of "fit the distance, then centre the projection" converge:
    # each centring moves the target by a fraction of the previous one.
    da = db = 0.0
    distance = 0.0
    for _ in range(8):
        need = np.maximum(np.abs(a - da) / tan_h, np.abs(b - db) / tan_v) + c  # a point's depth is D - c
        distance = float(need.max())
        # Every point in front of the eye, however it projects (a line along the view).
        distance = max(distance, float(c.max()) + 0.05 * size)
        depth = distance - c
        xs, ys = (a - da) / depth, (b - db) / depth
        mid_x, mid_y = (xs.max() + xs.min()) / 2, (ys.max() + ys.min()) / 2
        if abs(mid_x) < 1e-4 * tan_h and abs(mid_y) < 1e-4 * tan_v:
            break
        da += mid_x * distance
        db += mid_y * distance
    # The distance for the final centring (the loop may end on a move).
    need = np.maximum(np.abs(a - da) / tan_h, np.abs(b - db) / tan_v) + c
    distance = max(float(need.max()), float(c.max()) + 0.05 * size)
    target = center + da * u + db * v
    eye = target + distance * w
    camera = Camera(eye=eye, look_at=target, up=cam_up, fov_deg=fov_deg)
    if not (np.isfinite(camera.eye).all() and np.isfinite(camera.look_at).all()):
        raise SceneError("nothing to frame: the fit is not finite")
    camera.basis()  # eye != look_at, up not along the view: checked here, not at render time
    return camera


def _show(v: np.ndarray) -> str:
    return "[" + ", ".join(f"{x:.6g}" for x in v) + "]"
