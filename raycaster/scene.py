"""The scene: image settings, camera, materials, lights and objects.

A :class:`Scene` is plain data. :func:`raycaster.parser.load_scene` builds one from
a TOML file, and it can equally be built in Python::

    from raycaster import Scene, Camera, Light, Material, SceneObject, Sphere
    scene = Scene(
        camera=Camera(eye=(0, 0, 5)),
        materials={"red": Material(diffuse=(0.8, 0.1, 0.1), name="red")},
        lights=[Light("point", position=(5, 5, 5), diffuse=(1, 1, 1))],
        objects=[SceneObject(Sphere(radius=1.0), material="red")],
    )
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from .camera import Camera
from .errors import SceneError
from .lights import Light
from .materials import Material
from .shapes import Mesh, Shape
from .transform import max_scale, transform_points

NormalsMode = Literal["auto", "smooth", "flat", "exact"]

#: The default largest distance, in pixels on the image, between a primitive's
#: true surface and its triangles.
DEFAULT_TESSELLATION_TOLERANCE = 0.25


@dataclass
class ImageSettings:
    """Resolution, sampling and background.

    Parameters
    ----------
    width, height : int
        Pixels.
    samples : int
        Per pixel: 1 is the pixel centre; N > 1 is N stratified jittered samples
        from a fixed seed, box-filtered.
    background : (3,) float
        Linear RGB where nothing is hit.
    tessellation_tolerance : float
        Largest projected distance, in pixels, between a primitive's true surface
        and its triangles.
    seed : int
        Seed of the sample jitter (the same seed gives the same image).
    texture_filter : {"auto", "bilinear", "nearest"}
        How texture maps are filtered: ``auto`` takes each texture's own (a glTF
        sampler's ``magFilter``; bilinear where the file says nothing).
    """

    width: int = 640
    height: int = 480
    samples: int = 1
    background: np.ndarray = field(default_factory=lambda: np.zeros(3))
    tessellation_tolerance: float = DEFAULT_TESSELLATION_TOLERANCE
    seed: int = 0
    texture_filter: str = "auto"

    def __post_init__(self) -> None:
        self.background = np.asarray(self.background, dtype=np.float64).reshape(3)


@dataclass
class SceneObject:
    """One shape placed in the world with a material.

    Parameters
    ----------
    shape : Shape
        In object space.
    material : str or None
        Name of a material in :attr:`Scene.materials`; None uses the mesh's own
        materials (OBJ/MTL, glTF) or, failing those, a neutral grey.
    transform : (4, 4) float
        World from object, acting on column vectors.
    normals : {"auto", "smooth", "flat", "exact"}
        Shading normals. ``auto``: the exact surface normal for primitives; for
        meshes the file's vertex normals, else smooth normals that keep creases
        sharper than :data:`raycaster.triangles.CREASE_ANGLE_DEG` hard.
        ``smooth``: interpolated vertex normals. ``flat``: the triangle normal.
        ``exact``: the true surface normal (primitives only).
    name : str
        For messages and the probe, e.g. ``objects[2]``.
    """

    shape: Shape
    material: str | None = None
    transform: np.ndarray = field(default_factory=lambda: np.eye(4))
    normals: NormalsMode = "auto"
    name: str = "object"

    def __setattr__(self, name: str, value) -> None:
        # Coerced on every assignment, not only at construction: an edit such as
        # ``obj.transform = translate(...) @ rotate(...)`` or a nested list must
        # reach the renderer as the (4, 4) float64 it expects.
        if name == "transform":
            value = np.asarray(value, dtype=np.float64).reshape(4, 4)
        object.__setattr__(self, name, value)

    @property
    def uses_exact_surface(self) -> bool:
        """Whether hits on curved parts are refined onto the true surface."""
        return not isinstance(self.shape, Mesh) and self.normals in ("auto", "exact")


#: The material of an object that names none and whose mesh brings none.
DEFAULT_MATERIAL = Material(ambient=(0.1, 0.1, 0.1), diffuse=(0.7, 0.7, 0.7), name="default")


@dataclass
class Scene:
    """Everything needed to render an image.

    Attributes
    ----------
    image : ImageSettings
    camera : Camera
    materials : dict of str to Material
    lights : list of Light
    objects : list of SceneObject
    path : Path or None
        The file the scene was read from (for messages); None if built in Python.
    """

    image: ImageSettings = field(default_factory=ImageSettings)
    camera: Camera = field(default_factory=Camera)
    materials: dict[str, Material] = field(default_factory=dict)
    lights: list[Light] = field(default_factory=list)
    objects: list[SceneObject] = field(default_factory=list)
    path: Path | None = None

    def __getstate__(self) -> dict:
        # The render cache (raycaster.geometry) holds Embree scenes, which can
        # be neither copied nor pickled; a copy builds its own.
        state = self.__dict__.copy()
        state.pop("_render_cache", None)
        return state

    def translated(self, offset) -> Scene:
        """A deep copy with the camera, every light and every object moved by ``offset`` (3,).

        The same picture, placed elsewhere in the world: what the large-coordinate
        tests and benchmarks compare against the original.
        """
        import copy

        from .transform import translate

        offset = np.asarray(offset, dtype=np.float64).reshape(3)
        moved = copy.deepcopy(self)
        moved.camera.eye = moved.camera.eye + offset
        moved.camera.look_at = moved.camera.look_at + offset
        for light in moved.lights:
            light.position = light.position + offset
        for obj in moved.objects:
            obj.transform = translate(offset) @ obj.transform
        return moved

    def material_of(self, obj: SceneObject) -> Material:
        """The :class:`Material` an object is shaded with when it has no per-face ones."""
        if obj.material is None:
            return DEFAULT_MATERIAL
        try:
            return self.materials[obj.material]
        except KeyError:
            raise SceneError(f"{obj.name}.material: no material named {obj.material!r}") from None


def object_tolerance(scene: Scene, obj: SceneObject, width: int, height: int) -> float:
    """Object-space tessellation tolerance for ``obj`` at this camera and resolution.

    The image-space tolerance (``tessellation_tolerance`` pixels) is turned into a
    world distance at the depth of the object's nearest point, where a pixel is
    smallest, then into object space by the transform's largest stretch. In
    perspective a gap across the line of sight at angle ``theta`` off the view axis
    projects ``1 / cos(theta)`` larger than on the axis, so the distance is also
    scaled by the cosine of the largest angle at which the object can be seen.
    Returns 0 (the finest tessellation) for an object that reaches the eye's plane,
    and inf (the coarsest) for one wholly behind it, which no camera ray can reach.
    """
    cam = scene.camera
    center, radius = obj.shape.bounding_sphere()
    world_center = transform_points(obj.transform, center[None])[0]
    stretch = max_scale(obj.transform)
    world_radius = radius * stretch
    _, _, w = cam.basis()
    center_depth = float(np.dot(cam.eye - world_center, w))
    depth = center_depth - world_radius
    pixel = cam.pixel_size_at(max(depth, 0.0), width, height)
    if cam.type == "perspective":
        # Perspective rays go forward (d . -w = near > 0): behind the eye nothing is seen.
        if not center_depth + world_radius > 0.0:
            return math.inf
        # An object that reaches the COP (or behind it) gets the finest tessellation.
        if not depth > 1e-6 * max(world_radius, 1e-300):
            return 0.0
        pixel *= _cos_largest_view_angle(cam, world_center, world_radius, width, height)
    tol = scene.image.tessellation_tolerance * pixel / stretch
    return tol if math.isfinite(tol) else 0.0


def _cos_largest_view_angle(cam: Camera, center: np.ndarray, radius: float, width: int, height: int) -> float:
    """Cosine of the largest angle off the view axis at which a perspective camera sees
    any point of the ball (``center``, ``radius``), which lies wholly in front of the eye."""
    left, right, bottom, top = cam.window_for(width, height)
    near = cam.near_distance
    # No ray leaves the window: its farthest corner bounds the angle.
    cos_window = near / math.sqrt(near * near + max(left * left, right * right) + max(bottom * bottom, top * top))
    _, _, w = cam.basis()
    to_center = center - cam.eye
    distance = float(np.linalg.norm(to_center))
    axis_angle = math.acos(min(1.0, max(-1.0, float(np.dot(to_center, -w)) / distance)))
    angle = axis_angle + math.asin(min(1.0, radius / distance))
    return max(cos_window, math.cos(angle) if angle < math.pi / 2 else 0.0)
