"""See inside a pixel: the lecture's equation, evaluated term by term for one camera ray.

:func:`probe_pixel` shoots the ray through a pixel's centre (:meth:`Camera.pixel_ray`)
and shades it with :func:`raycaster.single_ray.shade_ray`, on a scene prepared at the
same resolution as the render, so it reports exactly what a 1-sample render puts
in that pixel::

    I = sum over lights of  I_a rho_a + f spot I_d rho_d lambert + f spot I_s rho_s phong^alpha
    lambert = max(0, s.n)     phong = max(0, min(1, r.v))  (0 where s.n <= 0)     r = 2 (n.s) n - s

:func:`format_probe` writes it for people, :func:`probe_dict` for JSON.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import SceneError
from .geometry import PreparedScene, prepare
from .lights import Light
from .scene import Scene
from .schedule import render_settings
from .single_ray import RayResult, shade_ray


@dataclass
class PixelProbe:
    """One pixel's ray and its shading.

    Attributes
    ----------
    row, col : int
    width, height : int
        The image size the pixel belongs to.
    origin, direction : (3,) float64
        The camera ray through the pixel centre (unit direction).
    result : RayResult
        What :func:`shade_ray` found, term by term.
    lights : list of Light
        The scene's lights, in the order of ``result.lights``.
    scene_label : str
    object_kind : str
        The kind of shape hit (``sphere``, ``mesh``, ...); empty on a miss.
    """

    row: int
    col: int
    width: int
    height: int
    origin: np.ndarray
    direction: np.ndarray
    result: RayResult
    lights: list[Light]
    scene_label: str = ""
    object_kind: str = ""


def probe_pixel(
    scene: Scene,
    row: int,
    col: int,
    *,
    width: int | None = None,
    height: int | None = None,
    prepared: PreparedScene | None = None,
) -> PixelProbe:
    """Trace and shade the ray through the centre of pixel ``(row, col)``.

    Parameters
    ----------
    scene : Scene
    row, col : int
        Row 0 is the top of the image, column 0 its left edge.
    width, height : int, optional
        Image size; default the scene's ``[image]`` size.
    prepared : PreparedScene, optional
        A scene already prepared at this size (reused across probes).

    Raises
    ------
    SceneError
        If the pixel is outside the image.

    Examples
    --------
    >>> import raycaster  # doctest: +SKIP
    >>> scene = raycaster.load_scene("scenes/lecture.toml")  # doctest: +SKIP
    >>> p = probe_pixel(scene, 120, 320)  # doctest: +SKIP
    >>> p.result.color, p.result.lights[0]["lambert"]  # doctest: +SKIP
    """
    width, height, _, _ = render_settings(scene, prepared, width, height, None, None)
    if not (0 <= row < height and 0 <= col < width):
        raise SceneError(
            f"pixel (row {row}, col {col}) is outside the {width}x{height} image "
            f"(rows 0..{height - 1}, cols 0..{width - 1})"
        )
    prepared = prepare(scene, width, height, options=prepared.options if prepared is not None else None)
    origin, direction = scene.camera.pixel_ray(row, col, width, height)
    result = shade_ray(scene, origin, direction, prepared=prepared)
    label = str(scene.path) if scene.path is not None else "scene"
    kind = scene.objects[result.object].shape.kind if result.hit else ""
    return PixelProbe(row, col, width, height, origin, direction, result, list(scene.lights), label, kind)


def _finite_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _vec(v) -> list[float | None]:
    return [_finite_or_none(float(x)) for x in np.asarray(v, dtype=np.float64).ravel()]


def _phong_alpha(term: dict, alpha: float) -> float:
    return float(term["phong"] ** alpha)


def probe_dict(probe: PixelProbe) -> dict:
    """The probe as plain JSON data (NaN and inf become ``null``)."""
    res = probe.result
    out: dict = {
        "scene": probe.scene_label,
        "pixel": {"row": probe.row, "col": probe.col},
        "image": {"width": probe.width, "height": probe.height},
        "ray": {"origin": _vec(probe.origin), "direction": _vec(probe.direction)},
        "hit": res.hit,
    }
    if res.hit:
        m = res.material
        out.update(
            object=res.object_name,
            object_index=res.object,
            shape=probe.object_kind,
            triangle=res.triangle,
            t=res.t,
            point=_vec(res.point),
            n=_vec(res.normal),
            v=_vec(res.v),
            material={
                "name": m.name,
                "rho_a": _vec(res.rho_a),
                "rho_d": _vec(res.rho_d),
                "rho_s": _vec(res.rho_s),
                "alpha": m.shininess,
            },
            uv=None if res.uv is None else _vec(res.uv),
        )
        if res.texels:
            # The texture's part: rho = the material's coefficient x the texel.
            out["material"]["coefficients"] = {"rho_a": _vec(m.ambient), "rho_d": _vec(m.diffuse),
                                               "rho_s": _vec(m.specular)}  # fmt: skip
            out["texels"] = {
                key: {"texel": _vec(texel), "file": getattr(m, f"{key}_map").image.path}
                for key, texel in res.texels.items()
            }
        lights = []
        for light, term in zip(probe.lights, res.lights, strict=True):
            lights.append(
                {
                    "name": term["name"],
                    "type": term["type"],
                    "I_a": _vec(light.ambient),
                    "I_d": _vec(light.diffuse),
                    "I_s": _vec(light.specular),
                    "s": _vec(term["s"]),
                    "r": _vec(term["r"]),
                    "s_dot_n": term["n_dot_s"],
                    "r_dot_v": term["r_dot_v"],
                    "lambert": term["lambert"],
                    "phong": term["phong"],
                    "phong_alpha": _phong_alpha(term, m.shininess),
                    "attenuation": term["attenuation"],
                    "spot": term["spot"],
                    "ambient": _vec(term["ambient"]),
                    "diffuse": _vec(term["diffuse"]),
                    "specular": _vec(term["specular"]),
                }
            )
        out["lights"] = lights
    out.update(
        ambient=_vec(res.ambient),
        diffuse=_vec(res.diffuse),
        specular=_vec(res.specular),
        color=_vec(res.color),
    )
    return out


def _f(x: float) -> str:
    return f"{x:.6g}"


def _v(v) -> str:
    return "(" + ", ".join(_f(float(x)) for x in np.asarray(v).ravel()) + ")"


def format_probe(probe: PixelProbe) -> str:
    """The probe as text: the hit, ``n`` and ``v``, one block per light, and the sum."""
    res = probe.result
    lines = [
        f"{probe.scene_label}: pixel (row {probe.row}, col {probe.col}) of {probe.width}x{probe.height}",
        f"ray       o = {_v(probe.origin)}  d = {_v(probe.direction)}",
    ]
    if not res.hit:
        lines += ["miss      the ray hits nothing", f"I = background = {_v(res.color)}"]
        return "\n".join(lines)
    m = res.material
    lines += [
        f"hit       {res.object_name} ({probe.object_kind})  triangle {res.triangle}  t = {_f(res.t)}"
        f"  P = {_v(res.point)}",
        f"material  {m.name}  rho_a = {_v(res.rho_a)}  rho_d = {_v(res.rho_d)}  rho_s = {_v(res.rho_s)}"
        f"  alpha = {_f(m.shininess)}",
    ]
    if res.uv is not None:
        lines.append(f"uv        {_v(res.uv)}")
    names = {"ambient": ("rho_a", m.ambient), "diffuse": ("rho_d", m.diffuse), "specular": ("rho_s", m.specular)}
    for key, texel in res.texels.items():
        (rho, value), tex = names[key], getattr(m, f"{key}_map")
        lines.append(f"texture   {rho} = {tex.factor} x texel = {_v(value)} x {_v(texel)}  ({tex.image.path})")
    lines.append(f"n = {_v(res.normal)}  v = {_v(res.v)}")
    for light, term in zip(probe.lights, res.lights, strict=True):
        lines += [
            "",
            f"light {term['name']} ({term['type']})  I_a = {_v(light.ambient)}  I_d = {_v(light.diffuse)}"
            f"  I_s = {_v(light.specular)}",
        ]
        if term["type"] != "ambient":
            lines += [
                f"  s = {_v(term['s'])}  r = 2 (n.s) n - s = {_v(term['r'])}",
                f"  s.n = {_f(term['n_dot_s'])}  lambert = max(0, s.n) = {_f(term['lambert'])}",
                f"  r.v = {_f(term['r_dot_v'])}  phong = max(0, min(1, r.v)) if s.n > 0 = {_f(term['phong'])}"
                f"  phong^alpha = {_f(_phong_alpha(term, m.shininess))}",
                f"  attenuation f = {_f(term['attenuation'])}  spot = {_f(term['spot'])}",
            ]
        lines += [
            f"  ambient   I_a rho_a                    = {_v(term['ambient'])}",
            f"  diffuse   f spot I_d rho_d lambert     = {_v(term['diffuse'])}",
            f"  specular  f spot I_s rho_s phong^alpha = {_v(term['specular'])}",
        ]
    lines += [
        "",
        f"sum       ambient {_v(res.ambient)} + diffuse {_v(res.diffuse)} + specular {_v(res.specular)}",
        f"I = {_v(res.color)}",
    ]
    return "\n".join(lines)
