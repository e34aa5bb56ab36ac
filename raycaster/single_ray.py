"""One ray, term by term: :func:`shade_ray` and its :class:`RayResult`.

What ``raycaster probe`` prints, and the library's way to ask why a pixel is the
colour it is. It runs the renderer's own stages (:func:`raycaster.integrator.trace`
and :func:`~raycaster.integrator.shade_surface`) on the one ray and, where a render
would take the fused loop, takes the passes from that very loop, so that the
answer is the render's to the bit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .errors import SceneError
from .film import Frame
from .geometry import PreparedScene, prepare
from .integrator import _band_views, _context, _shade_rays, hit_coefficients, shade_surface, trace
from .materials import Material
from .options import RenderOptions
from .scene import Scene
from .schedule import options_for


@dataclass
class RayResult:
    """The shading of one ray, term by term (what ``raycaster probe`` prints).

    Attributes
    ----------
    hit : bool
    t : float
        Distance along the unit ray; ``inf`` on a miss.
    point : (3,) float64
        World-space hit point (NaN on a miss).
    normal : (3,) float64
        Unit shading normal ``n``, facing the viewer.
    v : (3,) float64
        Unit vector to the eye.
    object : int
        Index into ``scene.objects`` (-1 on a miss).
    object_name : str
    triangle : int
    material : Material or None
    color, ambient, diffuse, specular : (3,) float64
        The beauty (background on a miss) and its three terms.
    lights : list of dict
        Per light: ``name``, ``type``, ``s``, ``r``, ``n_dot_s``, ``r_dot_v``,
        ``lambert``, ``phong``, ``attenuation``, ``spot``, ``ambient``,
        ``diffuse``, ``specular``.
    uv : (2,) float64 or None
        The hit's texture coordinates; None on a miss or where the mesh has none.
    rho_a, rho_d, rho_s : (3,) float64 or None
        The coefficients the shading used at the hit: the material's, times
        its texels where it has texture maps. None on a miss.
    texels : dict of str to (3,) float64
        ``"ambient"``, ``"diffuse"``, ``"specular"``: the texel each map gave
        (only the maps the material has).
    """

    hit: bool
    t: float
    point: np.ndarray
    normal: np.ndarray
    v: np.ndarray
    object: int
    object_name: str
    triangle: int
    material: Material | None
    color: np.ndarray
    ambient: np.ndarray
    diffuse: np.ndarray
    specular: np.ndarray
    lights: list[dict]
    uv: np.ndarray | None = None
    rho_a: np.ndarray | None = None
    rho_d: np.ndarray | None = None
    rho_s: np.ndarray | None = None
    texels: dict = field(default_factory=dict)


def shade_ray(
    scene: Scene,
    origin: np.ndarray,
    direction: np.ndarray,
    *,
    prepared: PreparedScene | None = None,
    options: RenderOptions | None = None,
) -> RayResult:
    """Trace and shade one world-space ray with the renderer's own code.

    Parameters
    ----------
    scene : Scene
    origin : (3,) float
    direction : (3,) float
        Need not be unit length.
    prepared : PreparedScene, optional
        For its size and options only (the scene is prepared again from its
        cache, so an edit made since is never lost); default: the scene's
        resolution.
    options : RenderOptions, optional

    Examples
    --------
    >>> import raycaster  # doctest: +SKIP
    >>> scene = raycaster.load_scene("scenes/lecture.toml")  # doctest: +SKIP
    >>> hit = raycaster.shade_ray(scene, scene.camera.eye, [0, 0, -1])  # doctest: +SKIP
    >>> hit.hit, hit.color  # doctest: +SKIP
    """
    d = np.asarray(direction, dtype=np.float64).reshape(1, 3)
    length = np.linalg.norm(d)
    if not (length > 0 and np.isfinite(length)):
        raise SceneError(f"direction: must be a finite non-zero vector, got {direction!r}")
    if not np.all(np.isfinite(np.asarray(origin, dtype=np.float64))):
        raise SceneError(f"origin: must be a finite point, got {origin!r}")
    options = options_for(options, prepared)
    if prepared is None:
        prep = prepare(scene, options=options)
    else:
        prep = prepare(scene, prepared.width, prepared.height, options=options)
    d = d / length
    o = np.asarray(origin, dtype=np.float64).reshape(1, 3) - prep.origin
    surf = trace(prep, o, d, want_uv=True)
    background = scene.image.background.astype(np.float64)
    if surf.lanes.size == 0:
        nan3 = np.full(3, np.nan)
        zero3 = np.zeros(3)
        return RayResult(False, math.inf, nan3, nan3, -d[0], -1, "", -1, None, background, zero3, zero3, zero3, [])
    ctx = _context(prep)
    ambient, diffuse, specular, terms = shade_surface(prep, surf, d, keep_terms=True, ctx=ctx)
    if ctx.fused:
        # render() shades this scene in a fused loop: take the passes from one
        # (on this one ray; every fused loop gives the same bits, tested), so
        # shade_ray answers with the render's own code; the per-light terms
        # above explain them, term by term.
        out = _band_views(Frame.allocate(1, 1), 0, 1)
        _shade_rays(prep, ctx, o.astype(np.float32), d.astype(np.float32), 1, out)
        if out.alpha[0] > 0:
            ambient, diffuse, specular = (out.ambient.astype(np.float64), out.diffuse.astype(np.float64),
                                          out.specular.astype(np.float64))  # fmt: skip
    k = int(surf.obj[0])
    q = int(surf.material[0])
    material = prep.materials[q]
    rho = (prep.rho_a[q], prep.rho_d[q], prep.rho_s[q])
    texels = {}
    if prep.textured:
        rho_a, rho_d, rho_s, found = hit_coefficients(prep, surf)
        rho = (rho_a[0], rho_d[0], rho_s[0])
        for key, attr in (("ambient", "ambient_map"), ("diffuse", "diffuse_map"), ("specular", "specular_map")):
            if getattr(material, attr, None) is not None:
                texels[key] = found[key][0]
    per_light = []
    for light, term in zip(scene.lights, terms, strict=True):
        per_light.append(
            {
                "name": light.name,
                "type": light.type,
                "s": term.s[0].copy(),
                "r": term.r[0].copy(),
                "n_dot_s": float(term.n_dot_s[0]),
                "r_dot_v": float(term.r_dot_v[0]),
                "lambert": float(term.lambert[0]),
                "phong": float(term.phong[0]),
                "attenuation": float(term.attenuation[0]),
                "spot": float(term.spot[0]),
                "ambient": term.ambient[0].copy(),
                "diffuse": term.diffuse[0].copy(),
                "specular": term.specular[0].copy(),
            }
        )
    return RayResult(
        hit=True,
        t=float(surf.t[0]),
        point=surf.point[0] + prep.origin,
        normal=surf.normal[0],
        v=-d[0],
        object=k,
        object_name=scene.objects[k].name,
        triangle=int(surf.triangle[0]),
        material=material,
        color=ambient[0] + diffuse[0] + specular[0],
        ambient=ambient[0],
        diffuse=diffuse[0],
        specular=specular[0],
        lights=per_light,
        uv=None if surf.uv is None else surf.uv[0].copy(),
        rho_a=np.array(rho[0], np.float64),
        rho_d=np.array(rho[1], np.float64),
        rho_s=np.array(rho[2], np.float64),
        texels=texels,
    )
