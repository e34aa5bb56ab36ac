"""Reading scene files: TOML in, a :class:`raycaster.scene.Scene` out.

``docs/scene-format.md`` describes every key; :data:`SCHEMA` lists the same keys
and a test keeps the two equal. As in pbrt-v4's ``ParameterDictionary``, each
parameter is read with its default at the point of use. A key the schema does not
list is an error, never ignored, so a typo cannot quietly fall back to a default.

Every problem is a :class:`raycaster.errors.SceneError` whose message says where
it is: ``<file>: <key path>: <what is wrong>``, e.g.
``scenes/x.toml: lights[1].cutoff: expected a number in (0, 90], got 120``.
Nothing in a scene file is evaluated, and mesh files are only read from disk.
"""

from __future__ import annotations

import codecs
import dataclasses
import json
import math
import os
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .camera import Camera
from .errors import SceneError
from .lights import LIGHT_TYPES, Light
from .materials import Material
from .meshes import load_mesh
from .scene import ImageSettings, Scene, SceneObject
from .shapes import Box, Cone, Cylinder, Mesh, Plane, Sphere
from .textures import FILTER_CHOICES
from .transform import max_scale, rotate, scale, translate
from .untrusted import ECHO_LIMIT, MAX_NESTING, TOML_SKIP, deepest_nesting, echo, nesting

CAMERA_TYPES = ("perspective", "orthographic")

SHAPE_TYPES = ("sphere", "box", "cylinder", "cone", "plane", "mesh")
NORMALS_MODES = ("auto", "smooth", "flat", "exact")

#: The keys each table accepts, with a one-line meaning; ``docs/scene-format.md``
#: has one table per entry. ``lights`` and ``objects`` hold the keys every light or
#: object takes; ``lights.<type>`` and ``objects.<shape>`` add those of one kind.
SCHEMA: dict[str, dict[str, str]] = {
    "scene": {
        "image": "resolution, sampling and background",
        "camera": "where the image is seen from",
        "materials": "named materials, one table each",
        "lights": "the light sources, an array of tables",
        "objects": "the shapes, an array of tables",
    },
    "image": {
        "width": "image width in pixels",
        "height": "image height in pixels",
        "samples": "samples per pixel",
        "background": "linear RGB where no object is hit",
        "tessellation_tolerance": "largest projected gap between a surface and its triangles, in pixels",
        "seed": "seed of the sample jitter",
        "texture_filter": "how texture maps are filtered: auto (each file's own), bilinear or nearest",
    },
    "camera": {
        "type": "the projection",
        "eye": "the centre of projection (COP)",
        "look_at": "a point on the view axis",
        "up": "which way is up in the image",
        "fov": "full vertical field of view, degrees",
        "window": "left, right, bottom, top of the window on the near plane",
        "near": "distance from the COP to the near plane",
    },
    "materials.*": {
        "ambient": "rho_a",
        "diffuse": "rho_d",
        "specular": "rho_s",
        "shininess": "the Phong exponent alpha",
    },
    "lights": {
        "type": "the kind of light",
        "name": "the light's name in messages",
        "ambient": "I_a",
    },
    "lights.point": {
        "position": "where the light is",
        "diffuse": "I_d",
        "specular": "I_s",
        "attenuation": "kc, kl, kq of the distance attenuation",
    },
    "lights.spot": {
        "position": "where the light is",
        "direction": "the spot axis, the way the light travels",
        "cutoff": "half-angle of the cone of light, degrees",
        "exponent": "cos^exponent falloff about the axis",
        "penumbra": "degrees inside the cutoff over which the light fades out",
        "diffuse": "I_d",
        "specular": "I_s",
        "attenuation": "kc, kl, kq of the distance attenuation",
    },
    "lights.directional": {
        "direction": "the way the light travels",
        "diffuse": "I_d",
        "specular": "I_s",
    },
    "lights.ambient": {},
    "objects": {
        "shape": "the kind of shape",
        "material": "name of a [materials] entry",
        "normals": "which normals shading uses",
        "transform": "world from object",
        "name": "the object's name in messages",
    },
    "objects.sphere": {"center": "centre", "radius": "radius"},
    "objects.box": {"center": "centre", "size": "edge lengths along x, y, z"},
    "objects.cylinder": {
        "base": "centre of one end",
        "top": "centre of the other end",
        "radius": "radius",
        "capped": "whether the ends are closed by discs",
    },
    "objects.cone": {
        "base": "centre of the base disc",
        "apex": "the tip",
        "radius": "radius of the base",
        "capped": "whether the base is closed by a disc",
    },
    "objects.plane": {
        "point": "centre of the square",
        "normal": "the side the square faces",
        "size": "side length of the square",
    },
    "objects.mesh": {"file": "mesh file, relative to the scene file"},
    "transform": {
        "translate": "offset, applied last",
        "rotate": "rotation, applied after scale",
        "scale": "scale factors, applied first",
        "matrix": "the whole 4x4 matrix instead",
    },
    "transform.rotate": {"axis": "rotation axis", "degrees": "right-handed angle about axis"},
}

#: Scene files are small (geometry belongs in mesh files); the cap stops a path
#: such as /dev/zero from filling memory before anything can be reported.
MAX_SCENE_BYTES = 64 * 1024 * 1024
#: The largest magnitude of any number in a scene, and the farthest any object
#: may reach from the origin. Embree traces in float32 (largest 3.4e38), and
#: squared distances must not overflow in shading; 1e12 leaves room for both
#: and is far beyond any scene anyone models.
MAX_MAGNITUDE = 1e12

#: Mesh files that :func:`load_scene` (and ``raycaster render``) frame as a whole scene.
MESH_SCENE_SUFFIXES = (".obj", ".ply", ".stl", ".off")
_SCENE_FILES = (
    "scene files are .toml (TOML) and .gltf or .glb (glTF 2.0); mesh files "
    f"({', '.join(MESH_SCENE_SUFFIXES)}) render directly"
)

_REQUIRED = object()  # the default of a key that must be given
_ABSENT = object()  # what _Table._raw returns for an absent key that has a default
_ORIGIN = (0.0, 0.0, 0.0)
_BLACK = (0.0, 0.0, 0.0)
_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")
_TABLE_HEADER = re.compile(rb"^[ \t]*(\[\[?)([^\]\n]*)\]", re.MULTILINE)


def load_scene(path: str | os.PathLike) -> Scene:
    """Read a TOML scene file, or a glTF 2.0 file (``.gltf``, ``.glb``).

    Parameters
    ----------
    path : str or path-like
        The scene file. Relative mesh paths in it are relative to its directory.
        A path ending in ``.gltf`` or ``.glb`` is read by
        :func:`raycaster.gltf.load_gltf_scene` (its meshes, camera and lights);
        a mesh file (``.obj``, ``.ply``, ``.stl``, ``.off``) becomes the scene of
        :func:`raycaster.meshview.mesh_document` (framed, lit, shaded).

    Returns
    -------
    Scene

    Raises
    ------
    SceneError
        If the file cannot be read, is not TOML, or describes an invalid scene.
        The message starts with ``str(path)`` and the key path of the problem.

    Examples
    --------
    >>> import pathlib, tempfile
    >>> file = pathlib.Path(tempfile.mkdtemp()) / "one.toml"
    >>> _ = file.write_text('[[objects]]\\nshape = "sphere"\\nradius = 2\\n')
    >>> load_scene(file).objects[0].shape.radius
    2.0
    """
    suffix = Path(path).suffix.lower()
    if suffix in (".gltf", ".glb"):
        from .gltf import load_gltf_scene

        return load_gltf_scene(path)
    if suffix in MESH_SCENE_SUFFIXES:
        from .meshview import mesh_document

        return mesh_document(path).scene()
    return parse_scene(read_document(path), path)


def read_document(path: str | os.PathLike) -> dict:
    """The tables of a TOML scene file, as :func:`tomllib.load` gives them, unchecked.

    What :func:`load_scene` parses, kept apart so that a scene can be re-made
    with values written in (:mod:`raycaster.edits`) without reading the file again.

    Raises
    ------
    SceneError
        If the file cannot be read or is not TOML.
    """
    label = str(path)
    try:
        with open(path, "rb") as f:
            raw = f.read(MAX_SCENE_BYTES + 1)
    except OSError as exc:
        raise SceneError(f"{label}: cannot read scene file: {exc.strerror or exc}") from None
    if len(raw) > MAX_SCENE_BYTES:
        raise SceneError(f"{label}: cannot read scene file: larger than {MAX_SCENE_BYTES // 2**20} MiB")
    # A byte-order mark, as some Windows editors write, is not an error.
    bom = len(codecs.BOM_UTF8) if raw.startswith(codecs.BOM_UTF8) else 0
    try:
        text = raw[bom:].decode("utf-8")
    except UnicodeDecodeError as exc:
        offset = bom + exc.start
        raise SceneError(
            f"{label}: cannot read scene file: not UTF-8 text (byte {raw[offset]:#04x} at offset {offset})"
        ) from None
    if not text.strip():
        # More often a failed copy or download than a scene; a comment makes it one.
        raise SceneError(f"{label}: the scene file is empty (a file with only a comment is the default scene)")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        if Path(path).suffix.lower() != ".toml":
            # Most likely not meant as TOML at all (a .dae, a .txt): say what is read as a scene.
            raise SceneError(f"{label}: not a scene file ({_SCENE_FILES}; read as TOML: {exc})") from None
        raise SceneError(f"{label}: invalid TOML: {exc}") from None
    except ValueError as exc:  # Python refuses to convert integers of more than 4300 digits
        raise SceneError(f"{label}: invalid TOML: {_too_many_digits(exc)}") from None
    except RecursionError:
        # tomllib recurses once per level; a file nested some 330 deep exhausts the stack.
        depth, line, key, opening = deepest_nesting(raw, TOML_SKIP)
        # The table the value is in: the last [header] (or [[header]]) before it.
        headers = list(_TABLE_HEADER.finditer(raw, 0, opening))
        table, levels = "", 1  # the top-level table is a level, as nesting() counts it
        if headers:
            table = headers[-1].group(2).decode("utf-8", errors="replace").strip()
            levels += table.count(".") + 1 + (headers[-1].group(1) == b"[[")
        where = ".".join(part.strip() for part in (*table.split("."), key) if part.strip())
        raise _too_deep(label, where or f"line {line}", f"{depth + levels}") from None
    return data


def _too_many_digits(exc: ValueError) -> str:
    """Python's refusal of a huge integer literal, without its advice to the programmer."""
    import sys

    digits = re.search(r"value has (\d+) digits", str(exc))
    limit = sys.get_int_max_str_digits()
    return f"an integer of {digits.group(1) if digits else 'too many'} digits (at most {limit} are read)"


def _too_deep(label: str | None, key: str | None, depth: str) -> SceneError:
    """Nesting beyond :data:`raycaster.untrusted.MAX_NESTING` (the top-level table counts as one level)."""
    where = echo(key) if key else "the top level"
    what = f"{where}: arrays and tables nested {depth} deep; at most {MAX_NESTING} levels are allowed"
    return SceneError(what if label is None else f"{label}: {what}")


def parse_scene(data: Mapping, path: str | os.PathLike | None = None, *, meshes: dict | None = None) -> Scene:
    """Build a scene from the tables of a parsed TOML file.

    Parameters
    ----------
    data : mapping
        As returned by :func:`tomllib.load`.
    path : str, path-like or None
        The file ``data`` came from: it prefixes messages, and relative mesh paths
        start at its directory. With None, messages have no file prefix and
        relative paths are relative to the working directory.
    meshes : dict, optional
        Meshes already loaded, kept between calls by whoever passes it (a
        sequence re-parses its scene once per frame): a mesh file named again
        with the same options is the same :class:`~raycaster.shapes.Mesh`
        object, so its BVH is not rebuilt. Its contents are this module's business.

    Returns
    -------
    Scene

    Examples
    --------
    >>> scene = parse_scene({"image": {"width": 32, "height": 24}})
    >>> scene.image.width, scene.camera.fov_deg, scene.objects
    (32, 45.0, [])
    >>> parse_scene({"camera": {"fovv": 30}})
    Traceback (most recent call last):
    ...
    raycaster.errors.SceneError: camera.fovv: unknown key (expected one of: type, eye, look_at, up, fov, window, near)
    """
    src = _Source(None if path is None else str(path), Path() if path is None else Path(path).parent)
    if meshes is not None:
        src = dataclasses.replace(src, meshes=meshes.setdefault("meshes", {}), spheres=meshes.setdefault("spheres", {}))
    depth, key = nesting(data)
    if depth > MAX_NESTING:
        raise _too_deep(src.label, key, f"{depth}")
    top = _Table(src, data, "", "scene")
    image = _read_image(top.table("image", "image"))
    camera = _read_camera(top.table("camera", "camera"), image)
    materials = {name: _read_material(t, name) for name, t in top.named_tables("materials", "materials.*").items()}
    lights = [_read_light(t) for t in top.table_array("lights", "lights", variant_key="type", variants=LIGHT_TYPES)]
    objects = [
        _read_object(t, materials)
        for t in top.table_array("objects", "objects", variant_key="shape", variants=SHAPE_TYPES)
    ]
    return Scene(
        image=image,
        camera=camera,
        materials=materials,
        lights=lights,
        objects=objects,
        path=None if path is None else Path(path),
    )


# -- the sections ------------------------------------------------------------


def _read_image(t: _Table) -> ImageSettings:
    defaults = ImageSettings()
    return ImageSettings(
        width=t.integer("width", defaults.width, lo=0, lo_open=True),
        height=t.integer("height", defaults.height, lo=0, lo_open=True),
        samples=t.integer("samples", defaults.samples, lo=1),
        background=t.rgb("background", defaults.background),
        tessellation_tolerance=t.number("tessellation_tolerance", defaults.tessellation_tolerance, lo=0, lo_open=True),
        seed=t.integer("seed", defaults.seed, lo=0),
        texture_filter=t.string("texture_filter", defaults.texture_filter, choices=FILTER_CHOICES),
    )


def _read_camera(t: _Table, image: ImageSettings) -> Camera:
    defaults = Camera()
    kind = t.string("type", defaults.type, choices=CAMERA_TYPES)
    window = t.vector("window", 4, None)
    if kind == "orthographic":
        if t.has("fov"):
            raise t.error("fov", "an orthographic camera has no field of view; give window instead")
        if window is None:
            raise t.error("window", "missing required key (an orthographic camera needs a window)")
    elif window is not None and t.has("fov"):
        raise t.error("fov", "give either fov or window, not both")
    if window is None and t.has("near"):
        raise t.error("near", "only allowed with window (the fov form puts the near plane at distance 1)")
    fov = None if window is not None else t.number("fov", defaults.fov_deg, lo=0, hi=180, lo_open=True, hi_open=True)
    camera = Camera(
        type=kind,
        eye=t.vec3("eye", defaults.eye),
        look_at=t.vec3("look_at", defaults.look_at),
        up=t.vec3("up", defaults.up),
        fov_deg=fov,
        window=window,
        near=t.number("near", defaults.near, lo=0, lo_open=True),
    )
    # A degenerate camera would otherwise surface only at render time, as NaN rays.
    try:
        camera.basis()
        camera.window_for(image.width, image.height)
    except SceneError as exc:  # these messages carry the key path already
        raise t.src.wrap(exc) from None
    return camera


def _read_material(t: _Table, name: str) -> Material:
    return Material(
        ambient=t.rgb("ambient", _BLACK, hi=1),
        diffuse=t.rgb("diffuse", _BLACK, hi=1),
        specular=t.rgb("specular", _BLACK, hi=1),
        shininess=t.number("shininess", 1.0, lo=0, lo_open=True),
        name=name,
    )


def _read_light(t: _Table) -> Light:
    kind = t.variant
    params = {"type": kind, "name": t.string("name", t.where), "ambient": t.rgb("ambient", _BLACK)}
    if kind != "ambient":
        params.update(diffuse=t.rgb("diffuse", _BLACK), specular=t.rgb("specular", _BLACK))
    if kind in ("point", "spot"):
        params.update(position=t.vec3("position"), attenuation=t.vector("attenuation", 3, (1.0, 0.0, 0.0), lo=0))
    if kind in ("spot", "directional"):
        params.update(direction=t.vec3("direction", nonzero=True))
    if kind == "spot":
        cutoff = t.number("cutoff", lo=0, hi=90, lo_open=True)
        params.update(
            cutoff_deg=cutoff,
            exponent=t.number("exponent", 0.0, lo=0),
            penumbra_deg=t.number("penumbra", 0.0, lo=0, hi=cutoff, hint=" (it cannot exceed the cutoff)"),
        )
    return Light(**params)


def _read_object(t: _Table, materials: dict[str, Material]) -> SceneObject:
    material = t.string("material", None)
    if material is not None and material not in materials:
        # Both from the file, so both bounded: a scene can define 100,000 materials.
        defined = echo(", ".join(list(materials)[:20]), ECHO_LIMIT) or "none"
        raise t.error("material", f"no material named {echo(repr(material))} (defined: {defined})")
    normals = t.string("normals", "auto", choices=NORMALS_MODES)
    if t.variant == "mesh" and normals == "exact":
        raise t.error(
            "normals", '"exact" is only for primitives: a mesh has no exact surface (use auto, smooth or flat)'
        )
    name = t.string("name", t.where)
    # The cheap checks first: a bad transform should not wait for a large mesh to load.
    transform = _read_transform(t.table("transform", "transform"))
    shape = _read_mesh(t, normals) if t.variant == "mesh" else _PRIMITIVES[t.variant](t)
    _check_reach(t, shape, transform)
    return SceneObject(shape, material=material, transform=transform, normals=normals, name=name)


def _check_reach(t: _Table, shape, transform: np.ndarray) -> None:
    """Every number is within MAX_MAGNITUDE, but a transform can multiply them (or a mesh file hold more)."""
    with np.errstate(all="ignore"):
        if isinstance(shape, Mesh):  # a shared mesh: its sphere is found once, not once per object
            if id(shape) not in t.src.spheres:
                t.src.spheres[id(shape)] = shape.bounding_sphere()
            center, radius = t.src.spheres[id(shape)]
        else:
            center, radius = shape.bounding_sphere()
        world_center = transform[:3, :3] @ center + transform[:3, 3]
        reach = float(np.linalg.norm(world_center)) + float(radius) * max_scale(transform)
    if not reach <= MAX_MAGNITUDE:
        raise t.src.error(
            f"{t.path('file')}: {shape.path}" if isinstance(shape, Mesh) else t.where,
            f"reaches {reach:.3g} from the origin; a scene must lie within {_num(MAX_MAGNITUDE)} of it "
            "(Embree traces in float32)",
        )


def _read_sphere(t: _Table) -> Sphere:
    return Sphere(center=t.vec3("center", _ORIGIN), radius=t.number("radius", lo=0, lo_open=True))


def _read_box(t: _Table) -> Box:
    return Box(center=t.vec3("center", _ORIGIN), size=t.vector("size", 3, 1.0, scalar=True, lo=0, lo_open=True))


def _read_cylinder(t: _Table) -> Cylinder:
    base = t.vec3("base")
    return Cylinder(
        base=base,
        top=_axis_end(t, "top", base),
        radius=t.number("radius", lo=0, lo_open=True),
        capped=t.boolean("capped", True),
    )


def _read_cone(t: _Table) -> Cone:
    base = t.vec3("base")
    return Cone(
        base=base,
        apex=_axis_end(t, "apex", base),
        radius=t.number("radius", lo=0, lo_open=True),
        capped=t.boolean("capped", True),
    )


def _read_plane(t: _Table) -> Plane:
    return Plane(
        point=t.vec3("point", _ORIGIN),
        normal=t.vec3("normal", nonzero=True),
        size=t.number("size", lo=0, lo_open=True),
    )


_PRIMITIVES = {
    "sphere": _read_sphere,
    "box": _read_box,
    "cylinder": _read_cylinder,
    "cone": _read_cone,
    "plane": _read_plane,
}


def _axis_end(t: _Table, key: str, base: np.ndarray) -> np.ndarray:
    end = t.vec3(key)
    if not np.linalg.norm(end - base) > 0:
        raise t.error(key, f"equals base, so the {t.variant} has no axis")
    return end


def _read_mesh(t: _Table, normals: str) -> Mesh:
    file = t.string("file")
    if not file:
        raise t.error("file", 'expected a path, got ""')
    if "://" in file:
        raise t.error("file", f"expected a local file, got the URL {_show(file)} (URLs are not followed)")
    if "\x00" in file:  # no file system allows it; Python's own error would be a ValueError
        raise t.error("file", f"expected a path, got {_show(file)} (it holds a NUL character)")
    # An absolute path replaces the base directory.
    path = t.src.base_dir / file
    # The same file with the same options is read, validated and (by the
    # renderer, which builds one BVH per shape object) built once, however many
    # objects place it: 200 objects of one 70k-triangle mesh took 3 minutes to
    # load when each read the file again. Each object's placement is its transform.
    try:
        key = (path.resolve(), normals)
    except (OSError, RuntimeError, ValueError):
        key = (path, normals)
    if key in t.src.meshes:
        return t.src.meshes[key]
    try:
        triangles = load_mesh(path, normals=normals, where=t.path("file"))
    except SceneError as exc:
        raise t.src.wrap(exc) from None
    mesh = t.src.meshes[key] = Mesh(path=path, triangles=triangles)
    return mesh


def _read_transform(t: _Table) -> np.ndarray:
    """World from object: ``T @ R @ S``, or the given matrix."""
    if t.has("matrix"):
        others = [key for key in ("translate", "rotate", "scale") if t.has(key)]
        if others:
            raise t.error("matrix", f"cannot be combined with {', '.join(others)}")
        m = t.matrix4("matrix")
        if not np.array_equal(m[3], [0.0, 0.0, 0.0, 1.0]):
            raise t.error(
                "matrix", f"the last row must be [0, 0, 0, 1] (an affine map), got {_show(t.data['matrix'][3])}"
            )
        checked = "matrix"
    else:
        rotation = np.eye(4)
        if t.has("rotate"):
            r = t.table("rotate", "transform.rotate")
            rotation = rotate(r.vec3("axis", nonzero=True), r.number("degrees"))
        s = t.vector("scale", 3, 1.0, scalar=True, lo=0, lo_open=True)
        m = translate(t.vec3("translate", _ORIGIN)) @ rotation @ scale(s)
        checked = "scale"  # the only factor that can make T R S singular
    if not _invertible(m[:3, :3]):
        raise t.error(checked, "the 3x3 part is not invertible, so normals cannot be transformed")
    return m


def _invertible(linear: np.ndarray) -> bool:
    # A condition number past 1/eps means singular to working precision: the
    # inverse transpose that normals need would be mostly round-off.
    with np.errstate(all="ignore"):
        if not np.linalg.cond(linear) < 1.0 / np.finfo(np.float64).eps:
            return False
        return bool(np.isfinite(np.linalg.inv(linear)).all())


# -- the reader --------------------------------------------------------------


@dataclass(frozen=True)
class _Source:
    """Where the data came from: the file label for messages and the base of relative paths."""

    label: str | None
    base_dir: Path
    #: Meshes already loaded, by (resolved file, normals mode): every object
    #: naming the same file with the same options shares one Mesh object.
    meshes: dict = field(default_factory=dict, compare=False)
    #: Bounding spheres of those meshes, by id: found once, not once per object.
    spheres: dict = field(default_factory=dict, compare=False)

    def message(self, text: str) -> str:
        return text if self.label is None else f"{self.label}: {text}"

    def error(self, where: str, what: str) -> SceneError:
        return SceneError(self.message(f"{where}: {what}" if where else what))

    def wrap(self, exc: SceneError) -> SceneError:
        """Prefix the file to an error raised with a key path but no file (camera, meshes)."""
        return SceneError(self.message(str(exc)))


@dataclass(frozen=True)
class _Range:
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False

    def __contains__(self, x: float) -> bool:
        if self.lo is not None and not (x > self.lo if self.lo_open else x >= self.lo):
            return False
        return self.hi is None or (x < self.hi if self.hi_open else x <= self.hi)

    def __str__(self) -> str:
        if self.lo is not None and self.hi is not None:
            return f"in {'(' if self.lo_open else '['}{_num(self.lo)}, {_num(self.hi)}{')' if self.hi_open else ']'}"
        if self.lo is not None:
            return f"{'>' if self.lo_open else '>='} {_num(self.lo)}"
        if self.hi is not None:
            return f"{'<' if self.hi_open else '<='} {_num(self.hi)}"
        return ""


class _Table:
    """One TOML table: typed getters that know the key path, and the unknown-key check.

    Parameters
    ----------
    src : _Source
    data : mapping
        The table's raw contents.
    where : str
        Its key path, e.g. ``lights[1]`` ("" for the top level).
    section : str
        The :data:`SCHEMA` entry listing its keys.
    variant_key : str, optional
        A key that selects further keys (a light's ``type``, an object's
        ``shape``): they come from ``SCHEMA[f"{section}.{variant}"]``.
    variants : tuple of str
        The values ``variant_key`` may take.
    """

    def __init__(self, src, data, where, section, *, variant_key=None, variants=()):
        self.src, self.where = src, where
        if not isinstance(data, Mapping):
            raise src.error(where, f"expected a table, got {_show(data)}")
        self.data = data
        self.keys = dict(SCHEMA[section])
        self.variant = None
        of = ""
        if variant_key is not None:
            self.variant = self.string(variant_key, choices=variants)
            self.keys.update(SCHEMA[f"{section}.{self.variant}"])
            of = f" for {variant_key} = {_show(self.variant)}"
        # Checked before any value, so a misspelt key is reported as such rather
        # than as the required key it was meant to be.
        for key in data:
            if key not in self.keys:
                raise self.error(key, f"unknown key{of} (expected one of: {', '.join(self.keys)})")

    def path(self, key: str) -> str:
        return _join(self.where, key)

    def error(self, key: str, what: str) -> SceneError:
        return self.src.error(self.path(key), what)

    def has(self, key: str) -> bool:
        return key in self.data

    def _raw(self, key, default):
        """The value given for ``key``, or ``_ABSENT`` when it is absent and has a default."""
        if key not in self.keys:  # a bug in this module, not in the scene
            raise KeyError(f"{key!r} is not in the schema of {self.where or 'the top level'}")
        if key in self.data:
            return self.data[key]
        if default is _REQUIRED:
            raise self.error(key, "missing required key")
        return _ABSENT

    # Scalars

    def number(self, key, default=_REQUIRED, *, lo=None, hi=None, lo_open=False, hi_open=False, hint=""):
        """A finite float within the range; ints are accepted, booleans are not."""
        value = self._raw(key, default)
        if value is _ABSENT:
            return default
        rng = _Range(lo, hi, lo_open, hi_open)
        if not _is_number(value):
            raise self.error(key, f"expected a number, got {_show(value)}")
        x = _finite(value)
        if x is None:
            raise self.error(key, f"expected a finite number, got {_show(value)}")
        if abs(x) > MAX_MAGNITUDE:
            raise self.error(key, f"expected a number of magnitude at most {_num(MAX_MAGNITUDE)}, got {_show(value)}")
        if x not in rng:
            raise self.error(key, f"expected a number {rng}{hint}, got {_show(value)}")
        return x

    def integer(self, key, default=_REQUIRED, *, lo=None, lo_open=False):
        """An int (not a float, even 2.0, and not a boolean) within the range."""
        value = self._raw(key, default)
        if value is _ABSENT:
            return default
        rng = _Range(lo, None, lo_open)
        if not isinstance(value, int) or isinstance(value, bool):
            raise self.error(key, f"expected an integer, got {_show(value)}")
        # TOML integers are 64-bit, though tomllib reads longer ones; those would
        # overflow the float arithmetic they feed (the camera window, for one).
        if not -(2**63) <= value < 2**63:
            raise self.error(key, f"expected a 64-bit integer, got {_show(value)}")
        if value not in rng:
            raise self.error(key, f"expected an integer {rng}, got {_show(value)}")
        return value

    def string(self, key, default=_REQUIRED, *, choices=None):
        value = self._raw(key, default)
        if value is _ABSENT:
            return default
        if not isinstance(value, str):
            raise self.error(key, f"expected a string, got {_show(value)}")
        if choices is not None and value not in choices:
            raise self.error(key, f"expected one of {', '.join(map(_show, choices))}, got {_show(value)}")
        return value

    def boolean(self, key, default=_REQUIRED):
        value = self._raw(key, default)
        if value is _ABSENT:
            return default
        if not isinstance(value, bool):
            raise self.error(key, f"expected true or false, got {_show(value)}")
        return value

    # Arrays

    def vector(self, key, n, default=_REQUIRED, *, scalar=False, lo=None, hi=None, lo_open=False, hi_open=False):
        """An (n,) float64 array of finite numbers, each within the range.

        With ``scalar``, one number stands for all ``n`` components.
        """
        value = self._raw(key, default)
        if value is _ABSENT:
            return default
        return _numbers(self.src, self.path(key), value, n, _Range(lo, hi, lo_open, hi_open), scalar=scalar)

    def vec3(self, key, default=_REQUIRED, *, nonzero=False):
        v = self.vector(key, 3, default)
        # The same norm the consumers divide by, so "nonzero" means they can.
        if nonzero and not np.linalg.norm(v) > 0:
            raise self.error(key, f"expected a nonzero vector, got {_show(self.data.get(key, v.tolist()))}")
        return v

    def rgb(self, key, default=_REQUIRED, *, hi=None):
        """Linear RGB, each channel >= 0 and at most ``hi`` (1 for reflectances)."""
        return self.vector(key, 3, default, lo=0, hi=hi)

    def matrix4(self, key):
        value = self._raw(key, _REQUIRED)
        if not (_is_array(value) and len(value) == 4):
            raise self.error(key, f"expected an array of 4 rows of 4 numbers, got {_show(value)}")
        return np.array([_numbers(self.src, f"{self.path(key)}[{i}]", row, 4, _Range()) for i, row in enumerate(value)])

    # Tables

    def table(self, key, section) -> _Table:
        """A sub-table; an absent one reads as empty, so all its defaults apply."""
        value = self._raw(key, {})
        return _Table(self.src, {} if value is _ABSENT else value, self.path(key), section)

    def named_tables(self, key, section) -> dict[str, _Table]:
        """A table of tables keyed by name, as ``[materials.red]``."""
        value = self._raw(key, {})
        value = {} if value is _ABSENT else value
        if not isinstance(value, Mapping):
            raise self.error(key, f"expected a table, got {_show(value)}")
        return {name: _Table(self.src, sub, _join(self.path(key), name), section) for name, sub in value.items()}

    def table_array(self, key, section, *, variant_key, variants) -> list[_Table]:
        """An array of tables, as ``[[lights]]``."""
        value = self._raw(key, [])
        value = [] if value is _ABSENT else value
        if not _is_array(value):
            raise self.error(key, f"expected an array of tables ([[{key}]]), got {_show(value)}")
        return [
            _Table(self.src, item, f"{self.path(key)}[{i}]", section, variant_key=variant_key, variants=variants)
            for i, item in enumerate(value)
        ]


def _join(where: str, key) -> str:
    """``where.key``, with the key quoted as TOML would need it (``materials."my red"``)."""
    key = str(key)
    if _BARE_KEY.fullmatch(key) and len(key) <= ECHO_LIMIT:
        segment = key
    else:  # quoted, capped and with control and bidirectional characters escaped (a key can be 1 MB)
        segment = echo(json.dumps(key[: ECHO_LIMIT + 1], ensure_ascii=False))
        segment = segment if segment.endswith('"') else segment + '"'
    return f"{where}.{segment}" if where else segment


def _is_number(value) -> bool:
    # TOML's true would otherwise pass as 1.
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _is_array(value) -> bool:
    return isinstance(value, (list, tuple))


def _finite(value) -> float | None:
    """``float(value)`` if it is finite, else None (NaN, inf, or an int too big for a float)."""
    try:
        x = float(value)
    except OverflowError:
        return None
    return x if math.isfinite(x) else None


def _numbers(src: _Source, where: str, value, n: int, rng: _Range, *, scalar: bool = False) -> np.ndarray:
    """Check that ``value`` is ``n`` finite numbers in ``rng`` (or one, with ``scalar``)."""

    def expected(adjective: str) -> str:
        array = f"an array of {n} {adjective}numbers"
        return f"a {adjective}number or {array}" if scalar else array

    items = [value] * n if scalar and _is_number(value) else value
    if not (_is_array(items) and len(items) == n and all(map(_is_number, items))):
        raise src.error(where, f"expected {expected('')}, got {_show(value)}")
    xs = [_finite(v) for v in items]
    if None in xs:
        raise src.error(where, f"expected {expected('finite ')}, got {_show(value)}")
    if any(abs(x) > MAX_MAGNITUDE for x in xs):
        raise src.error(
            where, f"expected {expected('')}, each of magnitude at most {_num(MAX_MAGNITUDE)}, got {_show(value)}"
        )
    if not all(x in rng for x in xs):
        raise src.error(where, f"expected {expected('')}, each {rng}, got {_show(value)}")
    return np.array(xs, dtype=np.float64)


def _num(x: float) -> str:
    """A range bound as written: 90, not 90.0; 1e12, not 1000000000000."""
    if abs(x) >= 1e6:
        return f"{x:.0e}".replace("e+", "e")
    return str(int(x)) if float(x).is_integer() else repr(float(x))


def _show(value, limit: int = 8) -> str:
    """A value as TOML would spell it, for "got ..." (long arrays shortened)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        text = echo(json.dumps(value[: ECHO_LIMIT + 1], ensure_ascii=False))
        return text if text.endswith('"') else text + '"'
    if isinstance(value, (list, tuple)):
        items = [_show(v, limit) for v in value[:limit]]
        return "[" + ", ".join(items + (["..."] if len(value) > limit else [])) + "]"
    if isinstance(value, Mapping):
        items = [f"{k} = {_show(v, limit)}" for k, v in list(value.items())[:limit]]
        return "{" + ", ".join(items + (["..."] if len(value) > limit else [])) + "}"
    return repr(value) if isinstance(value, (int, float)) else str(value)
