"""Warnings that explain a black, empty, flat or blown-out image.

Worked out from what a render already has: a few reductions over each band as
it finishes (:class:`ImageStats`), the lights' intensities, the objects'
bounds, and 26 rays from the eye for "inside an object". Each is one line,
raised as :class:`raycaster.errors.RaycasterWarning` through :mod:`warnings`
(so a notebook shows it; the CLI prints ``warning: <message>``), and none is
raised on a normal render (``tests/test_diagnostics.py`` renders every scene in
``scenes/`` to check). ``docs/reliability.md`` lists them.

- the scene has no objects, or none is in view (nothing hit), saying whether
  every object is behind the camera;
- every light contributes nothing: no lights, every intensity zero (a light's
  intensities default to zero), or nothing lit in view (every light points away,
  or every visible material is black);
- the camera is inside an object, whose back faces the image then shows;
- the image is one colour throughout for another reason;
- most covered pixels clip to white in the PNG at the default exposure, with the
  exposure that would fit them (an exposure chosen by hand is not second-guessed).
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from .errors import RaycasterWarning

#: Saturation: warn when more than this fraction of the covered pixels clip.
CLIP_FRACTION = 0.5
#: ... and suggest the exposure at which this fraction of them fit in [0, 1].
FIT_QUANTILE = 0.99
#: One colour: every channel's range over the image at most this (linear).
ONE_COLOUR = 1e-6
# The histogram of log2(brightest channel) over the covered pixels over 1, for that quantile.
_EV_HI, _EV_BINS = 64.0, 1280  # 0 to 64 EV, 0.05 EV a bin

__all__ = ["ImageStats", "render_warnings", "warn"]


class ImageStats:
    """Running statistics of a render's pixels, added band by band.

    Parameters
    ----------
    clipped : bool
        Whether the image is shown clipped at the default exposure (a PNG
        written at exposure 0, a frame in a notebook), so that a saturation
        warning applies. An EXR is stored unclipped; an exposure chosen by hand
        was chosen looking at the picture.
    """

    def __init__(self, clipped: bool = True) -> None:
        self.clipped = clipped
        self.pixels = 0
        self.covered = 0
        self.color_min = np.full(3, np.inf)
        self.color_max = np.full(3, -np.inf)
        self.varied = False  # the colour's range exceeds ONE_COLOUR: min and max need no more updates
        self.lit_max = 0.0  # the largest value of any of the three passes (0 until one is lit)
        self.over = 0  # covered pixels whose brightest channel is over 1
        self.histogram = np.zeros(_EV_BINS, np.int64)  # log2 of those, from 0 EV up

    def add(self, band) -> None:
        """Take in the pixels of a :class:`~raycaster.film.Frame` (a band of whole rows, or a whole frame).

        Each statistic stops being gathered once it can no longer lead to a
        warning (the colour has varied, some pass is lit), and the brightness
        histogram holds only pixels over 1 (the quantile the warning needs lies
        there whenever it is given): a normal render pays for a few reductions
        per band, not for every statistic.
        """
        color = band.color.reshape(-1, 3)
        if color.shape[0] == 0:
            return
        self.pixels += color.shape[0]
        top = float(color.max())
        if not self.varied:
            # Channel by channel: numpy's reduction over the 3-wide axis is ten times slower.
            self.color_min = np.minimum(self.color_min, [color[:, k].min() for k in range(3)])
            self.color_max = np.maximum(self.color_max, [color[:, k].max() for k in range(3)])
            self.varied = bool(np.any(self.color_max - self.color_min > ONE_COLOUR))
        if self.lit_max <= 0.0:
            self.lit_max = max(float(band.ambient.max()), float(band.diffuse.max()), float(band.specular.max()))
        hit = band.alpha.reshape(-1) > 0
        n = int(np.count_nonzero(hit))
        self.covered += n
        if n == 0 or not self.clipped or not top > 1.0:
            return
        # The brightest channel of each covered pixel over 1 (written out: max over a
        # 3-wide axis is slow in numpy).
        brightest = np.maximum(np.maximum(color[:, 0], color[:, 1]), color[:, 2])
        over = brightest[hit & (brightest > 1.0)].astype(np.float64)
        self.over += over.size
        counts, _ = np.histogram(np.minimum(np.log2(over), _EV_HI - 1e-9), bins=_EV_BINS, range=(0.0, _EV_HI))
        self.histogram += counts

    def fitting_exposure(self) -> float:
        """The exposure (EV, rounded down to 0.1) at which :data:`FIT_QUANTILE` of the covered pixels fit.

        Only meaningful when more than ``1 - FIT_QUANTILE`` of them are over 1,
        which the saturation warning ensures: the quantile then lies among
        those the histogram holds.
        """
        within = self.covered - self.over  # at or below 1: they fit at any exposure <= 0
        need = math.ceil(FIT_QUANTILE * self.covered) - within
        if need <= 0:
            return 0.0
        k = int(np.searchsorted(np.cumsum(self.histogram), need))
        top_ev = (k + 1) * _EV_HI / _EV_BINS  # the bin's upper edge
        return math.floor(-top_ev * 10.0) / 10.0


def render_warnings(prep, stats: ImageStats) -> list[str]:
    """What an image with these statistics needs explained, one line each (empty for a normal render).

    Parameters
    ----------
    prep : PreparedScene
        The scene as rendered (:func:`raycaster.geometry.prepare`).
    stats : ImageStats
        Of every pixel of the render.
    """
    scene = prep.scene
    if not scene.objects:
        return ["the scene has no objects: the image is the background alone"]
    if stats.covered == 0:
        return [_nothing_in_view(prep)]
    messages = []
    emitting = [light for light in scene.lights if _intensity(light) > 0]
    if not scene.lights:
        messages.append("the scene has no lights, so every surface is black (add a [[lights]] table)")
    elif not emitting:
        messages.append(
            f"every light has zero intensity ({_count(len(scene.lights), 'light')}, each with ambient, diffuse "
            "and specular 0, their default): the image is black; give a light diffuse = [1, 1, 1], say"
        )
    elif stats.lit_max <= 0.0:
        if not (np.any(prep.rho_a) or np.any(prep.rho_d) or np.any(prep.rho_s)):
            messages.append("every surface is black: the materials' ambient, diffuse and specular are all 0")
        else:
            messages.append(
                "no light reaches any surface in view: every light points away from what the camera sees, "
                "lies behind it, or is a spot whose cone misses it (and none has an ambient term)"
            )
    inside = _camera_inside(prep)
    if inside is not None:
        messages.append(
            f"the camera (eye {_vec(scene.camera.eye)}) is inside {inside}: the image shows its inside, "
            "back faces lit as if they faced the camera"
        )
    if not messages and stats.pixels > 1 and not stats.varied:
        messages.append(
            f"the image is one colour throughout (linear {_vec(stats.color_max)}): the view is filled by one "
            "evenly lit surface, or the object's outline misses every pixel centre"
        )
    if stats.clipped and stats.covered and stats.over > CLIP_FRACTION * stats.covered:
        share = 100.0 * stats.over / stats.covered
        messages.append(
            f"{share:.0f}% of covered pixels are over 1 (white in the PNG); "
            f"--exposure {stats.fitting_exposure():g} would fit them"
        )
    return messages


def warn(messages: list[str], *, stacklevel: int = 2) -> None:
    """Raise each message as a :class:`RaycasterWarning`; ``stacklevel`` counts from the caller of this."""
    for message in messages:
        warnings.warn(message, RaycasterWarning, stacklevel=stacklevel + 1)


def _intensity(light) -> float:
    total = float(np.sum(light.ambient))
    if light.type != "ambient":
        total += float(np.sum(light.diffuse)) + float(np.sum(light.specular))
    return total


def _count(n: int, word: str) -> str:
    return f"{n} {word}{'' if n == 1 else 's'}"


def _vec(v) -> str:
    return "[" + ", ".join(f"{float(x):.4g}" for x in v) + "]"


def _world_spheres(scene) -> list[tuple[np.ndarray, float]]:
    from .transform import max_scale, transform_points

    spheres = []
    for obj in scene.objects:
        center, radius = obj.shape.bounding_sphere()
        world = transform_points(obj.transform, np.asarray(center, np.float64)[None])[0]
        spheres.append((world, float(radius) * max_scale(obj.transform)))
    return spheres


def _nothing_in_view(prep) -> str:
    scene = prep.scene
    camera = scene.camera
    _, _, w = camera.basis()
    spheres = _world_spheres(scene)
    where = f"the camera at {_vec(camera.eye)} looking at {_vec(camera.look_at)}"
    every = "the one object is" if len(spheres) == 1 else f"all {len(spheres)} objects are"
    # A sphere wholly behind the eye's plane (depth along the view below -radius) cannot be seen.
    behind = [float((center - camera.eye) @ -w) + radius <= 0.0 for center, radius in spheres]
    if camera.type == "perspective" and all(behind):
        return f"nothing is in view: {every} behind {where}; turn it round (camera.look_at)"
    if _any_box_in_view(prep):
        return (
            f"nothing is hit, though {where} has an object in view: no pixel's ray meets it "
            "(seen edge on, or thinner than a pixel); try another view or a larger image"
        )
    lo = np.min([c - r for c, r in spheres], axis=0)
    hi = np.max([c + r for c, r in spheres], axis=0)
    them = "the object lies" if len(spheres) == 1 else f"the {len(spheres)} objects lie"
    return f"nothing is in view: {where} sees no object; {them} within {_vec(lo)} .. {_vec(hi)}"


def _any_box_in_view(prep) -> bool:
    """Whether the world box of some object's triangles projects onto the image (wholly in front of the eye)."""
    camera = prep.scene.camera
    for k in range(len(prep.scene.objects)):
        faces = prep.faces[prep.offsets[k] : prep.offsets[k + 1]]
        if faces.size == 0:
            continue
        v = prep.vertices[faces.ravel()]
        lo, hi = v.min(axis=0), v.max(axis=0)
        corners = np.array([(x, y, z) for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        world = corners @ prep.placement[k][:, :3].T + prep.placement[k][:, 3] + prep.origin
        rect = camera.pixel_bounds(world.min(axis=0), world.max(axis=0), prep.width, prep.height, margin=0)
        if rect is not None and rect[0] < rect[1] and rect[2] < rect[3]:
            return True
    return False


def _directions() -> np.ndarray:
    """26 unit directions: the faces, edges and corners of a cube, seen from its centre."""
    d = np.array([(x, y, z) for x in (-1, 0, 1) for y in (-1, 0, 1) for z in (-1, 0, 1) if (x, y, z) != (0, 0, 0)])
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def _camera_inside(prep) -> str | None:
    """The object the eye is inside, named as in messages, or None.

    Inside means every one of :func:`_directions`' rays from the eye meets a
    surface, and each meets it from behind (along the triangle's winding
    normal): the eye is enclosed by back faces, as within a closed mesh or
    primitive. A room whose walls face inwards, seen from within, meets front
    faces, and an open scene lets rays out; neither is inside.
    """
    from .integrator import trace

    if prep.triangle_count == 0:
        return None
    d = _directions()
    eye = np.asarray(prep.scene.camera.eye, np.float64) - prep.origin
    surf = trace(prep, np.repeat(eye[None], d.shape[0], axis=0), d)
    if surf.lanes.size < d.shape[0]:
        return None
    obj = np.asarray(surf.obj, np.int64)
    g = prep.offsets[obj] + np.asarray(surf.triangle, np.int64)
    corners = prep.vertices[prep.faces[g]]  # (n, 3, 3), object space
    linear = prep.placement[obj][:, :, :3]  # (n, 3, 3)
    e1 = np.einsum("nij,nj->ni", linear, corners[:, 1] - corners[:, 0])
    e2 = np.einsum("nij,nj->ni", linear, corners[:, 2] - corners[:, 0])
    winding = np.cross(e1, e2)
    if not np.all(np.einsum("ij,ij->i", winding, d[surf.lanes]) > 0.0):
        return None
    k = int(np.bincount(obj).argmax())
    return prep.scene.objects[k].name
