"""raycaster: the classic local illumination model, ray cast with Embree.

Rays go from the centre of projection through each pixel; each hit is shaded
locally with ``I = I_a rho_a + I_d rho_d max(0, s.n) + I_s rho_s max(0, r.v)^alpha``
per light and RGB channel (Angel & Shreiner), with no shadows and no bounces.

>>> import raycaster  # doctest: +SKIP
>>> scene = raycaster.load_scene("scenes/lecture.toml")  # doctest: +SKIP
>>> frame = raycaster.render(scene)  # doctest: +SKIP
>>> raycaster.write_image(frame, "lecture.exr")  # doctest: +SKIP
"""

# ruff: noqa: E402 (the imports follow the early stop handler on purpose)

import sys as _sys


def _started_as_the_command() -> bool:
    """True in the ``raycaster`` console script and in ``python -m raycaster.cli``."""
    argv = getattr(_sys, "orig_argv", [])
    if "-m" in argv:
        at = argv.index("-m")
        return argv[at + 1 : at + 2] == ["raycaster.cli"]
    script = _sys.argv[0].replace("\\", "/").rsplit("/", 1)[-1] if _sys.argv else ""
    return script in ("raycaster", "raycaster.exe", "raycaster-script.py")


# Started as the ``raycaster`` command, a stop signal must end it quietly even
# while the imports below run (numpy and the rest take about 0.2 s): a Ctrl-C
# then printed Python's traceback. raycaster.cli_startup imports nothing heavy. A
# program that imports raycaster as a library keeps its own signal handlers.
if _started_as_the_command():
    from .cli_startup import install_early_stop

    install_early_stop()

from .camera import Camera
from .errors import RaycasterWarning, SceneError
from .film import Frame, write_image
from .geometry import PreparedScene, prepare
from .lights import Light
from .materials import Material
from .options import RenderOptions
from .parser import load_scene
from .scene import ImageSettings, Scene, SceneObject
from .schedule import render, render_to_file
from .sequence import render_sequence
from .shapes import Box, Cone, Cylinder, Mesh, Plane, Sphere
from .single_ray import RayResult, shade_ray

__version__ = "0.1.0"

__all__ = [
    "Box",
    "Camera",
    "Cone",
    "Cylinder",
    "Frame",
    "ImageSettings",
    "Light",
    "Material",
    "Mesh",
    "Plane",
    "PreparedScene",
    "RayResult",
    "RaycasterWarning",
    "RenderOptions",
    "Scene",
    "SceneError",
    "SceneObject",
    "Sphere",
    "load_scene",
    "prepare",
    "render",
    "render_sequence",
    "render_to_file",
    "shade_ray",
    "write_image",
]
