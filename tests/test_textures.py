"""Texture maps (issue 15, section 2): OBJ ``map_Kd``/``map_Ka``/``map_Ks`` and glTF ``baseColorTexture``.

Every expected value is worked out here, independently of :mod:`raycaster.textures`:

- texels from the 8-bit values the test itself wrote, decoded by the sRGB
  transfer function written out below (IEC 61966-2-1), to within OCIO's
  rounding (2.4e-5 measured over all 256 codes; 1e-4 allowed);
- where each pixel looks, from the orthographic camera and the quad the test
  built (the quad spans the window exactly, so pixel ``(r, c)`` of a ``W x H``
  image sees ``u = (c + 0.5) / W``, ``v = 1 - (r + 0.5) / H``);
- bilinear filtering and the wrap modes by a per-texel loop in this file.

The tolerance between the compiled and the numpy paths is the one
``tests/test_performance_paths.py`` uses (1e-6).
"""

from __future__ import annotations

import base64
import json
import math
import os
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from _gltf_build import GltfBuilder, quad
from conftest import ROOT, SCENES, assert_valid_frame

import raycaster
from raycaster import kernels
from raycaster.errors import RaycasterWarning, SceneError
from raycaster.probe import probe_pixel

needs_numba = pytest.mark.skipif(kernels.get() is None, reason="numba is not installed (or RAYCASTER_NUMBA=0)")


# -- independent references ------------------------------------------------------------------


def srgb_to_linear(code: np.ndarray) -> np.ndarray:
    """IEC 61966-2-1's decoding of 8-bit sRGB codes."""
    c = np.asarray(code, np.float64) / 255.0
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def wrap_index(i: int, n: int, mode: str) -> int:
    """One texel index wrapped by glTF's rules, case by case."""
    if mode == "clamp":
        return min(max(i, 0), n - 1)
    if mode == "mirror":
        period = i % (2 * n)
        return period if period < n else 2 * n - 1 - period
    return i % n


def bilinear(texels: np.ndarray, u: float, v: float, wrap_s: str, wrap_t: str, *, v_up: bool) -> np.ndarray:
    """The bilinear texel at (u, v) of (H, W, 3) linear ``texels``, texel centres at (index + 0.5)."""
    h, w = texels.shape[:2]
    x = u * w - 0.5
    y = ((1.0 - v) if v_up else v) * h - 0.5
    x0, y0 = math.floor(x), math.floor(y)
    fx, fy = x - x0, y - y0
    out = np.zeros(3)
    for dy, wy in ((0, 1 - fy), (1, fy)):
        for dx, wx in ((0, 1 - fx), (1, fx)):
            out += wy * wx * texels[wrap_index(y0 + dy, h, wrap_t), wrap_index(x0 + dx, w, wrap_s)]
    return out


def write_png(path: Path, codes: np.ndarray) -> Path:
    import OpenImageIO as oiio

    codes = np.asarray(codes, np.uint8)
    h, w, c = codes.shape
    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), oiio.ImageSpec(w, h, c, oiio.UINT8))
    out.write_image(codes)
    out.close()
    return path


def asymmetric_codes(h: int = 4, w: int = 8) -> np.ndarray:
    """(h, w, 3) uint8, every texel different: red grows along columns, green down rows, blue marks (0, 0)."""
    codes = np.zeros((h, w, 3), np.uint8)
    codes[..., 0] = (np.arange(w) * (255 // (w - 1)))[None, :]
    codes[..., 1] = (np.arange(h) * (255 // (h - 1)))[:, None]
    codes[0, 0, 2] = 255
    codes[h - 1, w - 1, 2] = 100
    return codes


QUAD_OBJ = """mtllib quad.mtl
v -1 -1 0
v 1 -1 0
v 1 1 0
v -1 1 0
vt 0 0
vt 1 0
vt 1 1
vt 0 1
vn 0 0 1
usemtl tex
f 1/1/1 2/2/1 3/3/1
f 1/1/1 3/3/1 4/4/1
"""


def ortho_scene(folder: Path, mesh: str, *, width: int, height: int, extra_image: str = "", light: str) -> Path:
    """An orthographic view of the square [-1, 1]^2 in z = 0 (the window is the square), with one directional light."""
    scene = folder / "scene.toml"
    scene.write_text(
        f"""[image]
width = {width}
height = {height}
{extra_image}
[camera]
type = "orthographic"
eye = [0, 0, 5]
look_at = [0, 0, 0]
window = [-1, 1, -1, 1]

[[lights]]
type = "directional"
direction = [0, 0, -1]
{light}

[[objects]]
shape = "mesh"
file = "{mesh}"
"""
    )
    return scene


def quad_scene(tmp_path: Path, *, mtl: str, width: int = 64, height: int = 32, extra_image: str = "") -> Path:
    """The OBJ quad over the window, lit head-on by a white directional light (I_a = 0.25, I_d = I_s = 1)."""
    (tmp_path / "quad.obj").write_text(QUAD_OBJ)
    (tmp_path / "quad.mtl").write_text(mtl)
    light = "ambient = [0.25, 0.25, 0.25]\ndiffuse = [1, 1, 1]\nspecular = [1, 1, 1]"
    return ortho_scene(tmp_path, "quad.obj", width=width, height=height, extra_image=extra_image, light=light)


def pixel_uv(width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """(H, W) u and v at each pixel centre of the quad scene."""
    rows, cols = np.mgrid[0:height, 0:width]
    return (cols + 0.5) / width, 1.0 - (rows + 0.5) / height


# -- OBJ map_Kd --------------------------------------------------------------------------------


def test_a_textured_quad_shows_the_decoded_texels_nearest(tmp_path):
    codes = asymmetric_codes()
    write_png(tmp_path / "tex.png", codes)
    path = quad_scene(
        tmp_path, mtl="newmtl tex\nKa 0 0 0\nKd 1 0.5 1\nKs 0 0 0\nmap_Kd tex.png\n",
        extra_image='texture_filter = "nearest"',
    )  # fmt: skip
    frame = raycaster.render(raycaster.load_scene(path))
    assert_valid_frame(frame)
    texels = srgb_to_linear(codes)
    # 64 x 32 pixels over 8 x 4 texels: pixel (r, c) lies in texel (r // 8, c // 8),
    # OBJ's row 0 (the top of the image) being v = 1, the top of the quad.
    expected = texels[np.arange(32)[:, None] // 8, np.arange(64)[None, :] // 8] * np.array([1.0, 0.5, 1.0])
    np.testing.assert_allclose(frame.diffuse, expected, atol=1e-4)
    assert frame.diffuse[0, 0, 2] > 0.9 and frame.diffuse[-1, -1, 2] < 0.2  # the marked corners: no flip, no turn
    np.testing.assert_allclose(frame.ambient, 0.0)  # Ka given as 0: map_Kd does not reach it


def test_a_textured_quad_shows_the_decoded_texels_bilinear(tmp_path):
    codes = asymmetric_codes()
    write_png(tmp_path / "tex.png", codes)
    path = quad_scene(tmp_path, mtl="newmtl tex\nKd 1 1 1\nKs 0 0 0\nmap_Kd tex.png\n", width=40, height=24)
    frame = raycaster.render(raycaster.load_scene(path))
    texels = srgb_to_linear(codes)
    u, v = pixel_uv(40, 24)
    expected = np.array([
        [bilinear(texels, u[r, c], v[r, c], "repeat", "repeat", v_up=True) for c in range(40)] for r in range(24)
    ])  # fmt: skip
    np.testing.assert_allclose(frame.diffuse, expected, atol=1e-4)
    # Ka absent: rho_a = Kd, textured by map_Kd as the diffuse term is; I_a = 0.25.
    np.testing.assert_allclose(frame.ambient, 0.25 * expected, atol=1e-4)
    # The uv pass: the hit's UV.
    np.testing.assert_allclose(frame.uv[..., 0], u, atol=1e-6)
    np.testing.assert_allclose(frame.uv[..., 1], v, atol=1e-6)


def test_map_ka_and_map_ks_scale_their_own_coefficients(tmp_path):
    write_png(tmp_path / "a.png", np.full((2, 2, 3), [255, 0, 0], np.uint8))
    write_png(tmp_path / "s.png", np.full((2, 2, 3), [0, 0, 188], np.uint8))
    path = quad_scene(
        tmp_path, mtl="newmtl tex\nKa 0.5 0.5 0.5\nKd 0.2 0.2 0.2\nKs 1 1 1\nNs 10\nmap_Ka a.png\nmap_Ks s.png\n"
    )
    frame = raycaster.render(raycaster.load_scene(path))
    np.testing.assert_allclose(frame.ambient, np.broadcast_to([0.125, 0, 0], frame.ambient.shape), atol=1e-5)
    np.testing.assert_allclose(frame.diffuse, 0.2, atol=1e-6)
    # Head-on light and eye: r.v = 1, so the highlight is I_s rho_s = Ks x texel everywhere.
    blue = float(srgb_to_linear(188))
    np.testing.assert_allclose(frame.specular, np.broadcast_to([0, 0, blue], frame.specular.shape), atol=1e-4)


def test_each_sample_of_a_pixel_looks_up_its_own_texel(tmp_path):
    write_png(tmp_path / "tex.png", np.array([[[0, 0, 0], [255, 255, 255]]], np.uint8))
    path = quad_scene(
        tmp_path, mtl="newmtl tex\nKa 0 0 0\nKd 1 1 1\nmap_Kd tex.png\n", width=1, height=1,
        extra_image='samples = 16\ntexture_filter = "nearest"',
    )  # fmt: skip
    frame = raycaster.render(raycaster.load_scene(path))
    # 16 stratified samples, 4 columns of cells: two columns fall on the black
    # texel (u < 1/2) and two on the white one. One lookup for the whole pixel
    # would give 0 or 1.
    np.testing.assert_allclose(frame.diffuse[0, 0], 0.5, atol=1e-6)


@needs_numba
@pytest.mark.parametrize("samples", [1, 4])
def test_compiled_and_numpy_paths_agree_on_textures(tmp_path, samples, monkeypatch):
    write_png(tmp_path / "tex.png", asymmetric_codes())
    path = quad_scene(tmp_path, mtl="newmtl tex\nKd 1 1 1\nKs 0.5 0.5 0.5\nNs 8\nmap_Kd tex.png\nmap_Ks tex.png\n")
    scenes = [raycaster.load_scene(path), raycaster.load_scene(SCENES / "textured.toml")]
    fast = [raycaster.render(s, 96, 64, samples, threads=2) for s in scenes]
    monkeypatch.setenv("RAYCASTER_NUMBA", "0")
    slow = [raycaster.render(s, 96, 64, samples, threads=2) for s in scenes]
    for a, b in zip(fast, slow, strict=True):
        assert_valid_frame(a)
        assert_valid_frame(b)
        for name in ("color", "alpha", "depth", "normal", "ambient", "diffuse", "specular", "uv"):
            x, y = getattr(a, name), getattr(b, name)
            finite = np.isfinite(x)
            np.testing.assert_array_equal(finite, np.isfinite(y), err_msg=name)
            np.testing.assert_allclose(x[finite], y[finite], atol=1e-6, rtol=1e-6, err_msg=name)
        assert a.diffuse.std() > 0.05  # textured, not flat


def test_a_texture_shared_by_two_materials_is_decoded_once(monkeypatch):
    import weakref

    from raycaster import textures

    calls = []
    decode = textures.decode_image
    monkeypatch.setattr(textures, "decode_image", lambda path, where, **kw: calls.append(path) or decode(path, where))
    monkeypatch.setattr(textures, "_LIVE", weakref.WeakValueDictionary())  # nothing left from other tests
    scene = raycaster.load_scene(SCENES / "textured.toml")
    floor = scene.objects[0].shape.triangles.materials
    assert sorted(m.name for m in floor) == ["left", "right"]
    assert floor[0].diffuse_map.image is floor[1].diffuse_map.image
    assert sorted(Path(p).name for p in calls) == ["floor.png", "globe.png"]
    # Loaded again while the first is alive: the same texels, nothing decoded.
    again = raycaster.load_scene(SCENES / "textured.toml")
    assert again.objects[0].shape.triangles.materials[0].diffuse_map.image is floor[0].diffuse_map.image
    assert len(calls) == 2


def test_a_bad_texture_filter_is_refused():
    scene = raycaster.load_scene(SCENES / "textured.toml")
    scene.image.texture_filter = "trilinear"
    with pytest.raises(SceneError, match=r"image\.texture_filter: expected one of auto, bilinear, nearest"):
        raycaster.render(scene, 8, 8)


def test_an_untextured_scene_never_looks_at_a_texture(monkeypatch):
    from raycaster import integrator, textures

    def fail(*args, **kwargs):
        raise AssertionError("a texture lookup in an untextured scene")

    monkeypatch.setattr(textures, "hit_coefficients", fail)
    monkeypatch.setattr(textures, "sample", fail)
    scene = raycaster.load_scene(SCENES / "mesh.toml")
    prep = raycaster.prepare(scene, 64, 48)
    assert not prep.textured
    if kernels.get() is not None:
        assert integrator._context(prep).fused  # the fused loops, as before textures existed
    frame = raycaster.render(scene, 64, 48, 4)
    assert not frame.uv.any()


# -- bad texture files ---------------------------------------------------------------------------


def _bad_files(tmp_path: Path) -> dict[str, Path]:
    good = write_png(tmp_path / "good.png", asymmetric_codes(16, 16))
    truncated = tmp_path / "truncated.png"
    truncated.write_bytes(good.read_bytes()[:60])
    text = tmp_path / "text.png"
    text.write_text("this is not an image\n")
    empty = tmp_path / "empty.png"
    empty.write_bytes(b"")
    # A PNG whose header says 0 x 0 (and whose CRC is right, so only the size is wrong).
    import struct
    import zlib

    ihdr = struct.pack(">IIBBBBB", 0, 0, 8, 2, 0, 0, 0)
    chunk = struct.pack(">I", 13) + b"IHDR" + ihdr + struct.pack(">I", zlib.crc32(b"IHDR" + ihdr))
    zero = tmp_path / "zero.png"
    zero.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk + struct.pack(">I", 0) + b"IEND" + struct.pack(">I", 0xAE426082))
    damaged = tmp_path / "damaged.png"
    data = bytearray(good.read_bytes())
    at = data.index(b"IDAT") + 6
    data[at] ^= 0xFF  # a byte of the image data changed: its chunk's CRC no longer holds
    damaged.write_bytes(bytes(data))
    return {
        "missing": tmp_path / "missing.png", "truncated": truncated, "text": text, "empty": empty, "zero": zero,
        "damaged": damaged,
    }  # fmt: skip


@pytest.mark.parametrize("kind", ["missing", "truncated", "text", "empty", "zero", "damaged"])
def test_a_bad_texture_warns_once_and_the_material_keeps_its_kd(tmp_path, kind):
    bad = _bad_files(tmp_path)[kind]
    path = quad_scene(tmp_path, mtl=f"newmtl tex\nKa 0 0 0\nKd 0.3 0.6 0.9\nmap_Kd {bad.name}\n")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        scene = raycaster.load_scene(path)
    ours = [w for w in caught if issubclass(w.category, RaycasterWarning)]
    assert len(ours) == 1, [str(w.message) for w in caught]
    message = str(ours[0].message)
    assert "\n" not in message and bad.name in message and "map_Kd" in message and "quad.mtl" in message
    frame = raycaster.render(scene)
    assert_valid_frame(frame)
    np.testing.assert_allclose(frame.diffuse, np.broadcast_to([0.3, 0.6, 0.9], frame.diffuse.shape), atol=1e-6)


def _cli(*args: str, cwd: Path, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "raycaster.cli", *args], capture_output=True, text=True, cwd=cwd,
        env={**os.environ, "PYTHONPATH": str(ROOT), **(env or {})}, timeout=300,
    )  # fmt: skip


@pytest.mark.parametrize("kind", ["missing", "truncated", "text", "zero", "damaged"])
def test_the_command_renders_with_a_bad_texture_and_says_so(tmp_path, kind):
    from raycaster import cli

    bad = _bad_files(tmp_path)[kind]
    path = quad_scene(tmp_path, mtl=f"newmtl tex\nKd 0.3 0.6 0.9\nmap_Kd {bad.name}\n")
    result = _cli("render", str(path), "-o", "out.png", "--width", "16", "--height", "8", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert (tmp_path / "out.png").is_file()
    assert "Traceback" not in result.stderr
    assert "libpng" not in result.stderr  # no second line from a decoder, for a truncated PNG
    lines = [line for line in result.stderr.splitlines() if bad.name in line]
    assert lines, result.stderr
    if hasattr(cli, "_warnings_printed"):  # the CLI's one-line format for library warnings
        assert len(lines) == 1 and lines[0].startswith("warning: "), result.stderr


def test_a_texture_too_large_for_memory_is_refused(tmp_path):
    write_png(tmp_path / "big.png", np.zeros((512, 512, 3), np.uint8))
    path = quad_scene(tmp_path, mtl="newmtl tex\nKd 1 1 1\nmap_Kd big.png\n")
    os.environ["RAYCASTER_MEMORY_LIMIT"] = "1M"
    try:
        expected = r"big\.png.*512 x 512 texels need about 12\.0 MiB.*RAYCASTER_MEMORY_LIMIT"
        with pytest.raises(SceneError, match=expected):
            raycaster.load_scene(path)
    finally:
        del os.environ["RAYCASTER_MEMORY_LIMIT"]
    result = _cli("render", str(path), "-o", "out.png", cwd=tmp_path, env={"RAYCASTER_MEMORY_LIMIT": "1M"})
    assert result.returncode == 2, result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and "big.png" in result.stderr, result.stderr
    assert not list(tmp_path.glob("*out*"))


# -- glTF baseColorTexture ------------------------------------------------------------------------


def _gltf_quad(tmp_path: Path, *, uv0, uv1=None, texcoord=0, sampler=None, factor=(1, 1, 1, 1), name="t.gltf"):
    """A glTF quad facing +Z over [-1, 1]^2 with a baseColorTexture (tex.png beside it) and a camera-less scene."""
    b = GltfBuilder()
    positions, faces, normals = quad(2.0)
    prim = b.primitive(positions, faces, normals=normals, material=0)
    prim["attributes"]["TEXCOORD_0"] = b.accessor(np.asarray(uv0, np.float32))
    if uv1 is not None:
        prim["attributes"]["TEXCOORD_1"] = b.accessor(np.asarray(uv1, np.float32))
    b.node(mesh=b.mesh(prim))
    b.material(factor, metallic=0.0)
    b.doc["materials"][0]["pbrMetallicRoughness"]["baseColorTexture"] = {"index": 0, "texCoord": texcoord}
    b.doc["images"] = [{"uri": "tex.png"}]
    b.doc["textures"] = [{"source": 0, **({"sampler": 0} if sampler is not None else {})}]
    if sampler is not None:
        b.doc["samplers"] = [sampler]
    return b.write(tmp_path / name)


def _mesh_scene(tmp_path: Path, mesh: Path, width: int, height: int) -> Path:
    return ortho_scene(tmp_path, mesh.name, width=width, height=height, light="diffuse = [1, 1, 1]")


CORNERS = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)  # at quad()'s corners (-,-), (+,-), (+,+), (-,+)


@pytest.mark.parametrize(
    "wrap", [("repeat", 10497), ("clamp", 33071), ("mirror", 33648)], ids=lambda w: w[0]
)  # fmt: skip
def test_gltf_base_color_texture_with_its_texcoord_set_and_wrap_mode(tmp_path, wrap):
    mode, code = wrap
    codes = asymmetric_codes(4, 4)
    write_png(tmp_path / "tex.png", codes)
    # TEXCOORD_1 (named by texCoord = 1) runs from -1 to 2, so the wrap shows; TEXCOORD_0 is a decoy.
    uv1 = 3.0 * CORNERS - 1.0
    mesh = _gltf_quad(
        tmp_path, uv0=np.zeros((4, 2)), uv1=uv1, texcoord=1, sampler={"wrapS": code, "wrapT": code},
        factor=(0.5, 1.0, 0.8, 1.0),
    )  # fmt: skip
    width, height = 48, 32
    frame = raycaster.render(raycaster.load_scene(_mesh_scene(tmp_path, mesh, width, height)))
    assert_valid_frame(frame)
    texels = srgb_to_linear(codes)
    u, v = pixel_uv(width, height)
    u, v = 3.0 * u - 1.0, 3.0 * v - 1.0
    expected = np.array([
        [bilinear(texels, u[r, c], v[r, c], mode, mode, v_up=False) for c in range(width)] for r in range(height)
    ]) * np.array([0.5, 1.0, 0.8])  # fmt: skip
    np.testing.assert_allclose(frame.diffuse, expected, atol=1e-4)
    np.testing.assert_allclose(frame.uv[..., 0], u, atol=1e-5)
    np.testing.assert_allclose(frame.uv[..., 1], v, atol=1e-5)


def test_gltf_nearest_sampler_and_the_scene_filter_override(tmp_path):
    codes = asymmetric_codes(4, 4)
    write_png(tmp_path / "tex.png", codes)
    mesh = _gltf_quad(tmp_path, uv0=CORNERS, sampler={"magFilter": 9728})
    scene_path = _mesh_scene(tmp_path, mesh, 32, 32)
    texels = srgb_to_linear(codes)
    rows, cols = np.mgrid[0:32, 0:32]
    # glTF's v points down the image: pixel row r (v = 1 - (r + 0.5) / 32) sees image row 3 - r // 8.
    nearest = texels[3 - rows // 8, cols // 8]
    frame = raycaster.render(raycaster.load_scene(scene_path))
    np.testing.assert_allclose(frame.diffuse, nearest, atol=1e-4)
    scene = raycaster.load_scene(scene_path)
    scene.image.texture_filter = "bilinear"
    smooth = raycaster.render(scene)
    u, v = pixel_uv(32, 32)
    expected = np.array([[bilinear(texels, u[r, c], v[r, c], "repeat", "repeat", v_up=False) for c in range(32)]
                         for r in range(32)])  # fmt: skip
    np.testing.assert_allclose(smooth.diffuse, expected, atol=1e-4)


def test_gltf_primitive_without_the_texcoord_set_is_drawn_untextured(tmp_path):
    write_png(tmp_path / "tex.png", asymmetric_codes())
    mesh = _gltf_quad(tmp_path, uv0=CORNERS, texcoord=2, factor=(0.2, 0.4, 0.6, 1))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        scene = raycaster.load_scene(_mesh_scene(tmp_path, mesh, 8, 8))
    assert [str(w.message) for w in caught if "TEXCOORD_2" in str(w.message)]
    frame = raycaster.render(scene)
    np.testing.assert_allclose(frame.diffuse, np.broadcast_to([0.2, 0.4, 0.6], frame.diffuse.shape), atol=1e-6)


def test_gltf_missing_image_warns_and_renders_the_factor(tmp_path):
    mesh = _gltf_quad(tmp_path, uv0=CORNERS, factor=(0.2, 0.4, 0.6, 1))  # tex.png never written
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        scene = raycaster.load_scene(_mesh_scene(tmp_path, mesh, 8, 8))
    ours = [str(w.message) for w in caught if issubclass(w.category, RaycasterWarning)]
    assert len(ours) == 1 and "tex.png" in ours[0] and "does not exist" in ours[0], ours
    frame = raycaster.render(scene)
    np.testing.assert_allclose(frame.diffuse, np.broadcast_to([0.2, 0.4, 0.6], frame.diffuse.shape), atol=1e-6)


def test_box_textured_repeats_its_texture_over_uvs_up_to_six(shared_data, tmp_path):
    path = shared_data / "gltf" / "BoxTextured.gltf"
    if not path.is_file():
        pytest.skip(f"{path} is absent")
    import OpenImageIO as oiio

    doc = json.loads(path.read_text())
    assert doc["samplers"][0].get("wrapS", 10497) == 10497 and doc["samplers"][0].get("wrapT", 10497) == 10497
    uri = doc["images"][doc["textures"][0]["source"]]["uri"]
    png = tmp_path / "box.png"
    png.write_bytes(base64.b64decode(uri.split(",", 1)[1]))
    inp = oiio.ImageInput.open(str(png))
    codes = inp.read_image(0, 0, 0, 3, oiio.UINT8)
    inp.close()
    texels = srgb_to_linear(codes)
    factor = np.asarray(doc["materials"][0]["pbrMetallicRoughness"].get("baseColorFactor", [1, 1, 1, 1])[:3])
    scene = raycaster.load_scene(path)
    frame = raycaster.render(scene, 160, 120)
    assert_valid_frame(frame)
    hit = frame.alpha == 1
    uv = frame.uv[hit]
    assert uv.max() > 5.0 and uv.max() <= 6.0 + 1e-6  # the file's UVs run to 6: REPEAT matters
    # Where a ray met the box, the diffuse pass is rho_d = factor x texel at the pixel's UV (REPEAT),
    # times the headlight's lambert term; the ratio to the texel must be one value per pixel's lambert.
    rows, cols = np.nonzero(hit)
    for r, c in list(zip(rows, cols, strict=True))[:: max(1, len(rows) // 200)]:
        probe = probe_pixel(scene, int(r), int(c), width=160, height=120)
        texel = bilinear(texels, *probe.result.uv, "repeat", "repeat", v_up=False)
        np.testing.assert_allclose(probe.result.texels["diffuse"], texel, atol=1e-4)
        np.testing.assert_allclose(probe.result.rho_d, factor * texel, atol=1e-4)


# -- the probe and the uv pass in files -----------------------------------------------------------


def test_probe_shows_the_uv_and_the_texel(tmp_path):
    codes = asymmetric_codes()
    write_png(tmp_path / "tex.png", codes)
    mtl = "newmtl tex\nKa 0 0 0\nKd 1 1 1\nmap_Kd tex.png\n"
    path = quad_scene(tmp_path, mtl=mtl, extra_image='texture_filter = "nearest"')
    result = _cli("probe", str(path), "5", "41", "--json", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    data = json.loads(result.stdout)
    u, v = (41 + 0.5) / 64, 1 - (5 + 0.5) / 32
    np.testing.assert_allclose(data["uv"], [u, v], atol=1e-9)
    texel = srgb_to_linear(codes)[5 // 8, 41 // 8]
    np.testing.assert_allclose(data["texels"]["diffuse"]["texel"], texel, atol=1e-4)
    np.testing.assert_allclose(data["material"]["rho_d"], texel, atol=1e-4)
    np.testing.assert_allclose(data["diffuse"], texel, atol=1e-4)
    text = _cli("probe", str(path), "5", "41", cwd=tmp_path).stdout
    assert "uv        (" in text and "rho_d = Kd x texel = (1, 1, 1) x (" in text and "tex.png" in text


def test_the_uv_pass_is_written_to_the_exr(tmp_path):
    import OpenImageIO as oiio

    write_png(tmp_path / "tex.png", asymmetric_codes())
    path = quad_scene(tmp_path, mtl="newmtl tex\nKd 1 1 1\nmap_Kd tex.png\n", width=16, height=8)
    result = _cli("render", str(path), "-o", "out.exr", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    inp = oiio.ImageInput.open(str(tmp_path / "out.exr"))
    names = list(inp.spec().channelnames)
    data = inp.read_image(oiio.FLOAT)
    inp.close()
    u, v = pixel_uv(16, 8)
    np.testing.assert_allclose(data[..., names.index("uv.U")], u, atol=1e-6)
    np.testing.assert_allclose(data[..., names.index("uv.V")], v, atol=1e-6)
    assert _cli("render", str(path), "-o", "uv.png", "--pass", "uv", cwd=tmp_path).returncode == 0
    png = oiio.ImageBuf(str(tmp_path / "uv.png")).get_pixels(oiio.FLOAT)  # data, no transfer curve: u red, v green
    np.testing.assert_allclose(png[..., 0], u, atol=0.5 / 255 + 1e-6)
    np.testing.assert_allclose(png[..., 1], v, atol=0.5 / 255 + 1e-6)
    np.testing.assert_array_equal(png[..., 2], 0.0)


def test_a_reused_frame_keeps_no_uv_of_an_earlier_textured_render():
    textured = raycaster.load_scene(SCENES / "textured.toml")
    frame = raycaster.render(textured, 48, 36, 1)
    assert frame.uv.any()
    plain = raycaster.load_scene(SCENES / "mesh.toml")
    again = raycaster.render(plain, 48, 36, 1, out=frame)
    assert again is frame and not frame.uv.any()
    np.testing.assert_array_equal(frame.color, raycaster.render(plain, 48, 36, 1).color)


@needs_numba
@pytest.mark.parametrize("flip_v", [True, False])
@pytest.mark.parametrize("filter", ["bilinear", "nearest"])
@pytest.mark.parametrize("wrap", ["repeat", "clamp", "mirror"])
def test_the_compiled_texel_lookup_is_the_numpy_one_to_the_bit(wrap, filter, flip_v, rng):
    from raycaster import textures

    data = rng.random((5, 7, 3)).astype(np.float32)
    other = "repeat" if wrap != "repeat" else "mirror"
    tex = textures.TextureMap(textures.TextureImage("t", data), wrap_s=wrap, wrap_t=other, filter=filter, flip_v=flip_v)
    uv = np.concatenate([rng.uniform(-3, 4, (500, 2)), [[np.nan, 0.5], [0.5, np.inf], [1e12, -1e12], [0, 1], [1, 0]]])
    sel = np.arange(uv.shape[0])
    numpy_out = textures.sample(tex, uv)
    compiled = np.full_like(numpy_out, -1.0)
    textures.sample_into(tex, uv, sel, compiled, None, kernels.get())
    np.testing.assert_array_equal(compiled, numpy_out)
    # And both against the case-by-case reference of this file (bilinear; nearest's cells).
    if filter == "bilinear":
        for k in range(0, 500, 25):
            expected = bilinear(data.astype(np.float64), *uv[k], tex.wrap_s, tex.wrap_t, v_up=flip_v)
            np.testing.assert_allclose(numpy_out[k], expected, atol=1e-9)


def test_a_glb_image_in_a_buffer_view_is_decoded(tmp_path):
    codes = asymmetric_codes(4, 4)
    png = write_png(tmp_path / "source.png", codes).read_bytes()
    b = GltfBuilder()
    positions, faces, normals = quad(2.0)
    prim = b.primitive(positions, faces, normals=normals, material=0)
    prim["attributes"]["TEXCOORD_0"] = b.accessor(CORNERS.astype(np.float32))
    b.node(mesh=b.mesh(prim))
    b.material((1, 1, 1, 1), metallic=0.0)
    b.doc["materials"][0]["pbrMetallicRoughness"]["baseColorTexture"] = {"index": 0}
    while len(b.bin) % 4:
        b.bin.append(0)
    b.doc.setdefault("bufferViews", []).append({"buffer": 0, "byteOffset": len(b.bin), "byteLength": len(png)})
    b.bin.extend(png)
    b.doc["images"] = [{"bufferView": len(b.doc["bufferViews"]) - 1, "mimeType": "image/png"}]
    b.doc["textures"] = [{"source": 0, "sampler": 0}]
    b.doc["samplers"] = [{"magFilter": 9728}]
    (tmp_path / "source.png").unlink()  # only the GLB holds the image now
    mesh = b.write(tmp_path / "t.glb")
    frame = raycaster.render(raycaster.load_scene(_mesh_scene(tmp_path, mesh, 16, 16)))
    rows, cols = np.mgrid[0:16, 0:16]
    np.testing.assert_allclose(frame.diffuse, srgb_to_linear(codes)[3 - rows // 4, cols // 4], atol=1e-4)


def test_a_data_uri_image_is_decoded(tmp_path):
    codes = asymmetric_codes(4, 4)
    png = write_png(tmp_path / "tex.png", codes).read_bytes()
    mesh = _gltf_quad(tmp_path, uv0=CORNERS, sampler={"magFilter": 9728})
    doc = json.loads(mesh.read_text())
    doc["images"] = [{"uri": "data:image/png;base64," + base64.b64encode(png).decode()}]
    mesh.write_text(json.dumps(doc))
    (tmp_path / "tex.png").unlink()
    frame = raycaster.render(raycaster.load_scene(_mesh_scene(tmp_path, mesh, 16, 16)))
    rows, cols = np.mgrid[0:16, 0:16]
    np.testing.assert_allclose(frame.diffuse, srgb_to_linear(codes)[3 - rows // 4, cols // 4], atol=1e-4)


def test_texture_filter_as_an_edit_rebuilds_no_bvh():
    from raycaster.edits import SceneDocument
    from raycaster.geometry import scene_cache

    doc = SceneDocument.from_file(SCENES / "textured.toml")
    first = doc.scene({})
    a = raycaster.render(first, 64, 48, 1)
    builds = scene_cache(first).counts["bvh"]
    second = doc.scene({"image.texture_filter": "nearest"})
    assert second.image.texture_filter == "nearest"
    b = raycaster.render(second, 64, 48, 1)
    assert scene_cache(second).counts["bvh"] == builds  # the cache handed on: no BVH built again
    assert not np.array_equal(a.diffuse, b.diffuse)  # the floor's checker edges turn hard
    np.testing.assert_array_equal(a.alpha, b.alpha)


def test_an_exr_texture_is_taken_as_linear_and_clamped_to_the_coefficients_range(tmp_path):
    import OpenImageIO as oiio

    values = np.array([[[0.5, 0.25, 0.125], [2.0, -1.0, 0.75]]], np.float32)  # 2 x 1, linear
    out = oiio.ImageOutput.create(str(tmp_path / "tex.exr"))
    out.open(str(tmp_path / "tex.exr"), oiio.ImageSpec(2, 1, 3, oiio.HALF))
    out.write_image(values)
    out.close()
    path = quad_scene(tmp_path, mtl="newmtl tex\nKa 0 0 0\nKd 1 1 1\nmap_Kd tex.exr\n", width=4, height=2,
                      extra_image='texture_filter = "nearest"')  # fmt: skip
    frame = raycaster.render(raycaster.load_scene(path))
    np.testing.assert_allclose(frame.diffuse[:, :2], np.broadcast_to([0.5, 0.25, 0.125], (2, 2, 3)), atol=1e-6)
    np.testing.assert_allclose(frame.diffuse[:, 2:], np.broadcast_to([1.0, 0.0, 0.75], (2, 2, 3)), atol=1e-6)


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d["textures"][0].update(source=7), r"textures\[0\]\.source: images 7 does not exist"),
        (lambda d: d["samplers"][0].update(wrapS=1234), r"samplers\[0\]\.wrapS: expected 10497, 33071 or 33648"),
        (lambda d: d["materials"][0]["pbrMetallicRoughness"]["baseColorTexture"].update(texCoord=-1),
         r"baseColorTexture\.texCoord: expected a whole number >= 0"),
        (lambda d: d["images"][0].update(uri="https://example.com/t.png"), r"images\[0\]\.uri: expected a local file"),
    ],
)  # fmt: skip
def test_malformed_gltf_texture_json_is_an_error_naming_the_key(tmp_path, edit, message):
    write_png(tmp_path / "tex.png", asymmetric_codes())
    mesh = _gltf_quad(tmp_path, uv0=CORNERS, sampler={"wrapS": 10497})
    doc = json.loads(mesh.read_text())
    edit(doc)
    mesh.write_text(json.dumps(doc))
    with pytest.raises(SceneError, match=message):
        raycaster.load_scene(_mesh_scene(tmp_path, mesh, 8, 8))


def test_a_uv_png_of_an_untextured_scene_says_why_it_is_black(tmp_path):
    import warnings

    from raycaster import RaycasterWarning, load_scene, render_to_file

    out = tmp_path / "uv.png"
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        render_to_file(load_scene("scenes/lecture.toml"), out, 64, 24, pass_name="uv")
    messages = [str(w.message) for w in caught if issubclass(w.category, RaycasterWarning)]
    assert messages == ["--pass uv: no material of this scene has a texture map, so the uv pass is black"]
    assert out.is_file()
    # A textured scene's uv pass is not black, and is not warned of.
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        render_to_file(load_scene("scenes/textured.toml"), tmp_path / "t.png", 64, 48, pass_name="uv")
    assert not [w for w in caught if issubclass(w.category, RaycasterWarning)]
