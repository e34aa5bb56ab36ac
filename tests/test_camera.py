"""Camera rays for known pixels, from the formulas in docs/scene-format.md."""

from __future__ import annotations

import numpy as np
import pytest

from raycaster import Camera, SceneError


def test_perspective_fov_pixel_centres():
    # fov 90: near = 1, top = tan(45) = 1, right = top * W / H = 2 for a 4 x 2 image.
    cam = Camera(eye=(0, 0, 5), look_at=(0, 0, 0), up=(0, 1, 0), fov_deg=90)
    assert cam.window_for(4, 2) == pytest.approx((-2, 2, -1, 1))
    # Pixel (row 0, col 0): x = -2 + 4 * 0.5 / 4 = -1.5, y = 1 - 2 * 0.5 / 2 = 0.5.
    o, d = cam.pixel_ray(0, 0, 4, 2)
    np.testing.assert_allclose(o, [0, 0, 5])
    np.testing.assert_allclose(d, np.array([-1.5, 0.5, -1]) / np.linalg.norm([-1.5, 0.5, -1]))
    # Pixel (1, 3): x = -2 + 4 * 3.5 / 4 = 1.5, y = 1 - 2 * 1.5 / 2 = -0.5.
    _, d = cam.pixel_ray(1, 3, 4, 2)
    np.testing.assert_allclose(d, np.array([1.5, -0.5, -1]) / np.linalg.norm([1.5, -0.5, -1]))


def test_perspective_basis_follows_angel():
    # Looking down -x from (5, 0, 0): w = +x, u = up x w = y x x = -z, v = w x u = x x -z = +y.
    cam = Camera(eye=(5, 0, 0), look_at=(0, 0, 0), up=(0, 1, 0), fov_deg=60)
    u, v, w = cam.basis()
    np.testing.assert_allclose(w, [1, 0, 0])
    np.testing.assert_allclose(u, [0, 0, -1])
    np.testing.assert_allclose(v, [0, 1, 0])


def test_window_camera_near_plane():
    # Frustum window (-1, 3, -2, 2) at near = 2, 4 x 4 image. Pixel (0, 0): x = -1 + 4 * 0.5 / 4 = -0.5,
    # y = 2 - 4 * 0.5 / 4 = 1.5: direction normalize(-0.5, 1.5, -2).
    cam = Camera(eye=(0, 0, 0), look_at=(0, 0, -1), fov_deg=None, window=(-1, 3, -2, 2), near=2.0)
    _, d = cam.pixel_ray(0, 0, 4, 4)
    np.testing.assert_allclose(d, np.array([-0.5, 1.5, -2]) / np.linalg.norm([-0.5, 1.5, -2]))


def test_orthographic_rays_are_parallel():
    cam = Camera(type="orthographic", eye=(0, 0, 10), look_at=(0, 0, 0), fov_deg=None, window=(-4, 4, -3, 3))
    o, d = cam.pixel_ray(0, 0, 8, 6)
    # x = -4 + 8 * 0.5 / 8 = -3.5, y = 3 - 6 * 0.5 / 6 = 2.5.
    np.testing.assert_allclose(o, [-3.5, 2.5, 10])
    np.testing.assert_allclose(d, [0, 0, -1])
    o2, d2 = cam.pixel_ray(5, 7, 8, 6)
    np.testing.assert_allclose(o2, [3.5, -2.5, 10])
    np.testing.assert_allclose(d2, d)


@pytest.mark.parametrize(
    ("kwargs", "key"),
    [
        ({"eye": (1, 2, 3), "look_at": (1, 2, 3)}, "camera.look_at"),
        ({"eye": (0, 5, 0), "look_at": (0, 0, 0), "up": (0, 1, 0)}, "camera.up"),
    ],
)
def test_degenerate_camera(kwargs, key):
    with pytest.raises(SceneError, match=key):
        Camera(**kwargs).basis()


def test_zero_area_window():
    with pytest.raises(SceneError, match="zero area"):
        Camera(fov_deg=None, window=(1, 1, -1, 1)).window_for(4, 4)


def test_world_to_camera_puts_the_view_down_minus_z():
    cam = Camera(eye=(1, 2, 3), look_at=(1, 2, 0), up=(0, 1, 0), fov_deg=45)
    m = cam.world_to_camera()
    np.testing.assert_allclose(m @ [1, 2, 3, 1], [0, 0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(m @ [1, 2, 0, 1], [0, 0, -3, 1], atol=1e-12)
