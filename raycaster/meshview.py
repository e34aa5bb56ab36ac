"""A mesh file as a whole scene: ``raycaster render bunny.obj`` frames, lights and shades it.

:func:`mesh_document` writes the TOML tables a scene file for the mesh would
have (``[image]``, ``[camera]``, ``[[lights]]``, a material when the file brings
none, one ``[[objects]]`` with ``shape = "mesh"``) and returns them as a
:class:`raycaster.edits.SceneDocument`. So the scene rendered is, by
construction, the scene of a TOML file: ``--print-scene`` prints that file
(:meth:`SceneDocument.to_toml`), rendering the printed file gives the same
image, and ``--sweep``-style edits (``lights[0].diffuse``, ``camera.eye``)
apply to a mesh file as to any scene.

What it chooses (``docs/scene-format.md`` has the table):

- **camera**: perspective, 45 degrees vertical, fitted to the mesh's convex
  hull from ``view`` (:mod:`raycaster.framing`), up +y (``up`` changes it);
- **lights**: a rig fixed to that view (:data:`RIG`): a white key light from
  above left, a dimmer fill from the right, and an ambient light; all
  directional, so the mesh's size and place do not matter;
- **material**: the file's own (OBJ/MTL, glTF) where it has them, else
  :data:`NEUTRAL`, a light grey with a soft highlight, written into the tables;
- **image**: 640 x 480; a width or a height alone keeps 4:3.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from .edits import SceneDocument
from .errors import SceneError
from .framing import fit_points, frame_points
from .parser import MESH_SCENE_SUFFIXES

#: Mesh file endings rendered directly (glTF files are whole scenes, read by raycaster.gltf).
DIRECT_SUFFIXES = MESH_SCENE_SUFFIXES
#: Image size when neither side is given; one side alone keeps this aspect.
DEFAULT_WIDTH, DEFAULT_HEIGHT = 640, 480

#: The light rig, in the camera's frame: ``toward`` is the direction to the light
#: as ``(right, up, towards the eye)``; each light travels the opposite way.
RIG = (
    {"name": "key", "toward": (-0.5, 0.7, 0.6), "diffuse": 0.8, "specular": 0.5},
    {"name": "fill", "toward": (0.8, -0.1, 0.5), "diffuse": 0.2, "specular": 0.0},
)
#: The ambient light of the rig (``I_a``, grey).
RIG_AMBIENT = 0.1
#: The material of a mesh whose file brings none.
NEUTRAL = {"ambient": [0.7, 0.7, 0.7], "diffuse": [0.7, 0.7, 0.7], "specular": [0.25, 0.25, 0.25], "shininess": 32.0}


def image_size(width: int | None, height: int | None) -> tuple[int, int]:
    """As given; one side alone keeps 4:3; neither gives :data:`DEFAULT_WIDTH` x :data:`DEFAULT_HEIGHT`."""
    if width and height:
        return int(width), int(height)
    if width:
        return int(width), max(1, round(width * DEFAULT_HEIGHT / DEFAULT_WIDTH))
    if height:
        return max(1, round(height * DEFAULT_WIDTH / DEFAULT_HEIGHT)), int(height)
    return DEFAULT_WIDTH, DEFAULT_HEIGHT


def _floats(v) -> list[float]:
    return [float(x) for x in np.asarray(v, dtype=np.float64).reshape(-1)]


def rig_lights(camera) -> list[dict]:
    """The :data:`RIG` lights, as ``[[lights]]`` tables, for a camera's view."""
    u, v, w = camera.basis()
    lights = []
    for spec in RIG:
        toward = spec["toward"][0] * u + spec["toward"][1] * v + spec["toward"][2] * w
        lights.append(
            {
                "name": spec["name"],
                "type": "directional",
                "direction": _floats(-toward / np.linalg.norm(toward)),
                "diffuse": [spec["diffuse"]] * 3,
                "specular": [spec["specular"]] * 3,
            }
        )
    lights.append({"name": "ambient", "type": "ambient", "ambient": [RIG_AMBIENT] * 3})
    return lights


def mesh_document(
    path: str | os.PathLike,
    *,
    width: int | None = None,
    height: int | None = None,
    view: str = "iso",
    up: str = "y",
    normals: str = "auto",
) -> SceneDocument:
    """The scene a mesh viewer would show for a mesh file, as the tables of a TOML scene file.

    Parameters
    ----------
    path : path-like
        ``.obj``, ``.ply``, ``.stl`` or ``.off``.
    width, height : int, optional
        Image size (:func:`image_size`).
    view : str
        One of :data:`raycaster.framing.VIEWS`.
    up : str
        The up axis, one of :data:`raycaster.framing.UP_AXES`.
    normals : str
        The object's ``normals`` mode.

    Returns
    -------
    SceneDocument
        Its ``objects[0].file`` is the mesh's absolute path, so the tables mean
        the same scene wherever they are saved (:func:`scene_text` writes a
        relative one for a file saved beside it). ``doc.scene()`` is the scene;
        the mesh, loaded here once, is not read again.

    Raises
    ------
    SceneError
        For a mesh that cannot be read, has no triangles, or is a single point.

    Examples
    --------
    >>> doc = mesh_document("../shared/data/stanford-bunny.obj", width=320)  # doctest: +SKIP
    >>> doc.get("image.height"), doc.get("camera.fov")  # doctest: +SKIP
    (240, 45.0)
    """
    path = Path(path)
    w, h = image_size(width, height)
    try:
        file = str(path.resolve())
    except (OSError, RuntimeError):
        file = str(path.absolute())
    obj = {"shape": "mesh", "file": file, "name": path.stem or "mesh"}
    if normals != "auto":
        obj["normals"] = normals
    data = {"image": {"width": w, "height": h}, "objects": [obj]}
    doc = SceneDocument(data, path)
    # Loads the mesh (kept by the document for the scenes made from it).
    try:
        mesh = doc.scene(keep=False).objects[0].shape
    except SceneError as exc:
        # The user gave a mesh, not a scene file: the key path of the made-up table means nothing to them.
        raise SceneError(_as_mesh_message(str(exc), path, file)) from None
    tris = mesh.triangles
    try:
        camera = frame_points(fit_points(tris.vertices), w / h, view=view, up=up)
    except SceneError as exc:
        raise SceneError(f"{path}: {exc}") from None
    doc.data["camera"] = {
        "eye": _floats(camera.eye),
        "look_at": _floats(camera.look_at),
        "up": _floats(camera.up),
        "fov": float(camera.fov_deg),
    }
    doc.data["lights"] = rig_lights(camera)
    if not tris.materials:
        doc.data["materials"] = {"neutral": dict(NEUTRAL)}
        doc.data["objects"][0]["material"] = "neutral"
    # Tables in the order a person would write them.
    order = ("image", "camera", "materials", "lights", "objects")
    doc.data = {key: doc.data[key] for key in order if key in doc.data}
    return doc


def _as_mesh_message(message: str, path: Path, file: str) -> str:
    """``path: what is wrong`` for an error in the made-up table: its key path, and the path said twice, taken out."""
    rest = message.removeprefix(f"{path}: ").removeprefix("objects[0].file: ")
    for name in (f"{path}: ", f"{file}: "):
        rest = rest.removeprefix(name)
    return f"{path}: {rest}"


def scene_text(doc: SceneDocument, destination: str | os.PathLike | None = None) -> str:
    """``doc`` as TOML text, with mesh paths that mean the same files from where the text goes.

    Printed to the terminal (no destination) every mesh path is absolute, so
    the text means the same scene wherever it is saved; written to a file, each
    is relative to that file's folder (``os.path.relpath``), so a scene saved
    beside the mesh moves with it. A relative path of ``doc`` is first taken
    from ``doc``'s own folder, as the parser takes it.
    """
    source = Path() if doc.path is None else doc.path.parent
    base = None if destination is None else Path(destination).absolute().parent
    data = dict(doc.data)
    objects = []
    for obj in data.get("objects", []):
        obj = dict(obj) if isinstance(obj, dict) else obj
        if isinstance(obj, dict) and obj.get("shape") == "mesh" and isinstance(obj.get("file"), str):
            file = Path(os.path.abspath(source / obj["file"]))
            obj["file"] = str(file)
            if base is not None:
                try:
                    obj["file"] = Path(os.path.relpath(file, base)).as_posix()
                except ValueError:  # another drive (Windows): keep it absolute
                    pass
        objects.append(obj)
    if objects:
        data["objects"] = objects
    header = "# Written by raycaster render --print-scene: the scene it renders.\n"
    if doc.path is not None and doc.path.suffix.lower() in DIRECT_SUFFIXES:
        header += (
            f"# For the mesh {doc.path.name}: a camera framed from the view asked for, lights key, fill and ambient.\n"
        )
    return header + compact_arrays(SceneDocument(data, destination).to_toml())


# An array of numbers as tomli-w writes it, one item per line.
_NUMBER_ARRAY = re.compile(r"\[\n((?:[ \t]+[-+0-9.eEinfa_]+,\n)+)[ \t]*\]")


def compact_arrays(text: str) -> str:
    """TOML text with each array of numbers on one line (``[1.0, 0.5, 0.0]``), as a person writes them.

    tomli-w puts every array item on a line of its own; the values are unchanged.
    """

    def one_line(m: re.Match) -> str:
        return "[" + ", ".join(item.strip().rstrip(",") for item in m.group(1).splitlines()) + "]"

    return _NUMBER_ARRAY.sub(one_line, text)
