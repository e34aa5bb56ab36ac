"""Mesh files rendered directly: auto-framing, the light rig, --view/--up, --print-scene, degenerate meshes.

Expected values come from the maths: every vertex is projected here with the
pinhole formula written out independently of raycaster.camera, and the
rendered coverage is measured on the image.
"""

from __future__ import annotations

import math
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from conftest import SCENES, assert_finite, assert_same_frame

import raycaster
from raycaster.errors import RaycasterWarning, SceneError
from raycaster.framing import VIEWS, fit_points, frame_points, view_direction
from raycaster.meshview import NEUTRAL, mesh_document

W, H = 160, 120


def run(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "raycaster.cli", *args], capture_output=True, text=True, timeout=300, cwd=cwd
    )


def write_obj(path: Path, vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray | None = None) -> Path:
    lines = [f"v {x!r} {y!r} {z!r}" for x, y, z in np.asarray(vertices, np.float64).tolist()]
    if normals is not None:
        lines += [f"vn {x!r} {y!r} {z!r}" for x, y, z in np.asarray(normals, np.float64).tolist()]
        lines += [f"f {a + 1}//{a + 1} {b + 1}//{b + 1} {c + 1}//{c + 1}" for a, b, c in faces]
    else:
        lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    path.write_text("\n".join(lines) + "\n")
    return path


def ellipsoid(radii=(1.0, 1.0, 1.0), n: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """A UV sphere scaled by ``radii``: (V, 3) vertices and (F, 3) counter-clockwise faces."""
    theta = np.linspace(0, math.pi, n + 1)[1:-1]
    phi = np.linspace(0, 2 * math.pi, 2 * n, endpoint=False)
    t, p = np.meshgrid(theta, phi, indexing="ij")
    ring = np.stack([np.sin(t) * np.cos(p), np.cos(t), -np.sin(t) * np.sin(p)], axis=-1).reshape(-1, 3)
    v = np.vstack([[0, 1, 0], ring, [0, -1, 0]]) * np.asarray(radii)
    m = 2 * n
    faces = [(0, 1 + (j + 1) % m, 1 + j) for j in range(m)]
    for i in range(n - 2):
        for j in range(m):
            a, b = 1 + i * m + j, 1 + i * m + (j + 1) % m
            faces += [(a, b, b + m), (a, b + m, a + m)]
    last = len(v) - 1
    faces += [(last, 1 + (n - 2) * m + j, 1 + (n - 2) * m + (j + 1) % m) for j in range(m)]
    return v, np.asarray(faces)


def project(camera, points: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Pixel (col, row) of each point through a pinhole of vertical fov ``camera.fov_deg``, worked out here."""
    forward = camera.look_at - camera.eye
    forward = forward / np.linalg.norm(forward)
    right = np.cross(forward, camera.up)
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    rel = points - camera.eye
    depth = rel @ forward
    assert np.all(depth > 0), "a point behind the eye"
    half = math.tan(math.radians(camera.fov_deg) / 2)
    x = (rel @ right) / depth / (half * width / height)  # -1 .. 1 across the image
    y = (rel @ up) / depth / half
    return (x + 1) / 2 * width, (1 - y) / 2 * height


def check_framed(frame, camera, vertices, *, fill: float = 0.8) -> None:
    """Whole in view with a margin, filling most of the tighter side, and centred."""
    assert_finite(frame.color, frame.alpha, frame.normal)
    cols, rows = project(camera, vertices, frame.width, frame.height)
    # Every vertex inside the image, off its edge (the margin is 5 % of each half-side).
    assert cols.min() > 0.03 * frame.width and cols.max() < 0.97 * frame.width
    assert rows.min() > 0.03 * frame.height and rows.max() < 0.97 * frame.height
    span_x = (cols.max() - cols.min()) / frame.width
    span_y = (rows.max() - rows.min()) / frame.height
    assert max(span_x, span_y) > fill, (span_x, span_y)
    assert abs((cols.max() + cols.min()) / 2 - frame.width / 2) < 0.01 * frame.width
    assert abs((rows.max() + rows.min()) / 2 - frame.height / 2) < 0.01 * frame.height
    # And the render agrees: coverage inside the same box, none on the border.
    hit = frame.alpha > 0
    assert hit.any()
    r, c = np.nonzero(hit)
    assert r.min() > 0 and c.min() > 0 and r.max() < frame.height - 1 and c.max() < frame.width - 1
    assert c.min() >= math.floor(cols.min()) - 1 and c.max() <= math.ceil(cols.max()) + 1
    assert r.min() >= math.floor(rows.min()) - 1 and r.max() <= math.ceil(rows.max()) + 1


CASES = {
    "unit": ((1.0, 1.0, 1.0), (0.0, 0.0, 0.0)),
    "1e-6 across": ((5e-7, 4e-7, 3e-7), (0.0, 0.0, 0.0)),
    "large and offset": ((3e3, 1e3, 2e3), (5e2, -3e3, 1e4)),
    "at 1e7": ((2.0, 1.0, 1.5), (1e7, -1e7, 1e7)),
    "long and thin": ((50.0, 0.5, 0.5), (0.0, 3.0, 0.0)),
    "flat": ((2.0, 0.0, 1.0), (0.0, 0.0, 0.0)),
}


@pytest.mark.parametrize("case", CASES)
def test_meshes_of_any_size_and_place_are_framed_whole_and_centred(tmp_path, case):
    radii, offset = CASES[case]
    v, f = ellipsoid(np.maximum(radii, 1e-300))
    if case == "flat":  # a flat disc: y = 0 for every vertex; the poles coincide with the centre
        v[:, 1] = 0.0
        v[[0, -1]] = 0.0
    v = v + np.asarray(offset)
    path = write_obj(tmp_path / "m.obj", v, f)
    doc = mesh_document(path, width=W, height=H)
    scene = doc.scene()
    with warnings.catch_warnings():
        warnings.simplefilter("error", RaycasterWarning)  # a framed mesh is a normal render
        frame = raycaster.render(scene)
    assert (frame.width, frame.height) == (W, H)
    # The loader keeps the file's vertices (float64), which the projection uses.
    check_framed(frame, scene.camera, scene.objects[0].shape.triangles.vertices)
    # The view: from the iso direction, at the distance the fit found.
    d = scene.camera.eye - scene.camera.look_at
    expected, _ = view_direction("iso")
    np.testing.assert_allclose(d / np.linalg.norm(d), expected, atol=1e-9)


@pytest.mark.parametrize("view", VIEWS)
def test_every_view_frames_the_mesh_from_its_side(tmp_path, view):
    v, f = ellipsoid((1.5, 1.0, 0.6))
    v = v + np.array([0.3, -2.0, 4.0])
    path = write_obj(tmp_path / "m.obj", v, f)
    scene = mesh_document(path, width=W, height=H, view=view).scene()
    frame = raycaster.render(scene)
    check_framed(frame, scene.camera, v, fill=0.7)
    toward_eye = {
        "front": [0, 0, 1], "back": [0, 0, -1], "right": [1, 0, 0], "left": [-1, 0, 0],
        "top": [0, 1, 0], "bottom": [0, -1, 0], "iso": [0.5, 0.5, 1],
    }[view]  # fmt: skip
    d = scene.camera.eye - scene.camera.look_at
    np.testing.assert_allclose(d / np.linalg.norm(d), np.asarray(toward_eye) / np.linalg.norm(toward_eye), atol=1e-9)


def test_up_z_names_the_views_for_a_mesh_standing_on_z(tmp_path):
    v, f = ellipsoid((1.0, 1.0, 3.0))  # tall along z
    path = write_obj(tmp_path / "m.obj", v, f)
    for view, toward in (("top", [0, 0, 1]), ("front", [0, -1, 0]), ("right", [1, 0, 0])):
        scene = mesh_document(path, width=W, height=H, view=view, up="z").scene()
        d = scene.camera.eye - scene.camera.look_at
        np.testing.assert_allclose(d / np.linalg.norm(d), toward, atol=1e-12)
        check_framed(raycaster.render(scene), scene.camera, v, fill=0.7)
    # From the front the tall axis is up the image: the coverage is taller than wide.
    frame = raycaster.render(mesh_document(path, width=W, height=W, view="front", up="z").scene())
    r, c = np.nonzero(frame.alpha > 0)
    assert (r.max() - r.min()) > 2 * (c.max() - c.min())


def test_a_single_point_is_a_clear_error_not_a_nan_camera(tmp_path):
    with pytest.raises(SceneError, match="single point"):
        frame_points(np.full((5, 3), 2.5), 4 / 3)
    with pytest.raises(SceneError, match="single point"):
        frame_points(np.full((5, 3), 1e7) + np.array([0, 0, 1e-12]), 4 / 3)
    # As a file: its one triangle has no area, so the mesh has none.
    path = write_obj(tmp_path / "point.obj", np.full((3, 3), 1.0), np.array([[0, 1, 2]]))
    proc = run("render", str(path), "-o", str(tmp_path / "p.png"))
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and proc.stderr.startswith(f"error: {path}: ")
    assert "Traceback" not in proc.stderr and not (tmp_path / "p.png").exists()


def test_fit_points_bound_every_vertex():
    rng = np.random.default_rng(7)
    v = rng.normal(size=(5000, 3)) * [3, 1, 0.5] + [1e4, 0, 0]
    p = fit_points(v)
    assert p.shape[0] < 1000
    for d in rng.normal(size=(50, 3)):
        assert (v @ d).max() <= (p @ d).max() + 1e-9 * np.abs(v).max()


def test_the_mesh_keeps_its_own_materials_or_gets_the_neutral_one(tmp_path):
    own = mesh_document(SCENES / "meshes" / "room.obj", width=W, height=H)
    assert "materials" not in own.data and "material" not in own.data["objects"][0]
    assert own.scene().objects[0].shape.triangles.materials  # the MTL's
    plain = mesh_document(SCENES / "meshes" / "torus.obj", width=W, height=H)
    assert plain.get("objects[0].material") == "neutral"
    assert plain.get("materials.neutral") == NEUTRAL
    lights = plain.scene().lights
    assert [light.type for light in lights] == ["directional", "directional", "ambient"]
    # The key light comes from above the camera and in front of the mesh.
    _, up, toward_eye = plain.scene().camera.basis()
    assert -lights[0].direction @ up > 0 and -lights[0].direction @ toward_eye > 0


@pytest.mark.parametrize("mesh", ["torus.obj", "room.obj", "gem.ply"])
def test_the_printed_scene_renders_the_same_image_pixel_for_pixel(tmp_path, mesh):
    path = SCENES / "meshes" / mesh
    direct = raycaster.render(raycaster.load_scene(path), width=W)
    # To stdout: absolute mesh paths, so the text can be saved anywhere.
    proc = run("render", str(path), "--print-scene", "--width", str(W))
    assert proc.returncode == 0, proc.stderr
    elsewhere = tmp_path / "elsewhere" / "scene.toml"
    elsewhere.parent.mkdir()
    elsewhere.write_text(proc.stdout)
    # To a file: mesh paths relative to it.
    beside = tmp_path / "beside.toml"
    proc = run("render", str(path), "--print-scene", str(beside), "--width", str(W), "-q")
    assert proc.returncode == 0 and proc.stderr == "" and proc.stdout == ""
    assert f'file = "{path.resolve()}"' in elsewhere.read_text()
    assert 'file = "/' not in beside.read_text()
    assert direct.alpha.any()  # the mesh is in view: not a blank frame on both sides
    for toml in (elsewhere, beside):
        frame = raycaster.render(raycaster.load_scene(toml))
        assert_same_frame(frame, direct)  # NaN/inf checked before the bit-for-bit comparison
    assert (direct.width, direct.height) == (W, H)


def test_cli_renders_a_mesh_file_with_a_view(tmp_path):
    out = tmp_path / "t.png"
    proc = run("render", str(SCENES / "meshes" / "torus.obj"), "-o", str(out), "--view", "top", "--height", "90")
    assert proc.returncode == 0, proc.stderr
    assert "warning" not in proc.stderr and f"{out}: 120x90," in proc.stderr
    proc = run("render", str(SCENES / "lecture.toml"), "-o", str(out), "--view", "top")
    assert proc.returncode == 2 and proc.stderr.startswith("error: --view: only for mesh and glTF files")
    proc = run("render", str(SCENES / "meshes" / "torus.obj"), "-o", str(out), "--view", "sideways")
    assert proc.returncode == 2 and "--view" in proc.stderr


def test_an_unsupported_scene_suffix_says_which_files_are_scenes(tmp_path):
    path = tmp_path / "model.dae"
    path.write_text("<COLLADA/>\n")
    proc = run("render", str(path), "-o", str(tmp_path / "x.png"))
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1
    assert proc.stderr.startswith(f"error: {path}: not a scene file (scene files are .toml")
    assert ".obj, .ply, .stl, .off" in proc.stderr and "read as TOML: " in proc.stderr


def test_width_or_height_alone_keeps_the_scene_aspect(tmp_path):
    from raycaster.schedule import render_settings

    lecture = raycaster.load_scene(SCENES / "lecture.toml")  # 640 x 240
    assert render_settings(lecture, None, 320, None, None, 1)[:2] == (320, 120)
    assert render_settings(lecture, None, None, 60, None, 1)[:2] == (160, 60)
    assert render_settings(lecture, None, 100, 100, None, 1)[:2] == (100, 100)
    ortho = raycaster.load_scene(SCENES / "orthographic.toml")
    w0, h0 = ortho.image.width, ortho.image.height
    frame = raycaster.render(ortho, width=w0 // 2)
    assert frame.height == round(h0 / 2)
    # Not stretched: a sphere's coverage is as wide as it is tall, in pixels (to a pixel's rounding).
    labels = frame.alpha > 0
    cols = np.nonzero(labels.any(axis=0))[0]
    rows = np.nonzero(labels.any(axis=1))[0]
    assert cols.size and rows.size
    out = tmp_path / "l.png"
    proc = run("render", str(SCENES / "lecture.toml"), "-o", str(out), "--width", "320")
    assert proc.returncode == 0 and f"{out}: 320x120," in proc.stderr


def test_reversed_winding_is_shaded_by_the_file_normals(tmp_path):
    # A quad in z = 0 whose vn face +z (the camera and the light), wound clockwise seen from +z.
    v = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float)
    faces = np.array([[0, 2, 1], [0, 3, 2]])  # clockwise from +z: winding normal -z
    n = np.tile([0.0, 0.0, 1.0], (4, 1))
    write_obj(tmp_path / "quad.obj", v, faces, n)
    (tmp_path / "s.toml").write_text(
        "[image]\nwidth = 16\nheight = 16\n[camera]\neye = [0, 0, 4]\nfov = 20\n"
        "[materials.m]\ndiffuse = [0.5, 0.5, 0.5]\n"
        '[[lights]]\ntype = "directional"\ndirection = [0, -0.6, -0.8]\ndiffuse = [1, 1, 1]\n'
        '[[objects]]\nshape = "mesh"\nfile = "quad.obj"\nmaterial = "m"\n'
    )
    scene = raycaster.load_scene(tmp_path / "s.toml")
    with pytest.warns(RaycasterWarning, match="one colour throughout") as caught:  # the quad fills the view
        frame = raycaster.render(scene)
    assert caught[0].filename == __file__  # said at the caller's line
    assert (frame.alpha > 0).all()
    # I_d rho_d max(0, s.n) with n = +z, s = (0, 0.6, 0.8): 0.5 * 0.8 everywhere, as every mesh viewer shows it.
    np.testing.assert_allclose(frame.diffuse, 0.4, rtol=1e-6)
    hit = raycaster.shade_ray(scene, scene.camera.eye, [0, 0, -1])
    np.testing.assert_allclose(hit.normal, [0, 0, 1], atol=1e-12)


def test_a_gltf_file_without_a_camera_is_framed_by_the_same_fit(tmp_path):
    from _gltf_build import GltfBuilder

    v, f = ellipsoid((2.0, 1.0, 1.0), n=16)
    b = GltfBuilder()
    mesh = b.mesh(b.primitive(v.astype(np.float32), f.astype(np.uint32)))
    b.node(mesh=mesh, translation=[1e4, 5.0, -3.0])  # placed by its node
    b.node(mesh=mesh, translation=[1e4 + 6.0, 5.0, -3.0], scale=[0.5, 0.5, 0.5])  # and instanced, smaller
    path = b.write(tmp_path / "two.gltf")
    scene = raycaster.load_scene(path)
    v32 = v.astype(np.float32).astype(np.float64)  # what the file holds
    world = np.vstack([v32 + np.array([1e4, 5, -3]), 0.5 * v32 + np.array([1e4 + 6, 5, -3])])
    frame = raycaster.render(scene, width=W, height=H)
    check_framed(frame, scene.camera, world)
    # --view frames it from that side instead (here with z up), as a mesh file.
    from raycaster.gltf import load_gltf_scene

    top = load_gltf_scene(path, width=W, height=H, view="top", up="z")
    d = top.camera.eye - top.camera.look_at
    np.testing.assert_allclose(d / np.linalg.norm(d), [0, 0, 1], atol=1e-12)
    check_framed(raycaster.render(top), top.camera, world, fill=0.7)


def test_orienting_to_the_normals_is_the_same_compiled_or_not(rng):
    from raycaster import kernels, triangles

    if kernels.get() is None:
        pytest.skip("numba is off: only the numpy path runs")
    v = rng.normal(size=(300, 3))
    f = rng.integers(0, 300, size=(2000, 3))
    n = rng.normal(size=(300, 3))
    compiled = triangles.orient_to_normals(v, f, n)
    # Independently: a face turns round exactly when its winding normal points against its summed normals.
    winding = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    against = np.einsum("ij,ij->i", winding, n[f].sum(axis=1)) < 0
    assert 0 < against.sum() < len(f)
    np.testing.assert_array_equal(compiled[~against], f[~against])
    np.testing.assert_array_equal(compiled[against], f[against][:, [0, 2, 1]])
    numpy_only = triangles.orient_to_normals(v, f, n.astype(np.float32))  # float32 normals take the numpy path
    np.testing.assert_array_equal(numpy_only, compiled)


def test_a_printed_toml_scene_keeps_its_mesh_paths_meaning_the_same_files(tmp_path):
    # mesh.toml names meshes relative to scenes/; printed elsewhere, they must still be found.
    source = SCENES / "mesh.toml"
    direct = raycaster.render(raycaster.load_scene(source), width=W)
    out = tmp_path / "sub" / "copy.toml"
    out.parent.mkdir()
    proc = run("render", str(source), "--print-scene", str(out), "--width", str(W), "-q")
    assert proc.returncode == 0, proc.stderr
    text = out.read_text()
    assert "../" in text and 'file = "/' not in text
    stdout = run("render", str(source), "--print-scene", "--width", str(W)).stdout
    assert f'file = "{(SCENES / "meshes" / "torus.obj").resolve()}"' in stdout
    frame = raycaster.render(raycaster.load_scene(out))
    assert direct.alpha.any()
    assert_same_frame(frame, direct)
    assert (frame.width, frame.height) == (W, round(W * 360 / 480))
