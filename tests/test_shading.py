"""Each term of the lecture's model for one ray, against values worked out by hand."""

from __future__ import annotations

import numpy as np
import pytest

import raycaster
from raycaster import Camera, ImageSettings, Light, Material, Plane, Scene, SceneObject
from raycaster.shading import phong_model


def one_plane_scene(light: Light, material: Material) -> Scene:
    """The plane z = 0 facing +z, seen straight down from (0, 0, 5)."""
    return Scene(
        image=ImageSettings(width=8, height=8),
        camera=Camera(eye=(0, 0, 5), look_at=(0, 0, 0), up=(0, 1, 0), fov_deg=30),
        materials={"m": material},
        lights=[light],
        objects=[SceneObject(Plane(point=(0, 0, 0), normal=(0, 0, 1), size=10), material="m")],
    )


MATERIAL = Material(ambient=(0.1, 0.2, 0.3), diffuse=(0.5, 0.5, 0.5), specular=(1.0, 0.5, 0.25), shininess=2, name="m")


def test_every_term_by_hand():
    # Hit at the origin: n = v = (0, 0, 1). Light at (3, 0, 4), distance 5:
    # s = (0.6, 0, 0.8), s.n = 0.8, r = 2 (0.8) n - s = (-0.6, 0, 0.8), r.v = 0.8.
    light = Light("point", position=(3, 0, 4), ambient=(0.2, 0.2, 0.2), diffuse=(1, 1, 1), specular=(1, 1, 1))
    hit = raycaster.shade_ray(one_plane_scene(light, MATERIAL), (0, 0, 5), (0, 0, -1))
    assert hit.hit
    assert hit.t == pytest.approx(5.0, abs=1e-6)
    np.testing.assert_allclose(hit.point, [0, 0, 0], atol=1e-6)
    np.testing.assert_allclose(hit.normal, [0, 0, 1], atol=1e-7)
    np.testing.assert_allclose(hit.v, [0, 0, 1], atol=1e-12)
    term = hit.lights[0]
    np.testing.assert_allclose(term["s"], [0.6, 0, 0.8], atol=1e-6)
    np.testing.assert_allclose(term["r"], [-0.6, 0, 0.8], atol=1e-6)
    assert term["lambert"] == pytest.approx(0.8, abs=1e-6)
    assert term["phong"] == pytest.approx(0.8, abs=1e-6)
    np.testing.assert_allclose(hit.ambient, [0.02, 0.04, 0.06], atol=1e-9)  # I_a rho_a
    np.testing.assert_allclose(hit.diffuse, [0.4, 0.4, 0.4], atol=1e-6)  # 1 * 0.5 * 0.8
    np.testing.assert_allclose(hit.specular, [0.64, 0.32, 0.16], atol=1e-6)  # rho_s * 0.8^2
    np.testing.assert_allclose(hit.color, [1.06, 0.76, 0.62], atol=1e-6)


def test_attenuation_scales_diffuse_and_specular_not_ambient():
    # kq = 0.04 at d = 5: f = 1 / (1 + 0.04 * 25) = 0.5.
    light = Light(
        "point",
        position=(3, 0, 4),
        ambient=(0.2, 0.2, 0.2),
        diffuse=(1, 1, 1),
        specular=(1, 1, 1),
        attenuation=(1, 0, 0.04),
    )
    hit = raycaster.shade_ray(one_plane_scene(light, MATERIAL), (0, 0, 5), (0, 0, -1))
    assert hit.lights[0]["attenuation"] == pytest.approx(0.5, abs=1e-9)
    np.testing.assert_allclose(hit.ambient, [0.02, 0.04, 0.06], atol=1e-9)
    np.testing.assert_allclose(hit.diffuse, [0.2, 0.2, 0.2], atol=1e-6)
    np.testing.assert_allclose(hit.specular, [0.32, 0.16, 0.08], atol=1e-6)


def test_attenuation_is_clamped_to_one():
    # kc = 0.1 alone would give f = 10: the clamp keeps it at 1.
    light = Light("point", position=(3, 0, 4), diffuse=(1, 1, 1), attenuation=(0.1, 0, 0))
    hit = raycaster.shade_ray(one_plane_scene(light, MATERIAL), (0, 0, 5), (0, 0, -1))
    assert hit.lights[0]["attenuation"] == 1.0
    np.testing.assert_allclose(hit.diffuse, [0.4, 0.4, 0.4], atol=1e-6)


def test_directional_light_uses_minus_direction():
    # Light travelling along (-0.6, 0, -0.8) means s = (0.6, 0, 0.8) everywhere.
    light = Light("directional", direction=(-0.6, 0, -0.8), diffuse=(1, 1, 1), specular=(1, 1, 1))
    hit = raycaster.shade_ray(one_plane_scene(light, MATERIAL), (1, 1, 5), (0, 0, -1))
    np.testing.assert_allclose(hit.lights[0]["s"], [0.6, 0, 0.8], atol=1e-12)
    np.testing.assert_allclose(hit.diffuse, [0.4, 0.4, 0.4], atol=1e-6)
    np.testing.assert_allclose(hit.specular, [0.64, 0.32, 0.16], atol=1e-6)


def test_ambient_light_adds_only_ambient():
    light = Light("ambient", ambient=(0.5, 0.5, 0.5))
    hit = raycaster.shade_ray(one_plane_scene(light, MATERIAL), (0, 0, 5), (0, 0, -1))
    np.testing.assert_allclose(hit.ambient, [0.05, 0.1, 0.15], atol=1e-12)
    np.testing.assert_allclose(hit.diffuse, 0, atol=0)
    np.testing.assert_allclose(hit.specular, 0, atol=0)


def test_light_behind_surface_gives_no_highlight():
    # The eye at (-2, 0, 1) sees the origin of the plane: n = (0, 0, 1), v = (-2, 0, 1) / sqrt 5.
    # The light at (10, 0, -1) is just below the plane: s = (10, 0, -1) / sqrt 101, s.n < 0.
    # The formula alone would still give a highlight: r = 2 n (n.s) - s = (-10, 0, -1) / sqrt 101,
    # r.v = 19 / sqrt 505 = 0.85 > 0. A light behind the surface must light nothing,
    # so phong is gated on s.n > 0 (docs/shading.md).
    light = Light("point", position=(10, 0, -1), ambient=(0.1, 0.1, 0.1), diffuse=(1, 1, 1), specular=(1, 1, 1))
    hit = raycaster.shade_ray(one_plane_scene(light, MATERIAL), (-2, 0, 1), np.array([2, 0, -1]) / np.sqrt(5))
    assert hit.hit and np.allclose(hit.point, 0, atol=1e-6)  # Embree hits in float32
    term = hit.lights[0]
    assert term["n_dot_s"] == pytest.approx(-1 / np.sqrt(101))
    assert term["r_dot_v"] == pytest.approx(19 / np.sqrt(505))  # what an ungated formula would raise
    assert term["lambert"] == 0.0
    assert term["phong"] == 0.0
    np.testing.assert_allclose(hit.color, hit.ambient, atol=0)


def test_phong_model_clamps_r_dot_v_above_one():
    # float32 rounding can make r.v exceed 1 slightly; with alpha = 1e6 an
    # unclamped 1.0000001^1e6 would be e^0.1 ~ 1.105, not 1.
    n = np.array([[0, 0, 1]], np.float32)
    s = n.copy()
    v = n * np.float32(1.0000001)
    _amb, _dif, spe, _ = phong_model(
        np.zeros((1, 3), np.float32) - s * 2,
        n,
        v,
        np.zeros((1, 3), np.float32),
        np.zeros((1, 3), np.float32),
        np.ones((1, 3), np.float32),
        np.array([1e6], np.float32),
        [Light("directional", direction=(0, 0, -1), specular=(1, 1, 1))],
    )
    assert np.isfinite(spe).all()
    assert spe.max() <= 1.0


def test_two_lights_sum_per_channel():
    red = Light("directional", direction=(0, 0, -1), diffuse=(1, 0, 0))
    blue = Light("directional", direction=(0, 0, -1), diffuse=(0, 0, 1))
    scene = one_plane_scene(red, MATERIAL)
    scene.lights.append(blue)
    hit = raycaster.shade_ray(scene, (0, 0, 5), (0, 0, -1))
    np.testing.assert_allclose(hit.diffuse, [0.5, 0.0, 0.5], atol=1e-6)


@pytest.mark.parametrize("alpha", [0.0, -1.0, float("nan"), float("inf")])
def test_a_material_needs_a_positive_finite_shininess(alpha):
    # max(0, r.v) ** 0 is 0 ** 0 wherever there is no highlight, ill-defined.
    with pytest.raises(ValueError, match="shininess must be a finite number > 0"):
        Material(shininess=alpha)
