"""Scenes people already have: OBJ + MTL materials and glTF 2.0 files.

Every file here is written by the test itself (so these always run); the
``shared_data`` tests repeat the checks on real exports from ../shared/data and
skip when it is absent. Expected numbers come from the files' own text and the
mappings in docs/formats.md, worked out in the test, not from the code under test.
"""

from __future__ import annotations

import math
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from _gltf_build import GltfBuilder, quad, quaternion

import raycaster
from raycaster.errors import SceneError
from raycaster.gltf import load_gltf_mesh, load_gltf_scene, roughness_to_shininess
from raycaster.lights import spot_factor
from raycaster.meshes import load_mesh
from raycaster.parser import load_scene
from raycaster.scene import DEFAULT_MATERIAL
from raycaster.wavefront import normalize_obj, parse_mtl

# -- MTL -------------------------------------------------------------------------------

# Every edge case of the issue: a colour line with a trailing comment (trimesh
# would drop it for 0.4 grey), values uint8 would round, one-value colours,
# missing Ka / Kd / Ks / Ns, Ns 0, illum 0, 1 and 5, out-of-range values.
MTL = """\
# written by tests/test_formats.py
newmtl red
Ka 0.123456789 0.2 0.3 # a trailing comment
Kd 0.63 0.065 0.05
Ks 0.5
Ns 37.5
illum 2

newmtl bare
Kd 0.25 0.5 0.75

newmtl empty

newmtl flat
illum 0
Kd 0.3 0.6 0.9
Ks 1 1 1

newmtl matte
illum 1
Ka 0.1 0.1 0.1
Kd 0.4 0.4 0.4
Ks 0.9 0.9 0.9
Ns 50

newmtl rough
	Kd 0.5 0.5 0.5
	Ks 0.2 0.2 0.2
	Ns 0

newmtl bright
Kd 1.5 -0.25 0.5
Ks 0.4 0.4 0.4
Ns 20
illum 5
map_Kd texture.png
"""


def mtl_materials(text: str = MTL) -> dict:
    return {name: entry.material() for name, entry in parse_mtl(text, "test.mtl").items()}


def test_mtl_takes_the_exact_values_even_with_a_trailing_comment():
    red = mtl_materials()["red"]
    assert red.ambient.tolist() == [0.123456789, 0.2, 0.3]  # uint8 would give 0.12156...
    assert red.diffuse.tolist() == [0.63, 0.065, 0.05]
    assert red.specular.tolist() == [0.5, 0.5, 0.5]  # one value stands for all three
    assert red.shininess == 37.5
    assert red.name == "red"


def test_mtl_defaults_for_missing_ka_kd_ks_ns():
    m = mtl_materials()
    assert m["bare"].ambient.tolist() == [0.25, 0.5, 0.75]  # Ka missing: Kd
    assert m["bare"].specular.tolist() == [0.0, 0.0, 0.0]  # Ks missing: 0
    assert m["bare"].shininess == 1.0  # Ns missing: 1
    assert m["empty"].diffuse.tolist() == DEFAULT_MATERIAL.diffuse.tolist()  # Kd missing: the default grey
    assert m["empty"].ambient.tolist() == DEFAULT_MATERIAL.diffuse.tolist()
    assert m["rough"].shininess == 1.0  # Ns 0 is raised to 1


def test_mtl_illum_models():
    m = mtl_materials()
    # illum 0, a constant colour Kd: only the (unshaded) ambient term carries it.
    assert m["flat"].ambient.tolist() == [0.3, 0.6, 0.9]
    assert m["flat"].diffuse.tolist() == [0, 0, 0] and m["flat"].specular.tolist() == [0, 0, 0]
    # illum 1: ambient and Lambert, no highlight even though Ks is given.
    assert m["matte"].specular.tolist() == [0, 0, 0]
    assert m["matte"].ambient.tolist() == [0.1, 0.1, 0.1] and m["matte"].shininess == 50
    # illum 5 (ray-traced mirror) keeps its local part, as illum 2; colours clamp to [0, 1].
    assert m["bright"].specular.tolist() == [0.4, 0.4, 0.4]
    assert m["bright"].diffuse.tolist() == [1.0, 0.0, 0.5]
    assert m["bright"].shininess == 20


def test_mtl_records_what_it_ignores_and_its_texture_maps():
    entry = parse_mtl(MTL)["bright"]
    assert entry.ignored == []
    assert list(entry.maps) == ["map_kd"] and entry.maps["map_kd"].path.name == "texture.png"
    assert parse_mtl("newmtl m\nKd 1 1 1\nbump b.png\nKe 1 0 0\n")["m"].ignored == ["bump", "Ke"]


def test_mtl_xyz_colour_is_converted_to_linear_rgb():
    # D65 white (X, Y, Z) = (0.95047, 1, 1.08883) is RGB white.
    m = mtl_materials("newmtl w\nKd xyz 0.95047 1.0 1.08883\n")["w"]
    np.testing.assert_allclose(m.diffuse, [1.0, 1.0, 1.0], atol=1e-4)


@pytest.mark.parametrize(
    ("line", "what"),
    [
        ("Kd 0.5 0.5", "expected 1 or 3 numbers"),
        ("Kd 0.5 x 0.5", "expected numbers"),
        ("Ka nan 0 0", "finite"),
        ("Ns 10 20", "expected one number"),
        ("illum two", "whole number"),
        ("illum 11", "0..10"),  # the MTL standard defines illum 0 to 10
        ("Ks spectral metal.rfl", "spectral"),
    ],
)
def test_mtl_errors_name_the_file_and_line(line, what):
    with pytest.raises(SceneError) as err:
        parse_mtl(f"newmtl m\nKd 0.1 0.2 0.3\n{line}\n", "x.mtl")
    assert "x.mtl:3" in str(err.value) and what in str(err.value)


def test_normalize_obj_fixes_tabs_indentation_and_relative_indices():
    text = "v\t0 0 0\n  v 1 0 0\nv 0 1 0\nvn 0 0 1\nf -3//-1 -2//-1 -1//-1 # tri\nusemtl a b  # c\n"
    assert normalize_obj(text) == "v 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 0 1\nf 1//1 2//1 3//1\nusemtl a b"


def test_obj_line_continuations_are_joined(tmp_path):
    # The OBJ format: a backslash at the end of a line continues the statement
    # on the next, which is read as if the two were one line with a space between.
    # So "f 1 2\\" + "3" is the face 1 2 3, not "f 1 23".
    assert normalize_obj("v 0 0 0\nf 1 2\\\n3\n") == "v 0 0 0\nf 1 2 3"
    obj = tmp_path / "continued.obj"
    obj.write_bytes(b"v 0 0 0\nv 1 0 \\\n0\nv 0 1 0\r\nf 1 2\\\r\n3\nv 0 0 1\nf 1 \\\n 2 4\n")
    tris = load_mesh(obj)
    assert tris.triangle_count == 2
    corners = {tuple(map(tuple, tris.vertices[f].tolist())) for f in tris.faces}
    assert corners == {((0, 0, 0), (1, 0, 0), (0, 1, 0)), ((0, 0, 0), (1, 0, 0), (0, 0, 1))}


def test_obj_with_carriage_return_line_ends(tmp_path):
    # Classic Mac OS text: lines end in a lone CR. The structure check already
    # reads such lines; the geometry must be read with the same lines.
    obj = tmp_path / "mac.obj"
    obj.write_bytes(b"v 0 0 0\rv 1 0 0\rv 0 1 0\rv 0 0 1\rf 1 2 3\rf 1 2 4\r")
    tris = load_mesh(obj)
    assert tris.triangle_count == 2
    np.testing.assert_array_equal(tris.vertices[tris.faces[0]], [[0, 0, 0], [1, 0, 0], [0, 1, 0]])


# A quad split into groups: faces before any usemtl, a usemtl with a comment,
# a second group with relative indices and a tab, a material in the second of
# two mtllib files, and a usemtl naming a material no MTL defines.
OBJ = """\
mtllib first.mtl second.mtl
v\t0 0 0
v 1 0 0
v 1 1 0
v 0 1 0
f 1 2 3
usemtl red # comment
f -4 -2 -1
g other
usemtl blue
v 2 0 0
v 3 0 0
v 3 1 0
f -3 -2 -1
usemtl nowhere
v 4 0 0
v 5 0 0
v 5 1 0
f 8 9 10
"""


def write_obj(tmp_path: Path) -> Path:
    (tmp_path / "first.mtl").write_text(MTL)
    (tmp_path / "second.mtl").write_text("newmtl blue\nKd 0 0 1\nKa 0.01 0.02 0.03\n")
    obj = tmp_path / "groups.obj"
    obj.write_text(OBJ)
    return obj


def material_by_centroid(tris) -> dict[tuple[float, float], str]:
    centroids = tris.vertices[tris.faces].mean(axis=1)
    return {
        (round(float(c[0]), 2), round(float(c[1]), 2)): tris.materials[int(k)].name
        for c, k in zip(centroids, tris.face_material, strict=True)
    }


def test_obj_faces_get_their_mtl_material_per_group(tmp_path):
    tris = load_mesh(write_obj(tmp_path))
    assert tris.triangle_count == 4
    assert material_by_centroid(tris) == {
        (0.67, 0.33): "default",  # before any usemtl
        (0.33, 0.67): "red",  # usemtl red # comment; f -4 -2 -1 = 1 3 4
        (2.67, 0.33): "blue",  # from the second mtllib file
        (4.67, 0.33): "default",  # usemtl nowhere: no such material
    }
    red = next(m for m in tris.materials if m.name == "red")
    assert red.ambient.tolist() == [0.123456789, 0.2, 0.3]
    blue = next(m for m in tris.materials if m.name == "blue")
    assert blue.ambient.tolist() == [0.01, 0.02, 0.03] and blue.diffuse.tolist() == [0.0, 0.0, 1.0]


def test_obj_whose_mtl_file_is_missing_uses_the_default(tmp_path):
    obj = tmp_path / "lonely.obj"
    obj.write_text("mtllib gone.mtl\nusemtl red\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    tris = load_mesh(obj)
    assert tris.face_material is None and tris.materials == []


# An orthographic view straight down -z onto the quad z = 0, lit head-on by a
# directional light (s = n = v = +z): every covered pixel is
# I_a rho_a + I_d rho_d * 1 + I_s rho_s * 1^alpha.
QUAD_SCENE = """\
[image]
width = 8
height = 8
[camera]
type = "orthographic"
eye = [0.5, 0.5, 5]
look_at = [0.5, 0.5, 0]
window = [-0.25, 0.25, -0.25, 0.25]
[materials.green]
ambient = [0, 0.1, 0]
diffuse = [0, 0.5, 0]
[[lights]]
type = "directional"
direction = [0, 0, -1]
ambient = [1, 1, 1]
diffuse = [1, 1, 1]
specular = [1, 1, 1]
[[objects]]
shape = "mesh"
file = "square.obj"
"""


def write_quad_scene(tmp_path: Path, mtl: str, material: str | None = None) -> Path:
    (tmp_path / "square.mtl").write_text(mtl)
    (tmp_path / "square.obj").write_text("mtllib square.mtl\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nusemtl m\nf 1 2 3 4\n")
    text = QUAD_SCENE + (f'material = "{material}"\n' if material else "")
    scene = tmp_path / "quad.toml"
    scene.write_text(text)
    return scene


def test_render_shades_with_the_exact_mtl_values(tmp_path):
    mtl = "newmtl m\nKa 0.1 0.2 0.3 # comment\nKd 0.25 0.5 0.125\nKs 0.125 0.25 0.0625\nNs 7\n"
    frame = raycaster.render(load_scene(write_quad_scene(tmp_path, mtl)), threads=1)
    expected = np.array([0.1, 0.2, 0.3]) + np.array([0.25, 0.5, 0.125]) + np.array([0.125, 0.25, 0.0625])
    np.testing.assert_allclose(frame.color.reshape(-1, 3), np.tile(expected, (64, 1)), rtol=1e-6)


def test_scene_material_overrides_the_mtl(tmp_path):
    mtl = "newmtl m\nKd 1 0 0\n"
    frame = raycaster.render(load_scene(write_quad_scene(tmp_path, mtl, material="green")), threads=1)
    np.testing.assert_allclose(frame.color.reshape(-1, 3), np.tile([0.0, 0.6, 0.0], (64, 1)), atol=1e-7)


def test_cornell_box_mtl_values(shared_data):
    tris = load_mesh(shared_data / "cornell-box" / "CornellBox-Original.obj")
    by_name = {m.name: m for m in tris.materials}
    # "Ka 0.63 0.065 0.05 # Red": trimesh alone gives 0.4 grey here.
    assert by_name["leftWall"].ambient.tolist() == [0.63, 0.065, 0.05]
    # Ka and Kd differ in the file: each is taken as written.
    assert by_name["rightWall"].ambient.tolist() == [0.14, 0.15, 0.091]
    assert by_name["rightWall"].diffuse.tolist() == [0.14, 0.45, 0.091]
    assert by_name["floor"].diffuse.tolist() == [0.725, 0.71, 0.68]
    assert all(m.shininess == 10.0 and not m.specular.any() for m in tris.materials)
    # 18 quads = 36 triangles, written with relative indices; each box's "Bottom
    # Face" (f -12 -11 -10 -9) repeats one of its side faces, so 4 duplicates go.
    assert tris.triangle_count == 32
    lo, hi = tris.vertices.min(axis=0), tris.vertices.max(axis=0)
    np.testing.assert_allclose(lo, [-1.02, 0.0, -1.04])
    np.testing.assert_allclose(hi, [1.0, 1.99, 0.99])


def test_cornell_box_groups_shade_their_own_faces(shared_data):
    # Where each usemtl group lies, from the OBJ's own coordinates: the red left
    # wall at x = -1 (-0.99 .. -1.02), the green right wall at x = 1, the white
    # floor at y = 0, the ceiling at y = 1.99, the back wall at z = -1.04, the
    # light panel at y = 1.98; of the two boxes inside, only the tall one reaches
    # above y = 0.6 (to 1.2).
    tris = load_mesh(shared_data / "cornell-box" / "CornellBox-Original.obj")
    corners = tris.vertices[tris.faces]
    centroids = corners.mean(axis=1)
    top = dict(zip(map(tuple, centroids.tolist()), corners[:, :, 1].max(axis=1), strict=True))

    def where(c) -> str:
        x, y, z = c
        if x < -0.98:
            return "leftWall"
        if x > 0.999:
            return "rightWall"
        if abs(y - 1.98) < 1e-6:
            return "light"
        if abs(y - 1.99) < 1e-6:
            return "ceiling"
        if abs(z + 1.04) < 1e-6:
            return "backWall"
        if abs(y) < 1e-6:
            return "floor"
        return "tallBox" if top[tuple(c)] > 1.0 else "shortBox"

    named = [tris.materials[int(k)].name for k in tris.face_material]
    assert named == [where(c) for c in centroids.tolist()]
    by_name = {m.name: m for m in tris.materials}
    for k, c in zip(tris.face_material, centroids.tolist(), strict=True):
        if where(c) == "leftWall":
            assert tris.materials[int(k)].diffuse.tolist() == [0.63, 0.065, 0.05]  # Kd of leftWall
    assert by_name["rightWall"].diffuse.tolist() == [0.14, 0.45, 0.091]


def test_cornell_box_spheres_keep_their_file_normals(shared_data):
    # CornellBox-Sphere.obj gives every sphere vertex a vn: kept, they point out
    # of the sphere (within the file's 4 decimals).
    tris = load_mesh(shared_data / "cornell-box" / "CornellBox-Sphere.obj")
    for name in ("leftSphere", "rightSphere"):
        k = next(i for i, m in enumerate(tris.materials) if m.name == name)
        used = np.unique(tris.faces[tris.face_material == k])
        v = tris.vertices[used]
        centre = (v.min(axis=0) + v.max(axis=0)) / 2
        radial = (v - centre) / np.linalg.norm(v - centre, axis=1, keepdims=True)
        assert np.min(np.sum(tris.normals[used] * radial, axis=1)) > 0.9999


def test_cornell_box_spheres_keep_ks_and_ns(shared_data):
    tris = load_mesh(shared_data / "cornell-box" / "CornellBox-Sphere.obj")
    by_name = {m.name: m for m in tris.materials}
    assert by_name["leftSphere"].specular.tolist() == [0.95, 0.95, 0.95]  # illum 5: the local part
    assert by_name["leftSphere"].shininess == 1000.0
    assert by_name["rightSphere"].specular.tolist() == [0.3, 0.3, 0.3]
    assert by_name["rightSphere"].shininess == 200.0
    assert by_name["rightWall"].diffuse.tolist() == [0.161, 0.133, 0.427]


# -- computed normals (normals = "auto" for a file without any) ----------------------------


def uv_sphere(rows: int = 24, cols: int = 48) -> tuple[np.ndarray, np.ndarray]:
    """A unit sphere from latitude and longitude lines: (V, 3) vertices, (F, 3) faces, outward."""
    theta = np.linspace(0.0, np.pi, rows + 1)[1:-1]
    phi = np.linspace(0.0, 2 * np.pi, cols, endpoint=False)
    t, p = np.meshgrid(theta, phi, indexing="ij")
    ring = np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], axis=-1).reshape(-1, 3)
    vertices = np.vstack([[0.0, 0.0, 1.0], ring, [0.0, 0.0, -1.0]])
    south = len(vertices) - 1
    faces = []
    for j in range(cols):
        k = (j + 1) % cols
        faces.append([0, 1 + j, 1 + k])
        faces.append([south, 1 + (rows - 2) * cols + k, 1 + (rows - 2) * cols + j])
        for i in range(rows - 2):
            a, b = 1 + i * cols + j, 1 + i * cols + k
            faces += [[a, a + cols, b + cols], [a, b + cols, b]]
    return vertices, np.array(faces)


def write_binary_stl(path: Path, triangles: np.ndarray) -> Path:
    """(F, 3, 3) corner positions as a binary STL (normals left zero, as the format allows)."""
    records = b"".join(struct.pack("<12fH", *([0.0] * 3), *t.ravel().tolist(), 0) for t in triangles)
    path.write_bytes(b"\0" * 80 + struct.pack("<I", len(triangles)) + records)
    return path


def radial_agreement(tris) -> float:
    """The smallest cosine between a vertex normal and the direction from the origin to the vertex."""
    radial = tris.vertices / np.linalg.norm(tris.vertices, axis=1, keepdims=True)
    return float(np.min(np.sum(tris.normals * radial, axis=1)))


def test_stl_without_normals_is_smoothed_across_its_repeated_vertices(tmp_path):
    # An STL repeats each corner's position for every triangle that has it. A
    # sphere's smooth normals are close to the radial direction (within 1 degree
    # for 24 x 48 facets, cos 1 deg = 0.99985); a flat facet's normal is up to
    # half a facet (3.75 degrees, cos = 0.9979) off it at its corners.
    vertices, faces = uv_sphere()
    tris = load_mesh(write_binary_stl(tmp_path / "ball.stl", vertices[faces]))
    assert tris.triangle_count == len(faces)
    assert radial_agreement(tris) > math.cos(math.radians(1.0))


def test_stl_drops_a_triangle_repeated_in_either_winding(tmp_path):
    vertices, faces = uv_sphere(6, 8)
    corners = vertices[faces]
    repeated = np.concatenate([corners, corners[:3], corners[3:5, ::-1]])
    assert load_mesh(write_binary_stl(tmp_path / "twice.stl", repeated)).triangle_count == len(faces)


def test_obj_texture_seams_do_not_split_smooth_normals(tmp_path):
    # trimesh gives a vertex one copy per distinct (v, vt) pair, so a texture
    # seam (here the meridian phi = 0, whose vertices take u = 0 on one side and
    # u = 1 on the other) repeats positions: the normals must still be smooth there.
    vertices, faces = uv_sphere()
    cols = 48
    lines = [f"v {x!r} {y!r} {z!r}" for x, y, z in vertices.tolist()]
    lines += ["vt 0 0", "vt 1 0"]  # u = 0 and u = 1
    for face in faces:
        # A face touching the seam from the phi < 2 pi side uses u = 1 for its seam vertices.
        last_column = any(0 < v < len(vertices) - 1 and (v - 1) % cols == cols - 1 for v in face)
        words = []
        for v in face:
            on_seam = 0 < v < len(vertices) - 1 and (v - 1) % cols == 0
            words.append(f"{v + 1}/{2 if on_seam and last_column else 1}")
        lines.append("f " + " ".join(words))
    obj = tmp_path / "globe.obj"
    obj.write_text("\n".join(lines) + "\n")
    tris = load_mesh(obj)
    assert radial_agreement(tris) > math.cos(math.radians(1.0))


def test_smooth_normals_run_across_material_boundaries(tmp_path):
    # A sphere whose northern half uses one material and southern half another,
    # on shared vertices: the equator is a soft edge like any other, so the
    # normals there are the sphere's, not each half's one-sided average (which
    # is half a facet, 3.75 degrees, off).
    vertices, faces = uv_sphere()
    north = vertices[faces].mean(axis=1)[:, 2] > 0
    (tmp_path / "two.mtl").write_text("newmtl a\nKd 1 0 0\nnewmtl b\nKd 0 0 1\n")
    lines = ["mtllib two.mtl"] + [f"v {x!r} {y!r} {z!r}" for x, y, z in vertices.tolist()]
    for name, half in (("a", north), ("b", ~north)):
        lines.append(f"usemtl {name}")
        lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces[half].tolist()]
    obj = tmp_path / "halves.obj"
    obj.write_text("\n".join(lines) + "\n")
    tris = load_mesh(obj)
    assert sorted(m.name for m in tris.materials) == ["a", "b"]
    assert radial_agreement(tris) > math.cos(math.radians(1.0))
    # glTF: two primitives of one mesh, shaded with normals = "smooth".
    b = GltfBuilder()
    b.node(mesh=b.mesh(*(b.primitive(vertices.astype(np.float32), faces[half]) for half in (north, ~north))))
    assert radial_agreement(load_gltf_mesh(b.write(tmp_path / "halves.gltf"), normals="smooth")) > math.cos(
        math.radians(1.0)
    )


def test_a_crease_stays_sharp_where_the_surface_goes_round_it(tmp_path):
    # A teardrop prism: a tube round an arc of a unit circle, closed by a sharp
    # corner at (1.6, 0). Every side face is joined to every other through the
    # smooth edges round the back, but the faces on either side of the corner
    # meet at about 112 degrees (> 30), so along that edge each keeps its own
    # (plane) normal; averaged, the corner would face +x.
    angles = np.radians(np.linspace(30, 330, 21))
    ring = np.vstack([np.c_[np.cos(angles), np.sin(angles)], [[1.6, 0.0]]])
    n = len(ring)
    lines = [f"v {x!r} {y!r} {z}" for z in (0, 1) for x, y in ring.tolist()]
    for i in range(n):
        j = (i + 1) % n
        lines += [f"f {i + 1} {j + 1} {n + j + 1}", f"f {i + 1} {n + j + 1} {n + i + 1}"]
    obj = tmp_path / "teardrop.obj"
    obj.write_text("\n".join(lines) + "\n")
    tris = load_mesh(obj)
    corner = np.all(np.isclose(tris.vertices, [1.6, 0.0, 0.0]), axis=1)
    checked = 0
    for face in tris.faces:
        p = tris.vertices[face]
        plane = np.cross(p[1] - p[0], p[2] - p[0])
        plane /= np.linalg.norm(plane)
        for k in np.flatnonzero(corner[face]):
            np.testing.assert_allclose(tris.normals[face[k]], plane, atol=1e-9)
            checked += 1
    assert checked == 3  # the corner is in one triangle of one side strip and two of the other


def test_a_cube_without_normals_keeps_every_edge_sharp(tmp_path):
    # Every edge of a cube is a 90 degree crease: each face keeps its own normal.
    v = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], dtype=float)
    quads = [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]]
    triangles = np.array([v[[q[0], q[1], q[2]]] for q in quads] + [v[[q[0], q[2], q[3]]] for q in quads])
    tris = load_mesh(write_binary_stl(tmp_path / "cube.stl", triangles))
    for face in tris.faces:
        p = tris.vertices[face]
        plane = np.cross(p[1] - p[0], p[2] - p[0])
        np.testing.assert_allclose(tris.normals[face], np.tile(plane / np.linalg.norm(plane), (3, 1)), atol=1e-12)


# -- glTF -------------------------------------------------------------------------------


def test_roughness_to_shininess():
    # (2 / r^4 - 2) / 4, worked by hand.
    assert roughness_to_shininess(0.5) == (2 / 0.0625 - 2) / 4 == 7.5
    assert roughness_to_shininess(0.25) == pytest.approx((2 / 0.25**4 - 2) / 4)
    assert roughness_to_shininess(1.0) == 1.0 and roughness_to_shininess(0.9) == 1.0  # below 1: 1
    assert roughness_to_shininess(0.0) == 1000.0 and roughness_to_shininess(0.05) == 1000.0


def lit_quad(tmp_path: Path, name: str = "quad.gltf", **write) -> Path:
    """A unit quad facing +z, an orthographic camera 5 above it, a head-on directional light."""
    b = GltfBuilder()
    pos, faces, nrm = quad()
    mat = b.material((0.5, 0.25, 0.125, 1.0), metallic=0.0, roughness=0.5, name="clay")
    b.node(mesh=b.mesh(b.primitive(pos, faces, normals=nrm, material=mat)), name="Quad")
    cam = b.camera(type="orthographic", orthographic={"xmag": 0.25, "ymag": 0.25, "znear": 0.1, "zfar": 10})
    b.node(camera=cam, translation=[0, 0, 5], name="Eye")
    b.node(light=b.light(type="directional", intensity=math.pi), name="Sun")
    return b.write(tmp_path / name, **write)


def test_gltf_material_mapping(tmp_path):
    scene = load_gltf_scene(lit_quad(tmp_path))
    (m,) = scene.objects[0].shape.triangles.materials
    assert m.name == "clay"
    assert m.diffuse.tolist() == [0.5, 0.25, 0.125] == m.ambient.tolist()  # rho_d = rho_a = baseColor
    assert m.specular.tolist() == [0.04, 0.04, 0.04]  # mix(0.04, baseColor, metallic = 0)
    assert m.shininess == 7.5  # roughness 0.5


def test_gltf_metal_and_defaults(tmp_path):
    b = GltfBuilder()
    pos, faces, nrm = quad()
    metal = b.material((0.5, 0.5, 0.25, 1.0), metallic=1.0, roughness=0.25)
    plain = b._append("materials", {})  # every factor at its glTF default
    b.node(mesh=b.mesh(b.primitive(pos, faces, normals=nrm, material=metal)))
    b.node(mesh=b.mesh(b.primitive(pos + 2, faces, normals=nrm, material=plain)))
    b.node(mesh=b.mesh(b.primitive(pos + 4, faces, normals=nrm)))  # no material at all
    scene = load_gltf_scene(b.write(tmp_path / "m.gltf"))
    metal_m, plain_m, none_m = (o.shape.triangles.materials[0] for o in scene.objects)
    assert metal_m.specular.tolist() == [0.5, 0.5, 0.25]  # a metal's F0 is its base colour
    assert metal_m.diffuse.tolist() == [0.5, 0.5, 0.25]
    # glTF's default material: white, metallic 1, roughness 1.
    assert plain_m.diffuse.tolist() == [1, 1, 1] and plain_m.specular.tolist() == [1, 1, 1]
    assert plain_m.shininess == 1.0
    assert none_m is DEFAULT_MATERIAL


def test_gltf_scene_renders_the_mapped_model(tmp_path):
    # Orthographic, so v = +z everywhere; the light travels along -z with
    # I = color * intensity / pi = 1. s = n = v = r: lambert = phong = 1, no ambient.
    scene = load_gltf_scene(lit_quad(tmp_path), width=6, height=6)
    assert (scene.image.width, scene.image.height) == (6, 6)
    light = scene.lights[0]
    assert light.type == "directional" and light.direction.tolist() == [0, 0, -1]
    np.testing.assert_allclose(light.diffuse, [1, 1, 1], rtol=1e-15)
    frame = raycaster.render(scene, threads=1)
    expected = np.array([0.5, 0.25, 0.125]) + 0.04
    np.testing.assert_allclose(frame.color.reshape(-1, 3), np.tile(expected, (36, 1)), rtol=1e-6)


def test_gltf_cli_render_and_pass(tmp_path):
    path = lit_quad(tmp_path)
    out = tmp_path / "quad.png"
    proc = subprocess.run(
        [sys.executable, "-m", "raycaster.cli", "render", str(path), "-o", str(out), "--width", "10", "-q"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    import OpenImageIO as oiio

    spec = oiio.ImageBuf(str(out)).spec()
    assert (spec.width, spec.height) == (10, 10)  # the height follows xmag / ymag = 1


def test_camera_option_is_only_for_gltf(tmp_path):
    scene = tmp_path / "s.toml"
    scene.write_text("")
    proc = subprocess.run(
        [sys.executable, "-m", "raycaster.cli", "render", str(scene), "--camera", "0", "-o", str(tmp_path / "x.exr")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2 and "--camera" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


def test_gltf_glb_and_external_buffer_read_the_same(tmp_path):
    embedded = load_gltf_scene(lit_quad(tmp_path, "a.gltf"))
    for other in (lit_quad(tmp_path, "b.glb"), lit_quad(tmp_path, "c.gltf", external_bin=True)):
        scene = load_gltf_scene(other)
        a, b = embedded.objects[0].shape.triangles, scene.objects[0].shape.triangles
        assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)
        assert scene.camera.window == embedded.camera.window


def test_gltf_camera_uses_the_world_transform(tmp_path):
    # Parent: rotate 90 degrees about +y, then move to x = 10. Child camera 5
    # along its parent's +z. World eye: R_y(90) (0, 0, 5) + (10, 0, 0) = (15, 0, 0);
    # it looks along R_y(90) (0, 0, -1) = (-1, 0, 0). trimesh would use the child's
    # local matrix alone: eye (0, 0, 5).
    b = GltfBuilder()
    pos, faces, nrm = quad()
    b.node(mesh=b.mesh(b.primitive(pos, faces, normals=nrm)), rotation=quaternion([0, 1, 0], 90))
    cam = b.camera(type="perspective", perspective={"yfov": 0.5, "aspectRatio": 2.0, "znear": 0.1})
    child = b.node(root=False, camera=cam, translation=[0, 0, 5])
    b.node(children=[child], rotation=quaternion([0, 1, 0], 90), translation=[10, 0, 0])
    scene = load_gltf_scene(b.write(tmp_path / "cam.gltf"))
    np.testing.assert_allclose(scene.camera.eye, [15, 0, 0], atol=1e-12)
    np.testing.assert_allclose(scene.camera.look_at - scene.camera.eye, [-1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(scene.camera.up, [0, 1, 0], atol=1e-12)
    assert scene.camera.fov_deg == pytest.approx(math.degrees(0.5))
    assert (scene.image.width, scene.image.height) == (960, 480)  # 480 high, aspectRatio 2
    hit = raycaster.shade_ray(scene, scene.camera.eye, [-1, 0, 0])
    assert hit.hit and hit.t == pytest.approx(15.0)  # the quad, turned to face +x, at the origin


def two_cameras(tmp_path: Path) -> Path:
    b = GltfBuilder()
    pos, faces, nrm = quad()
    b.node(mesh=b.mesh(b.primitive(pos, faces, normals=nrm)))
    persp = b.camera(type="perspective", name="Main", perspective={"yfov": 0.8, "znear": 0.1})
    ortho = b.camera(type="orthographic", name="Top", orthographic={"xmag": 2.0, "ymag": 1.0, "znear": 0.5})
    b.node(camera=persp, translation=[0, 0, 4])
    b.node(camera=ortho, translation=[0, 0, 3], name="TopNode")
    return b.write(tmp_path / "two.gltf")


def test_gltf_orthographic_camera_and_camera_choice(tmp_path):
    path = two_cameras(tmp_path)
    first = load_gltf_scene(path)
    assert first.camera.type == "perspective" and first.camera.fov_deg == pytest.approx(math.degrees(0.8))
    assert (first.image.width, first.image.height) == (640, 480)  # no aspectRatio: 4:3
    for choice in (1, "1", "Top", "TopNode"):
        scene = load_gltf_scene(path, camera=choice)
        assert scene.camera.type == "orthographic"
        assert scene.camera.window == (-2.0, 2.0, -1.0, 1.0)  # xmag, ymag are half-extents
        assert (scene.image.width, scene.image.height) == (960, 480)
    with pytest.raises(SceneError, match="no camera 'Side'"):
        load_gltf_scene(path, camera="Side")


def test_gltf_lights_map_onto_ours(tmp_path):
    b = GltfBuilder()
    pos, faces, nrm = quad()
    b.node(mesh=b.mesh(b.primitive(pos, faces, normals=nrm)))
    point = b.light(type="point", color=[1.0, 0.5, 0.25], intensity=2 * math.pi, range=7.0, name="bulb")
    spot = b.light(type="spot", intensity=math.pi, spot={"innerConeAngle": 0.2, "outerConeAngle": 0.5})
    sun = b.light(type="directional", color=[0.5, 0.5, 0.5], intensity=4 * math.pi)
    b.node(light=point, translation=[1, 2, 3])
    # Rotated -90 degrees about x, a spot's local -z points down: (0, -1, 0).
    child = b.node(root=False, light=spot, rotation=quaternion([1, 0, 0], -90), translation=[0, 1, 0], name="lamp")
    b.node(children=[child], translation=[0, 4, 0])
    b.node(light=sun, rotation=quaternion([0, 1, 0], 90))  # -z turned to (-1, 0, 0)
    scene = load_gltf_scene(b.write(tmp_path / "lights.gltf"))
    bulb, lamp, sunlight = scene.lights
    assert (bulb.type, bulb.name) == ("point", "bulb")
    np.testing.assert_allclose(bulb.position, [1, 2, 3])
    np.testing.assert_allclose(bulb.diffuse, [2.0, 1.0, 0.5], rtol=1e-15)  # color * intensity / pi
    np.testing.assert_allclose(bulb.specular, bulb.diffuse)
    assert bulb.attenuation.tolist() == [0, 0, 1]  # inverse square; range is not representable
    assert (lamp.type, lamp.name) == ("spot", "lamp")  # an unnamed light takes its node's name
    np.testing.assert_allclose(lamp.position, [0, 5, 0], atol=1e-12)
    np.testing.assert_allclose(lamp.direction, [0, -1, 0], atol=1e-12)
    assert lamp.cutoff_deg == pytest.approx(math.degrees(0.5))
    assert lamp.penumbra_deg == pytest.approx(math.degrees(0.5 - 0.2))
    np.testing.assert_allclose(lamp.diffuse, [1, 1, 1], rtol=1e-15)
    assert sunlight.type == "directional"
    np.testing.assert_allclose(sunlight.direction, [-1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(sunlight.diffuse, [2, 2, 2], rtol=1e-15)


@pytest.mark.parametrize(("theta", "expected"), [(0.0, 1.0), (0.19, 1.0), (0.51, 0.0), (1.0, 0.0)])
def test_gltf_spot_cone_is_full_inside_inner_and_dark_outside_outer(tmp_path, theta, expected):
    b = GltfBuilder()
    b.node(light=b.light(type="spot", spot={"innerConeAngle": 0.2, "outerConeAngle": 0.5}))
    lamp = load_gltf_scene(b.write(tmp_path / "spot.gltf")).lights[0]
    # s points from the surface back to the light, at angle theta from the axis (-z).
    s = -np.array([[math.sin(theta), 0.0, -math.cos(theta)]])
    assert spot_factor(lamp, s)[0] == pytest.approx(expected)


def test_gltf_spot_falls_off_monotonically_between_the_cones(tmp_path):
    b = GltfBuilder()
    b.node(light=b.light(type="spot", spot={"innerConeAngle": 0.2, "outerConeAngle": 0.5}))
    lamp = load_gltf_scene(b.write(tmp_path / "spot.gltf")).lights[0]
    theta = np.linspace(0.2, 0.5, 31)
    s = -np.stack([np.sin(theta), np.zeros_like(theta), -np.cos(theta)], axis=1)
    f = spot_factor(lamp, s)
    assert f[0] == pytest.approx(1.0) and f[-1] == pytest.approx(0.0, abs=1e-12)
    assert np.all(np.diff(f) <= 1e-12)


def test_gltf_without_camera_or_lights_gets_a_framing_camera_and_a_headlight(tmp_path):
    b = GltfBuilder()
    pos, faces, nrm = quad(size=4.0)
    b.node(mesh=b.mesh(b.primitive(pos, faces, normals=nrm)), translation=[10, 0, 0])
    scene = load_gltf_scene(b.write(tmp_path / "bare.gltf"))
    w, h = scene.image.width, scene.image.height
    corners = np.c_[pos + np.array([10, 0, 0]), np.ones(4)]
    ndc = corners @ scene.camera.world_to_screen(w, h).T
    ndc = ndc[:, :2] / ndc[:, 3:]
    assert np.all(np.abs(ndc) < 1.0)  # every corner inside the image
    (light,) = scene.lights
    _, _, view = scene.camera.basis()
    assert light.type == "directional"
    np.testing.assert_allclose(light.direction, -view)  # along the view
    assert light.diffuse.tolist() == [1, 1, 1] and light.ambient.tolist() == [0.1, 0.1, 0.1]


def test_gltf_missing_normals_are_flat(tmp_path):
    b = GltfBuilder()
    # Two triangles folded along the y axis: a smooth normal would bend across it.
    pos = np.array([[0, 0, 0], [0, 1, 0], [1, 0, 1], [-1, 0, 1]], np.float32)
    b.node(mesh=b.mesh(b.primitive(pos, [[0, 2, 1], [0, 1, 3]])))
    tris = load_gltf_scene(b.write(tmp_path / "fold.gltf")).objects[0].shape.triangles
    assert tris.triangle_count == 2 and tris.vertices.shape == (6, 3)  # unshared vertices
    for face in tris.faces:
        p = tris.vertices[face]
        n = np.cross(p[1] - p[0], p[2] - p[0])
        n /= np.linalg.norm(n)
        np.testing.assert_allclose(tris.normals[face], np.tile(n, (3, 1)), atol=1e-12)


def test_gltf_strided_accessor_strip_and_fan(tmp_path):
    b = GltfBuilder()
    pos = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], np.float32)
    prim = {"attributes": {"POSITION": b.accessor(pos, stride=16)}, "mode": 5}  # a strip of two
    fan = b.primitive(pos + np.array([0, 0, 1], np.float32), [0, 1, 3, 2], mode=6)  # a fan of two
    b.node(mesh=b.mesh(prim, fan))
    tris = load_gltf_scene(b.write(tmp_path / "strip.gltf")).objects[0].shape.triangles
    assert tris.triangle_count == 4
    normals = np.cross(*(tris.vertices[tris.faces[:, k]] - tris.vertices[tris.faces[:, 0]] for k in (1, 2)))
    assert np.all(normals[:, 2] > 0)  # both strip triangles and both fan ones counter-clockwise seen from +z
    np.testing.assert_allclose(np.sort(tris.vertices[:, 2]), [0] * 6 + [1] * 6)


def test_gltf_as_a_mesh_in_a_toml_scene(tmp_path):
    b = GltfBuilder()
    pos, faces, nrm = quad()
    red = b.material((1.0, 0.0, 0.0, 1.0), metallic=0.0, roughness=1.0, name="red")
    blue = b.material((0.0, 0.0, 1.0, 1.0), metallic=0.0, roughness=1.0, name="blue")
    mesh = b.mesh(
        b.primitive(pos, faces, normals=nrm, material=red), b.primitive(pos, faces, normals=nrm, material=blue)
    )
    b.node(mesh=mesh, translation=[-1, 0, 0])
    b.node(mesh=mesh, translation=[1, 0, 0], scale=[2, 2, 2])
    b.write(tmp_path / "pair.gltf")
    (tmp_path / "s.toml").write_text('[[objects]]\nshape = "mesh"\nfile = "pair.gltf"\n')
    tris = load_scene(tmp_path / "s.toml").objects[0].shape.triangles
    assert tris.triangle_count == 8 and [m.name for m in tris.materials] == ["red", "blue"]
    centroids = tris.vertices[tris.faces].mean(axis=1)
    left = centroids[:, 0] < 0
    assert left.sum() == 4 and np.ptp(tris.vertices[tris.faces[~left]][..., 0]) == pytest.approx(2.0)
    assert tris.face_material.tolist() == [0, 0, 1, 1, 0, 0, 1, 1]
    assert load_gltf_mesh(tmp_path / "pair.gltf").triangle_count == 8


def test_gltf_scene_through_load_scene(tmp_path):
    scene = load_scene(lit_quad(tmp_path))
    assert scene.camera.type == "orthographic" and len(scene.objects) == 1 and scene.objects[0].name == "Quad"


def broken(tmp_path: Path, change) -> Path:
    path = lit_quad(tmp_path, "broken.gltf")
    import json

    doc = json.loads(path.read_text())
    change(doc)
    path.write_text(json.dumps(doc))
    return path


@pytest.mark.parametrize(
    ("change", "what"),
    [
        (lambda d: d["buffers"][0].update(uri="https://example.com/x.bin"), "buffers[0].uri"),
        (lambda d: d["buffers"][0].update(uri="missing.bin"), "cannot read"),
        (lambda d: d["buffers"][0].update(uri="/dev/zero"), "not a regular file"),
        (lambda d: d["buffers"][0].update(byteLength=10**6), "byteLength"),
        (lambda d: d["meshes"][0]["primitives"][0].update(indices=99), "accessors 99 does not exist"),
        (lambda d: d["accessors"][0].update(count=1000), "reads past the end"),
        (lambda d: d.update(extensionsRequired=["KHR_draco_mesh_compression"]), "not supported"),
        (lambda d: d["asset"].update(version="1.0"), "asset.version"),
        (lambda d: d["nodes"][0].update(children=[0]), "cycle"),
        (lambda d: d["cameras"][0]["orthographic"].update(xmag=0), "xmag"),
        (lambda d: d["extensions"]["KHR_lights_punctual"]["lights"][0].update(type="area"), "lights[0].type"),
        (lambda d: d["materials"][0]["pbrMetallicRoughness"].update(metallicFactor="high"), "metallicFactor"),
    ],
)
def test_gltf_errors_say_where(tmp_path, change, what):
    path = broken(tmp_path, change)
    with pytest.raises(SceneError) as err:
        load_gltf_scene(path)
    assert str(path) in str(err.value) and what in str(err.value)


@pytest.mark.parametrize(
    ("change", "what"),
    [
        (lambda d: d["nodes"].append({"children": [0]}) or d["scenes"][0]["nodes"].append(3), "reached twice"),
        (lambda d: d["nodes"][0].update(matrix=[1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 2]), "not affine"),
        (lambda d: d["nodes"][1].update(scale=[0, 0, 0]), "collapses the local axes"),
        (lambda d: d["nodes"][0].update(translation=[10**400, 0, 0]), "finite numbers"),
        (lambda d: d["accessors"].append({"componentType": 5126, "type": "VEC3", "count": 10**9}), "count"),
        (
            lambda d: d["extensions"]["KHR_lights_punctual"]["lights"][0].update(intensity=1e308, color=[10, 10, 10]),
            "overflows",
        ),
    ],
)
def test_gltf_hostile_files_are_errors(tmp_path, change, what):
    def apply(d):
        change(d)
        if d["accessors"][-1].get("count") == 10**9:  # make a primitive use the huge accessor
            d["meshes"][0]["primitives"][0]["attributes"]["POSITION"] = len(d["accessors"]) - 1

    with pytest.raises(SceneError, match=what):
        load_gltf_scene(broken(tmp_path, apply))


def test_gltf_deep_hierarchy_is_walked_without_recursion(tmp_path):
    b = GltfBuilder()
    pos, faces, nrm = quad()
    parent = b.node(mesh=b.mesh(b.primitive(pos, faces, normals=nrm)), root=False)
    for _ in range(3000):  # each node one unit further along x
        parent = b.node(children=[parent], translation=[1, 0, 0], root=False)
    b.doc["scenes"][0]["nodes"].append(parent)
    (obj,) = load_gltf_scene(b.write(tmp_path / "deep.gltf")).objects
    np.testing.assert_allclose(obj.transform[:3, 3], [3000, 0, 0])


def test_gltf_index_out_of_range_is_an_error(tmp_path):
    b = GltfBuilder()
    pos, _, _ = quad()
    b.node(mesh=b.mesh(b.primitive(pos, [[0, 1, 7]])))
    with pytest.raises(SceneError, match="face indices"):
        load_gltf_scene(b.write(tmp_path / "bad.gltf"))


def test_not_json_is_an_error(tmp_path):
    path = tmp_path / "junk.gltf"
    path.write_text("{ not json")
    with pytest.raises(SceneError, match="invalid glTF JSON"):
        load_scene(path)


# -- glTF files from ../shared/data ------------------------------------------------------------


def test_khronos_box(shared_data):
    scene = load_gltf_scene(shared_data / "gltf" / "Box.gltf")
    (obj,) = scene.objects
    tris = obj.shape.triangles
    assert tris.triangle_count == 12
    (m,) = tris.materials
    base = [0.800000011920929, 0.0, 0.0]  # baseColorFactor as the JSON writes it
    assert m.diffuse.tolist() == base and m.specular.tolist() == base  # metallicFactor defaults to 1
    assert m.shininess == 1.0  # roughnessFactor defaults to 1
    world = raycaster.transform.transform_points(obj.transform, tris.vertices)
    np.testing.assert_allclose(world.min(axis=0), [-0.5, -0.5, -0.5], atol=1e-6)
    assert [light.name for light in scene.lights] == ["headlight"]  # the file has no lights


def test_cameras_gltf(shared_data):
    path = shared_data / "gltf" / "cameras" / "Cameras.gltf"
    persp = load_gltf_scene(path)
    assert persp.camera.type == "perspective" and persp.camera.fov_deg == pytest.approx(math.degrees(0.7))
    assert (persp.image.width, persp.image.height) == (480, 480)  # aspectRatio 1
    np.testing.assert_allclose(persp.camera.eye, [0.5, 0.5, 3.0])
    ortho = load_gltf_scene(path, camera=1)
    assert ortho.camera.type == "orthographic" and ortho.camera.window == (-1.0, 1.0, -1.0, 1.0)
    frame = raycaster.render(ortho, 48, 48, threads=1)
    assert frame.alpha.any() and not frame.alpha.all()  # the quad, and space around it


def test_cameras_gltf_frames_the_quad_where_its_cameras_see_it(shared_data):
    # The quad is the unit square of z = 0 turned -45 degrees about x (rotation
    # (-0.383, 0, 0, 0.92375)): (x, y, 0) -> (x, y cos 45, -y sin 45). Both
    # cameras sit at (0.5, 0.5, 3) looking down -z; 48 x 48 pixels.
    path = shared_data / "gltf" / "cameras" / "Cameras.gltf"
    c = math.cos(math.radians(45))

    def covered(scene):
        frame = raycaster.render(scene, 48, 48, threads=1)
        rows, cols = np.nonzero(frame.alpha > 0)
        return rows.min(), rows.max(), cols.min(), cols.max()

    # Orthographic, xmag = ymag = 1: the window is x, y in [-0.5, 1.5], 24 pixels
    # a unit. x in [0, 1] -> columns 12..35; y in [0, c] -> rows (1.5 - c) * 24 = 19.03 .. 36.
    assert covered(load_gltf_scene(path, camera=1)) == (19, 35, 12, 35)
    # Perspective, yfov 0.7: a point at height dy and depth d is at
    # row 24 (1 - dy / (d tan 0.35)). The near edge (y = 0, d = 3, dy = -0.5):
    # row 34.96, so rows up to 34; the far edge (y = 1, d = 3 + c, dy = c - 0.5):
    # row 20.33, so from row 20. Columns from the near edge, which is widest: 13..34.
    t = math.tan(0.35)
    assert 24 * (1 + 0.5 / (3 * t)) == pytest.approx(34.96, abs=0.01)
    assert 24 * (1 - (c - 0.5) / ((3 + c) * t)) == pytest.approx(20.33, abs=0.01)
    assert covered(load_gltf_scene(path, camera=0)) == (20, 34, 13, 34)


def test_lights_point_gltf(shared_data):
    scene = load_gltf_scene(shared_data / "gltf" / "LightsPoint.gltf")
    red, _green, blue = scene.lights
    assert [light.type for light in scene.lights] == ["point"] * 3
    assert red.name == "PointLightRed"
    np.testing.assert_allclose(red.position, [2, 1, 0])
    np.testing.assert_allclose(red.diffuse, [0.8 * 450 / math.pi, 0, 0])
    np.testing.assert_allclose(blue.position, [-1, 1, 1.7320507764816284], rtol=1e-7)


def test_lights_spot_gltf(shared_data):
    scene = load_gltf_scene(shared_data / "gltf" / "LightsSpot.gltf")
    red = scene.lights[0]
    assert red.type == "spot" and red.cutoff_deg == pytest.approx(30.0) and red.penumbra_deg == pytest.approx(12.0)
    np.testing.assert_allclose(red.position, [2, 5, 0])
    np.testing.assert_allclose(red.direction, [0, -1, 0], atol=1e-7)  # local -z, rotated -90 about x
    # Straight below the red spot, on the plane: inside its inner cone, outside the others' cones.
    hit = raycaster.shade_ray(scene, [2.0, 3.0, 0.0], [0, -1, 0])
    assert hit.hit
    spots = [term["spot"] for term in hit.lights]
    assert spots[0] == pytest.approx(1.0) and spots[1] == 0.0 and spots[2] == 0.0
    assert hit.lights[0]["attenuation"] == pytest.approx(1 / 25)  # 1 / d^2 at d = 5
    # The plane: baseColor 0.8, metallicFactor 0, roughness 1 (rho_s = 0.04, alpha = 1).
    # Straight below, s = n = v = r = +y: diffuse = f I_d rho_d = (1/25) (0.8 * 450 / pi) 0.8,
    # specular = f I_s rho_s = (1/25) (0.8 * 450 / pi) 0.04; green and blue are not lit.
    i_red = 0.8 * 450 / math.pi
    np.testing.assert_allclose(hit.diffuse, [i_red * 0.8 / 25, 0, 0], rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(hit.specular, [i_red * 0.04 / 25, 0, 0], rtol=1e-6, atol=1e-12)
    assert hit.ambient.tolist() == [0, 0, 0]  # glTF lights have no ambient part


def test_project_gltf_scene():
    # scenes/gltf-lights.gltf (scenes/make_formats.py): the camera node is at
    # (0, 0, 6.5) in a rig at (0, 1.9, 0.3) (T R S: its translation is in the
    # rig's frame), turned to look along (0, -0.22, -1) without roll.
    scene = load_scene(Path(__file__).parent.parent / "scenes" / "gltf-lights.gltf")
    np.testing.assert_allclose(scene.camera.eye, [0.0, 1.9, 6.8], atol=1e-6)
    view = scene.camera.look_at - scene.camera.eye
    np.testing.assert_allclose(view, np.array([0, -0.22, -1]) / math.hypot(0.22, 1), atol=1e-6)
    assert (scene.image.width, scene.image.height) == (768, 480)  # 480 high, aspectRatio 1.6
    assert [light.type for light in scene.lights] == ["spot", "point", "directional"]
    assert [o.name for o in scene.objects] == ["Floor", "RoughBall", "GlossyBall", "GoldBall"]
    gold = scene.objects[3].shape.triangles.materials[0]
    # Roughness 0.4 as a Phong exponent, (2 / r^4 - 2) / 4 (docs/formats.md), by
    # hand: (2 / 0.0256 - 2) / 4 = (78.125 - 2) / 4.
    assert gold.specular.tolist() == [1.0, 0.77, 0.34] and gold.shininess == pytest.approx(19.03125, rel=1e-12)
    frame = raycaster.render(scene, 64, 40, threads=1)
    assert np.isfinite(frame.color).all() and frame.alpha.mean() > 0.5


def test_gltf_mesh_under_a_mirroring_node_keeps_its_winding_with_its_normals(tmp_path):
    # A node scaled by (-1, 1, 1) mirrors the quad: the vertex normals (inverse
    # transpose of diag(-1, 1, 1) on +z) stay +z, but the triangles' winding
    # reverses, so without a fix their cross product points to -z and the
    # two-sided flip would turn the shading normal away from a viewer at +z.
    b = GltfBuilder()
    pos, faces, nrm = quad()
    b.node(mesh=b.mesh(b.primitive(pos, faces, normals=nrm)), scale=[-1, 1, 1])
    tris = load_gltf_mesh(b.write(tmp_path / "mirror.gltf"))
    v = tris.vertices[tris.faces]
    geometric = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    assert (geometric[:, 2] > 0).all()
    np.testing.assert_allclose(tris.normals, np.tile([0, 0, 1], (4, 1)), atol=1e-12)
