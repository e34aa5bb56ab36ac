"""``raycaster probe``: one pixel's ray, the lecture's equation term by term, and the rendered pixel."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from _gltf_build import GltfBuilder, quad
from conftest import SCENES, assert_finite, assert_valid_frame

import raycaster
from raycaster.errors import SceneError
from raycaster.probe import format_probe, probe_dict, probe_pixel

LECTURE = SCENES / "lecture.toml"
W, H = 96, 36  # small, and the same for the render and the probe


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "raycaster.cli", *args], capture_output=True, text=True, timeout=120)


@pytest.fixture(scope="module")
def lecture():
    scene = raycaster.load_scene(LECTURE)
    frame = raycaster.render(scene, W, H, 1, threads=1)
    assert_valid_frame(frame)
    return scene, raycaster.prepare(scene, W, H), frame


# The three spheres' centres and silhouettes, a highlight, and the black corner (a miss).
PIXELS = [(18, 48), (18, 16), (18, 80), (12, 44), (9, 9), (0, 0), (35, 95), (18, 31), (25, 60)]


@pytest.mark.parametrize("pixel", PIXELS)
def test_probe_equals_the_rendered_pixel(lecture, pixel):
    scene, prep, frame = lecture
    probe = probe_pixel(scene, *pixel, width=W, height=H, prepared=prep)
    rendered = frame.color[pixel]
    # The renderer traces float32 rays and the probe float64 ones (both through
    # the pixel centre), so they agree to float32 precision of the ray, not bitwise.
    assert_finite(probe.result.color)
    np.testing.assert_allclose(probe.result.color, rendered, rtol=1e-5, atol=1e-6)
    assert probe.result.hit == bool(frame.alpha[pixel] > 0)
    if probe.result.hit:
        for name in ("ambient", "diffuse", "specular"):
            np.testing.assert_allclose(getattr(probe.result, name), getattr(frame, name)[pixel], rtol=1e-5, atol=1e-6)


def test_probe_misses_give_the_background(lecture):
    scene, prep, _ = lecture
    probe = probe_pixel(scene, 0, 0, width=W, height=H, prepared=prep)
    assert not probe.result.hit and probe.result.color.tolist() == scene.image.background.tolist()
    assert "miss" in format_probe(probe)
    data = probe_dict(probe)
    assert data["hit"] is False and "lights" not in data


def test_probe_terms_are_the_lecture_equation(lecture):
    # Recompute every printed term from the printed vectors, by the lecture's formulas.
    scene, prep, frame = lecture
    # The brightest highlight on the middle sphere (alpha = 5).
    middle = frame.specular[:, W // 3 : 2 * W // 3, 0]
    row, col = np.unravel_index(np.argmax(middle), middle.shape)
    probe = probe_pixel(scene, int(row), int(col) + W // 3, width=W, height=H, prepared=prep)
    res = probe.result
    assert res.hit and res.material.name == "shiny_5"
    n, v = res.normal, res.v
    assert np.linalg.norm(n) == pytest.approx(1) and np.linalg.norm(v) == pytest.approx(1)
    np.testing.assert_allclose(v, -probe.direction)
    total = np.zeros(3)
    m = res.material
    for light, term in zip(scene.lights, res.lights, strict=True):
        s = term["s"]
        np.testing.assert_allclose(s, (light.position - res.point) / np.linalg.norm(light.position - res.point))
        assert term["n_dot_s"] == pytest.approx(s @ n)
        np.testing.assert_allclose(term["r"], 2 * (n @ s) * n - s)
        assert term["r_dot_v"] == pytest.approx(term["r"] @ v)
        lambert = max(0.0, s @ n)
        phong = max(0.0, min(1.0, term["r"] @ v)) if s @ n > 0 else 0.0
        f_spot = term["attenuation"] * term["spot"]
        np.testing.assert_allclose(term["ambient"], light.ambient * m.ambient)
        np.testing.assert_allclose(term["diffuse"], f_spot * light.diffuse * m.diffuse * lambert)
        np.testing.assert_allclose(term["specular"], f_spot * light.specular * m.specular * phong**m.shininess)
        assert term["specular"].max() > 0.3  # this pixel is on the highlight
        total += term["ambient"] + term["diffuse"] + term["specular"]
    np.testing.assert_allclose(res.color, total)
    np.testing.assert_allclose(res.color, res.ambient + res.diffuse + res.specular)


def test_probe_out_of_range_is_an_error(lecture):
    scene, prep, _ = lecture
    for pixel in [(-1, 0), (0, W), (H, 0)]:
        with pytest.raises(SceneError, match="outside the 96x36 image"):
            probe_pixel(scene, *pixel, width=W, height=H, prepared=prep)


def test_probe_text(lecture):
    scene, prep, _ = lecture
    text = format_probe(probe_pixel(scene, 12, 44, width=W, height=H, prepared=prep))
    for needle in [
        "pixel (row 12, col 44) of 96x36",
        "hit       objects[1] (sphere)",
        "material  shiny_5",
        "n = (",
        "light lights[0] (point)",
        "r = 2 (n.s) n - s",
        "lambert = max(0, s.n)",
        "phong^alpha",
        "attenuation f = 1  spot = 1",
        "specular  f spot I_s rho_s phong^alpha",
        "\nI = (",
    ]:
        assert needle in text, needle


def test_probe_cli_text_json_and_pixel_option(lecture):
    scene, prep, frame = lecture
    size = ["--width", str(W), "--height", str(H)]
    text = run("probe", str(LECTURE), "12", "44", *size)
    assert text.returncode == 0, text.stderr
    assert text.stdout == format_probe(probe_pixel(scene, 12, 44, width=W, height=H, prepared=prep)) + "\n"
    proc = run("probe", str(LECTURE), "--pixel", "12", "44", *size, "--json")
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    assert data["pixel"] == {"row": 12, "col": 44} and data["image"] == {"width": W, "height": H}
    assert data["hit"] is True and data["shape"] == "sphere" and data["material"]["alpha"] == 5
    (light,) = data["lights"]
    assert set(light) >= {"s", "r", "s_dot_n", "r_dot_v", "spot", "attenuation", "ambient", "diffuse", "specular"}
    np.testing.assert_allclose(data["color"], frame.color[12, 44], rtol=1e-5)
    miss = json.loads(run("probe", str(LECTURE), "0", "0", *size, "--json").stdout)
    assert miss["hit"] is False and miss["color"] == [0.0, 0.0, 0.0]


@pytest.mark.parametrize(
    "args",
    [("5000", "3"), ("3", "-2"), ("3",), ("3", "4", "--pixel", "1", "2")],
)
def test_probe_cli_bad_pixel_exits_2_with_one_line(args):
    proc = run("probe", str(LECTURE), *args)
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1 and proc.stderr.startswith("error:"), proc.stderr


def test_probe_gltf_scene(tmp_path: Path):
    b = GltfBuilder()
    pos, faces, nrm = quad()
    b.node(mesh=b.mesh(b.primitive(pos, faces, normals=nrm, material=b.material((0.5, 0.5, 0.5, 1), metallic=0))))
    b.node(camera=b.camera(type="perspective", perspective={"yfov": 0.6}), translation=[0, 0, 3])
    path = b.write(tmp_path / "q.gltf")
    proc = run("probe", str(path), "5", "5", "--width", "11", "--height", "11", "--json")
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    assert data["hit"] and data["lights"][0]["name"] == "headlight"
    # The centre pixel looks straight down the headlight: lambert = 1.
    assert data["lights"][0]["lambert"] == pytest.approx(1.0)


def test_probe_equals_the_rendered_pixel_on_meshes():
    # scenes/mesh.toml has no curved primitive parts, so with numba the render
    # takes its fused loop; shade_ray must answer with that loop too.
    scene = raycaster.load_scene(SCENES / "mesh.toml")
    w, h = 64, 48
    prep = raycaster.prepare(scene, w, h)
    frame = raycaster.render(scene, w, h, 1, threads=1, prepared=prep)
    assert_valid_frame(frame)
    hits = 0
    for row in range(0, h, 5):
        for col in range(0, w, 5):
            probe = probe_pixel(scene, row, col, width=w, height=h, prepared=prep)
            assert_finite(probe.result.color)
            np.testing.assert_allclose(probe.result.color, frame.color[row, col], rtol=1e-5, atol=1e-6)
            assert probe.result.hit == bool(frame.alpha[row, col] > 0)
            hits += probe.result.hit
    assert hits > 20  # the grid crosses both meshes


@pytest.mark.parametrize("name", ["spot-penumbra.toml", "primitives.toml"])
def test_probe_equals_the_rendered_pixel_with_spots_and_several_lights(name):
    # The spot factor and attenuation of every light, and a directional light
    # beside a point one, as the render combines them.
    scene = raycaster.load_scene(SCENES / name)
    w, h = 40, 30
    prep = raycaster.prepare(scene, w, h)
    frame = raycaster.render(scene, w, h, 1, threads=1, prepared=prep)
    assert_valid_frame(frame)
    for row in range(0, h, 3):
        for col in range(0, w, 3):
            probe = probe_pixel(scene, row, col, width=w, height=h, prepared=prep)
            assert_finite(probe.result.color)
            assert probe.result.hit == bool(frame.alpha[row, col] > 0)
            np.testing.assert_allclose(probe.result.color, frame.color[row, col], rtol=1e-5, atol=1e-6)
            if probe.result.hit:
                total = sum(t["ambient"] + t["diffuse"] + t["specular"] for t in probe.result.lights)
                np.testing.assert_allclose(total, probe.result.color, rtol=1e-5, atol=1e-6)


def test_probe_zero_size_is_an_error_not_the_default(lecture):
    scene, _, _ = lecture
    with pytest.raises(SceneError, match="at least 1"):
        probe_pixel(scene, 0, 0, width=0, height=H)
