"""The lecture's local illumination model, evaluated for a batch of surface points.

For each hit, with unit normal ``n``, unit vector to the eye ``v`` and, per
light, unit vector to the light ``s``::

    I = I_a rho_a + f spot I_d rho_d max(0, s.n) + f spot I_s rho_s phong^alpha
    r = 2 (n.s) n - s,   phong = max(0, min(1, r.v)) where s.n > 0, else 0

summed over the lights, per RGB channel, in linear light (Angel & Shreiner,
"Local Illumination Model"). ``f`` is the distance attenuation and ``spot`` the
spotlight factor (:mod:`raycaster.lights`). The three sums are kept apart as the
ambient, diffuse and specular passes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .lights import Light, attenuation, light_vectors, spot_factor


@dataclass
class LightTerms:
    """One light's part in the shading of a batch of points (all arrays over the batch).

    Attributes
    ----------
    s : (n, 3) float
        Unit vector from the point to the light.
    r : (n, 3) float
        The mirror direction ``2 (n.s) n - s``.
    lambert : (n,) float
        ``max(0, s.n)``.
    phong : (n,) float
        ``max(0, min(1, r.v))`` where ``s.n > 0``, else 0.
    n_dot_s, r_dot_v : (n,) float
        The raw dot products, before clamping (for the probe).
    attenuation, spot : (n,) float
        ``f`` and the spot factor.
    ambient, diffuse, specular : (n, 3) float
        This light's three terms.
    """

    s: np.ndarray
    r: np.ndarray
    n_dot_s: np.ndarray
    r_dot_v: np.ndarray
    lambert: np.ndarray
    phong: np.ndarray
    attenuation: np.ndarray
    spot: np.ndarray
    ambient: np.ndarray
    diffuse: np.ndarray
    specular: np.ndarray


def reflect(s: np.ndarray, n: np.ndarray, n_dot_s: np.ndarray) -> np.ndarray:
    """The lecture's ``r = 2 n (n.s) - s`` for (n, 3) ``s``, ``n`` and (n,) ``n.s``."""
    return 2.0 * n_dot_s[:, None] * n - s


def phong_model(
    points: np.ndarray,
    n: np.ndarray,
    v: np.ndarray,
    rho_a: np.ndarray,
    rho_d: np.ndarray,
    rho_s: np.ndarray,
    alpha: np.ndarray,
    lights: list[Light],
    *,
    keep_terms: bool = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[LightTerms]]:
    """Ambient, diffuse and specular light reflected towards the eye.

    Parameters
    ----------
    points : (n, 3) float
        Surface points, in the frame of the lights' positions.
    n : (n, 3) float
        Unit shading normals, already turned to face the viewer.
    v : (n, 3) float
        Unit vectors from the points to the eye (``-d`` for a ray ``d``).
    rho_a, rho_d, rho_s : (n, 3) float
        Reflection coefficients per point.
    alpha : (n,) float
        Shininess per point, > 0.
    lights : list of Light
    keep_terms : bool
        Also return each light's :class:`LightTerms` (the probe and ``shade_ray``).

    Returns
    -------
    ambient, diffuse, specular : (n, 3) float
    terms : list of LightTerms
        Empty unless ``keep_terms``.
    """
    count = points.shape[0]
    dtype = points.dtype
    ambient = np.zeros((count, 3), dtype=dtype)
    diffuse = np.zeros((count, 3), dtype=dtype)
    specular = np.zeros((count, 3), dtype=dtype)
    terms: list[LightTerms] = []
    # The lecture's ambient term ignores where lights and surfaces are: it is
    # neither attenuated nor cut by a spot cone.
    total_ambient = sum((light.ambient for light in lights), np.zeros(3))
    ambient += rho_a * total_ambient.astype(dtype)
    for light in lights:
        if light.type == "ambient":
            if keep_terms:
                zero = np.zeros(count, dtype=dtype)
                zero3 = np.zeros((count, 3), dtype=dtype)
                terms.append(
                    LightTerms(
                        zero3,
                        zero3,
                        zero,
                        zero,
                        zero,
                        zero,
                        np.ones(count),
                        np.ones(count),
                        rho_a * light.ambient,
                        zero3,
                        zero3,
                    )
                )
            continue
        s, distance = light_vectors(light, points)
        f = attenuation(light, distance)
        spot = spot_factor(light, s)
        n_dot_s = np.einsum("ij,ij->i", s, n)
        lambert = np.maximum(n_dot_s, 0.0)
        r = reflect(s, n, n_dot_s)
        r_dot_v = np.einsum("ij,ij->i", r, v)
        # Clamp r.v to [0, 1]: rounding can push it just above 1, and with a large
        # alpha the power must not blow up. A light behind the surface (s.n <= 0)
        # gives no highlight even where r.v > 0.
        phong = np.where(n_dot_s > 0.0, np.clip(r_dot_v, 0.0, 1.0), 0.0)
        scale = f * spot
        d_term = (scale * lambert)[:, None] * (light.diffuse.astype(dtype) * rho_d)
        s_term = (scale * phong**alpha)[:, None] * (light.specular.astype(dtype) * rho_s)
        diffuse += d_term
        specular += s_term
        if keep_terms:
            terms.append(
                LightTerms(s, r, n_dot_s, r_dot_v, lambert, phong, f, spot, rho_a * light.ambient, d_term, s_term)
            )
    return ambient, diffuse, specular, terms
