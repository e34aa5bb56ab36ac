"""Tests of the scene loader: what a valid file becomes, and what every invalid one says.

Error tests check the whole prefix ``<file>: <key path>: `` so a message that names the
wrong key, or no file, fails.
"""

from __future__ import annotations

import math
import os
import re
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from raycaster.camera import Camera
from raycaster.errors import SceneError
from raycaster.parser import SCHEMA, load_scene, parse_scene
from raycaster.scene import ImageSettings
from raycaster.shapes import Box, Cone, Cylinder, Mesh, Plane, Sphere

DOC = Path(__file__).resolve().parents[1] / "docs" / "scene-format.md"

# A tetrahedron, counter-clockwise seen from outside; no vertex normals.
TETRAHEDRON_OBJ = """\
v 0 0 0
v 1 0 0
v 0 1 0
v 0 0 1
f 1 3 2
f 1 2 4
f 1 4 3
f 2 3 4
"""


@pytest.fixture
def scene_file(tmp_path):
    """Write TOML text (str) or raw bytes to ``tmp_path/scene.toml``; return the path."""

    def write(content: str | bytes) -> Path:
        path = tmp_path / "scene.toml"
        if isinstance(content, bytes):
            path.write_bytes(content)
        else:
            path.write_text(content, encoding="utf-8")
        return path

    return write


@pytest.fixture
def load(scene_file):
    def run(text: str):
        return load_scene(scene_file(text))

    return run


@pytest.fixture
def error(scene_file):
    """The message of the SceneError that loading ``text`` raises, and the file's label."""

    def run(content: str | bytes) -> tuple[str, str]:
        path = scene_file(content)
        with pytest.raises(SceneError) as info:
            load_scene(path)
        return str(info.value), str(path)

    return run


def assert_error(error, text: str, key_path: str, what: str) -> None:
    message, file = error(text)
    prefix = f"{file}: {key_path}: "
    assert message.startswith(prefix), f"{message!r} does not start with {prefix!r}"
    assert what in message[len(prefix) :], f"{what!r} not in {message!r}"


# -- valid scenes ------------------------------------------------------------


def test_empty_file_is_an_error(error):
    for text in ("", "\n  \n\t\n", "\ufeff"):
        message, file = error(text)
        assert message == f"{file}: the scene file is empty (a file with only a comment is the default scene)"


def test_file_of_comments_is_a_scene_of_defaults(load):
    scene = load("# nothing here yet\n")
    defaults = ImageSettings()
    assert (scene.image.width, scene.image.height, scene.image.samples, scene.image.seed) == (640, 480, 1, 0)
    assert scene.image.tessellation_tolerance == defaults.tessellation_tolerance == 0.25
    np.testing.assert_array_equal(scene.image.background, [0, 0, 0])
    camera = Camera()
    assert scene.camera.type == "perspective"
    assert scene.camera.fov_deg == camera.fov_deg == 45.0
    assert scene.camera.window is None
    np.testing.assert_array_equal(scene.camera.eye, [0, 0, 5])
    np.testing.assert_array_equal(scene.camera.look_at, [0, 0, 0])
    np.testing.assert_array_equal(scene.camera.up, [0, 1, 0])
    assert scene.materials == {} and scene.lights == [] and scene.objects == []


def test_scene_remembers_its_path(scene_file):
    path = scene_file("# empty\n")
    assert load_scene(path).path == path
    assert load_scene(str(path)).path == path


def test_byte_order_mark_is_accepted(load):
    assert load("\ufeff[image]\nwidth = 8\n").image.width == 8


def test_image_section(load):
    image = load(
        """
        [image]
        width = 32
        height = 16
        samples = 4
        background = [0.5, 1, 2.5]
        tessellation_tolerance = 0.1
        seed = 7
        """
    ).image
    assert (image.width, image.height, image.samples, image.seed) == (32, 16, 4, 7)
    assert isinstance(image.width, int)
    np.testing.assert_array_equal(image.background, [0.5, 1.0, 2.5])
    assert image.tessellation_tolerance == 0.1


def test_perspective_camera_with_fov(load):
    camera = load("[camera]\neye = [1, 2, 3]\nlook_at = [0, 1, 0]\nup = [0, 0, 1]\nfov = 30\n").camera
    assert camera.type == "perspective" and camera.fov_deg == 30.0 and camera.window is None
    np.testing.assert_array_equal(camera.eye, [1, 2, 3])
    np.testing.assert_array_equal(camera.look_at, [0, 1, 0])
    np.testing.assert_array_equal(camera.up, [0, 0, 1])
    assert camera.near_distance == 1.0


def test_perspective_camera_with_window_and_near(load):
    camera = load("[camera]\nwindow = [-2, 2, -1, 1.5]\nnear = 2\n").camera
    assert camera.fov_deg is None
    assert camera.window == (-2.0, 2.0, -1.0, 1.5)
    assert camera.near_distance == 2.0


def test_orthographic_camera(load):
    camera = load('[camera]\ntype = "orthographic"\nwindow = [-4, 4, -3, 3]\n').camera
    assert camera.type == "orthographic" and camera.fov_deg is None
    assert camera.window == (-4.0, 4.0, -3.0, 3.0)


def test_materials(load):
    scene = load(
        """
        [materials.red]
        ambient = [0.1, 0, 0]
        diffuse = [0.8, 0.1, 0.1]
        specular = [1, 1, 1]
        shininess = 50
        [materials."dark grey"]
        """
    )
    assert list(scene.materials) == ["red", "dark grey"]
    red = scene.materials["red"]
    assert red.name == "red" and red.shininess == 50.0
    np.testing.assert_array_equal(red.ambient, [0.1, 0, 0])
    np.testing.assert_array_equal(red.diffuse, [0.8, 0.1, 0.1])
    np.testing.assert_array_equal(red.specular, [1, 1, 1])
    grey = scene.materials["dark grey"]
    for colour in (grey.ambient, grey.diffuse, grey.specular):
        np.testing.assert_array_equal(colour, [0, 0, 0])
    assert grey.shininess == 1.0


def test_every_light_type(load):
    lights = load(
        """
        [[lights]]
        type = "point"
        position = [5, 5, 5]
        ambient = [0.1, 0.1, 0.1]
        diffuse = [1, 1, 1]
        specular = [2, 2, 2]
        attenuation = [1, 0.5, 0.25]

        [[lights]]
        type = "spot"
        name = "key light"
        position = [0, 4, 0]
        direction = [0, -2, 0]
        cutoff = 30
        exponent = 2
        penumbra = 5

        [[lights]]
        type = "directional"
        direction = [0, 0, -3]
        diffuse = [0.5, 0.5, 0.5]

        [[lights]]
        type = "ambient"
        ambient = [0.2, 0.2, 0.2]
        """
    ).lights
    assert [light.type for light in lights] == ["point", "spot", "directional", "ambient"]
    assert [light.name for light in lights] == ["lights[0]", "key light", "lights[2]", "lights[3]"]
    point, spot, directional, ambient = lights
    np.testing.assert_array_equal(point.position, [5, 5, 5])
    np.testing.assert_array_equal(point.ambient, [0.1, 0.1, 0.1])
    np.testing.assert_array_equal(point.diffuse, [1, 1, 1])
    np.testing.assert_array_equal(point.specular, [2, 2, 2])
    np.testing.assert_array_equal(point.attenuation, [1, 0.5, 0.25])
    np.testing.assert_array_equal(spot.direction, [0, -1, 0])  # normalised by Light
    assert (spot.cutoff_deg, spot.exponent, spot.penumbra_deg) == (30.0, 2.0, 5.0)
    np.testing.assert_array_equal(spot.attenuation, [1, 0, 0])  # the default
    np.testing.assert_array_equal(spot.diffuse, [0, 0, 0])
    np.testing.assert_array_equal(directional.direction, [0, 0, -1])
    np.testing.assert_array_equal(directional.specular, [0, 0, 0])
    np.testing.assert_array_equal(ambient.ambient, [0.2, 0.2, 0.2])
    assert not ambient.has_direct


def test_spot_defaults(load):
    (spot,) = load('[[lights]]\ntype = "spot"\nposition = [0, 0, 0]\ndirection = [0, 0, -1]\ncutoff = 90\n').lights
    assert (spot.cutoff_deg, spot.exponent, spot.penumbra_deg) == (90.0, 0.0, 0.0)


def test_every_primitive(load):
    objects = load(
        """
        [[objects]]
        shape = "sphere"
        center = [1, 2, 3]
        radius = 0.5

        [[objects]]
        shape = "box"
        center = [0, 1, 0]
        size = [1, 2, 3]

        [[objects]]
        shape = "cylinder"
        base = [0, 0, 0]
        top = [0, 2, 0]
        radius = 0.25
        capped = false

        [[objects]]
        shape = "cone"
        base = [0, 0, 0]
        apex = [0, 0, 3]
        radius = 1.5

        [[objects]]
        shape = "plane"
        point = [0, -1, 0]
        normal = [0, 2, 0]
        size = 10
        """
    ).objects
    sphere, box, cylinder, cone, plane = (obj.shape for obj in objects)
    assert isinstance(sphere, Sphere) and sphere.radius == 0.5
    np.testing.assert_array_equal(sphere.center, [1, 2, 3])
    assert isinstance(box, Box)
    np.testing.assert_array_equal(box.center, [0, 1, 0])
    np.testing.assert_array_equal(box.size, [1, 2, 3])
    assert isinstance(cylinder, Cylinder) and cylinder.radius == 0.25 and cylinder.capped is False
    np.testing.assert_array_equal(cylinder.base, [0, 0, 0])
    np.testing.assert_array_equal(cylinder.top, [0, 2, 0])
    assert isinstance(cone, Cone) and cone.radius == 1.5 and cone.capped is True
    np.testing.assert_array_equal(cone.apex, [0, 0, 3])
    assert isinstance(plane, Plane) and plane.size == 10.0
    np.testing.assert_array_equal(plane.point, [0, -1, 0])
    np.testing.assert_array_equal(plane.normal, [0, 1, 0])
    for i, obj in enumerate(objects):
        assert obj.name == f"objects[{i}]"
        assert obj.material is None and obj.normals == "auto"
        np.testing.assert_array_equal(obj.transform, np.eye(4))


def test_shape_defaults(load):
    sphere, box = (
        obj.shape for obj in load('[[objects]]\nshape = "sphere"\nradius = 1\n[[objects]]\nshape = "box"\n').objects
    )
    np.testing.assert_array_equal(sphere.center, [0, 0, 0])
    np.testing.assert_array_equal(box.center, [0, 0, 0])
    np.testing.assert_array_equal(box.size, [1, 1, 1])
    (plane,) = (obj.shape for obj in load('[[objects]]\nshape = "plane"\nnormal = [1, 0, 0]\nsize = 2\n').objects)
    np.testing.assert_array_equal(plane.point, [0, 0, 0])


def test_box_size_as_one_number(load):
    (obj,) = load('[[objects]]\nshape = "box"\nsize = 2\n').objects
    np.testing.assert_array_equal(obj.shape.size, [2, 2, 2])


def test_object_material_normals_and_name(load):
    (obj,) = load(
        """
        [materials.red]
        diffuse = [1, 0, 0]
        [[objects]]
        shape = "sphere"
        radius = 1
        material = "red"
        normals = "flat"
        name = "ball"
        """
    ).objects
    assert (obj.material, obj.normals, obj.name) == ("red", "flat", "ball")


def test_transform_is_translate_rotate_scale(load):
    # Keys written in the "wrong" order on purpose: the order is fixed, M = T R S.
    (obj,) = load(
        """
        [[objects]]
        shape = "sphere"
        radius = 1
        transform = { translate = [1, 2, 3], rotate = { axis = [0, 0, 2], degrees = 90 }, scale = [1, 2, 3] }
        """
    ).objects
    # By hand: S = diag(1, 2, 3); R = 90 degrees about z takes x to y and y to -x;
    # R S = [[0, -2, 0], [1, 0, 0], [0, 0, 3]]; T puts (1, 2, 3) in the last column.
    expected = np.array([[0, -2, 0, 1], [1, 0, 0, 2], [0, 0, 3, 3], [0, 0, 0, 1]], dtype=float)
    np.testing.assert_allclose(obj.transform, expected, atol=1e-15)
    # The point (1, 1, 1): scaled to (1, 2, 3), rotated to (-2, 1, 3), moved to (-1, 3, 6).
    np.testing.assert_allclose(obj.transform @ [1, 1, 1, 1], [-1, 3, 6, 1], atol=1e-15)


def test_transform_uniform_scale_alone(load):
    (obj,) = load('[[objects]]\nshape = "box"\ntransform = { scale = 2 }\n').objects
    np.testing.assert_array_equal(obj.transform, np.diag([2.0, 2.0, 2.0, 1.0]))


def test_transform_matrix(load):
    (obj,) = load(
        """
        [[objects]]
        shape = "box"
        transform = { matrix = [[0, 0, -1, 4], [0, 1, 0, 5], [1, 0, 0, 6], [0, 0, 0, 1]] }
        """
    ).objects
    # Row by row, acting on column vectors: the translation is the last column.
    expected = np.array([[0, 0, -1, 4], [0, 1, 0, 5], [1, 0, 0, 6], [0, 0, 0, 1]], dtype=float)
    np.testing.assert_array_equal(obj.transform, expected)
    np.testing.assert_array_equal(obj.transform @ [0, 0, 0, 1], [4, 5, 6, 1])


def test_mirror_matrix_is_allowed(load):
    (obj,) = load(BOX + "transform = { matrix = [[-1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]] }\n").objects
    assert np.linalg.det(obj.transform) == -1.0


def test_mesh_path_is_relative_to_the_scene_file(tmp_path, monkeypatch):
    models = tmp_path / "models"
    models.mkdir()
    (models / "tet.obj").write_text(TETRAHEDRON_OBJ)
    scene_path = tmp_path / "scene.toml"
    scene_path.write_text(
        '[[objects]]\nshape = "mesh"\nfile = "models/tet.obj"\nnormals = "flat"\n'
        '[[objects]]\nshape = "mesh"\nfile = "models/tet.obj"\n'
    )
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)  # the working directory must not matter
    flat, auto = load_scene(scene_path).objects
    assert isinstance(flat.shape, Mesh)
    assert flat.shape.path == models / "tet.obj"
    assert flat.shape.triangles.triangle_count == 4
    assert flat.shape.triangles.flat and not auto.shape.triangles.flat
    # Every edge of a tetrahedron is a crease (70.5 degrees > CREASE_ANGLE_DEG), so
    # "auto" without file normals gives each face its own three vertices and its
    # own normal, not normals averaged into a blob.
    tri = auto.shape.triangles
    assert tri.vertices.shape == (12, 3)
    v = tri.vertices[tri.faces]
    face_normal = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    face_normal /= np.linalg.norm(face_normal, axis=1, keepdims=True)
    np.testing.assert_allclose(tri.normals[tri.faces], np.repeat(face_normal[:, None], 3, axis=1), atol=1e-12)


def test_mesh_path_relative_to_a_relative_scene_path(tmp_path, monkeypatch):
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "tet.obj").write_text(TETRAHEDRON_OBJ)
    (tmp_path / "sub" / "scene.toml").write_text('[[objects]]\nshape = "mesh"\nfile = "tet.obj"\n')
    monkeypatch.chdir(tmp_path)
    (obj,) = load_scene("sub/scene.toml").objects
    assert obj.shape.path == Path("sub/tet.obj")


def test_mesh_absolute_path(tmp_path, load):
    (tmp_path / "tet.obj").write_text(TETRAHEDRON_OBJ)
    (obj,) = load(f'[[objects]]\nshape = "mesh"\nfile = "{(tmp_path / "tet.obj").as_posix()}"\n').objects
    assert obj.shape.path == tmp_path / "tet.obj"


def test_parse_scene_from_a_dict_has_no_file_prefix():
    assert parse_scene({"image": {"width": 8}}).image.width == 8
    with pytest.raises(SceneError) as info:
        parse_scene({"camera": {"fovv": 30}})
    assert str(info.value) == "camera.fovv: unknown key (expected one of: type, eye, look_at, up, fov, window, near)"
    with pytest.raises(SceneError) as info:
        parse_scene({"camera": {"fovv": 30}}, Path("scenes/x.toml"))
    assert str(info.value).startswith("scenes/x.toml: camera.fovv: unknown key")


def test_the_file_label_is_the_path_as_given(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    Path("x.toml").write_text("[camera]\nfov = 200\n")
    with pytest.raises(SceneError) as info:
        load_scene("./x.toml")
    assert str(info.value) == "./x.toml: camera.fov: expected a number in (0, 180), got 200"


# -- errors: messages spelt out in the format's description -------------------


def test_exact_messages(error):
    cases = [
        (
            '[[lights]]\ntype = "point"\nposition = [0, 0, 0]\n'
            '[[lights]]\ntype = "spot"\nposition = [0, 0, 0]\ndirection = [0, 0, -1]\ncutoff = 120\n',
            "lights[1].cutoff: expected a number in (0, 90], got 120",
        ),
        ('[[objects]]\nshape = "sphere"\n', "objects[0].radius: missing required key"),
        (
            "[camera]\nfovv = 30\n",
            "camera.fovv: unknown key (expected one of: type, eye, look_at, up, fov, window, near)",
        ),
        (
            '[materials.red]\n[materials.green]\n[[objects]]\nshape = "box"\n[[objects]]\nshape = "box"\n'
            '[[objects]]\nshape = "box"\nmaterial = "blue"\n',
            "objects[2].material: no material named 'blue' (defined: red, green)",
        ),
        ('[[objects]]\nshape = "sphere"\nradius = "abc"\n', 'objects[0].radius: expected a number, got "abc"'),
        (
            '[[objects]]\nshape = "sphere"\nradius = 1\ncenter = [1, 2]\n',
            "objects[0].center: expected an array of 3 numbers, got [1, 2]",
        ),
        ('[[objects]]\nshape = "sphere"\nradius = nan\n', "objects[0].radius: expected a finite number, got nan"),
        ("[camera]\nup = [0, 0, 1]\n", "camera.up: parallel to the view direction (or zero)"),
    ]
    for text, expected in cases:
        message, file = error(text)
        assert message == f"{file}: {expected}"


# -- errors: unknown keys at every level --------------------------------------


@pytest.mark.parametrize(
    ("text", "key_path"),
    [
        ("[scene]\n", "scene"),
        ("title = 'x'\n", "title"),
        ("[image]\nwidht = 640\n", "image.widht"),
        ("[camera]\nlookat = [0, 0, 0]\n", "camera.lookat"),
        ("[materials.red]\ncolour = [1, 0, 0]\n", "materials.red.colour"),
        ('[materials."dark red"]\ncolor = [1, 0, 0]\n', 'materials."dark red".color'),
        ('[[lights]]\ntype = "point"\npositon = [0, 0, 0]\n', "lights[0].positon"),
        ('[[objects]]\nshape = "sphere"\nradius = 1\ncolour = "red"\n', "objects[0].colour"),
        ('[[objects]]\nshape = "box"\ntransform = { translation = [1, 0, 0] }\n', "objects[0].transform.translation"),
        (
            '[[objects]]\nshape = "box"\ntransform = { rotate = { axis = [0, 1, 0], angle = 3 } }\n',
            "objects[0].transform.rotate.angle",
        ),
    ],
)
def test_unknown_key(error, text, key_path):
    assert_error(error, text, key_path, "unknown key")
    assert "(expected one of: " in error(text)[0]


@pytest.mark.parametrize(
    ("text", "key_path", "what"),
    [
        (
            '[[lights]]\ntype = "directional"\ndirection = [0, -1, 0]\nposition = [0, 5, 0]\n',
            "lights[0].position",
            'unknown key for type = "directional" (expected one of: type, name, ambient, direction, diffuse, specular)',
        ),
        (
            '[[lights]]\ntype = "directional"\ndirection = [0, -1, 0]\nattenuation = [1, 0, 0]\n',
            "lights[0].attenuation",
            'unknown key for type = "directional"',
        ),
        (
            '[[lights]]\ntype = "ambient"\ndiffuse = [1, 1, 1]\n',
            "lights[0].diffuse",
            'unknown key for type = "ambient" (expected one of: type, name, ambient)',
        ),
        (
            '[[lights]]\ntype = "point"\nposition = [0, 0, 0]\ncutoff = 30\n',
            "lights[0].cutoff",
            'unknown key for type = "point"',
        ),
        ('[[objects]]\nshape = "box"\nradius = 1\n', "objects[0].radius", 'unknown key for shape = "box"'),
        (
            '[[objects]]\nshape = "sphere"\nradius = 1\nfile = "a.obj"\n',
            "objects[0].file",
            'unknown key for shape = "sphere"',
        ),
    ],
)
def test_key_of_another_type(error, text, key_path, what):
    assert_error(error, text, key_path, what)


# -- errors: wrong types --------------------------------------------------------

SPHERE = '[[objects]]\nshape = "sphere"\n'
BOX = '[[objects]]\nshape = "box"\n'


@pytest.mark.parametrize(
    ("text", "key_path", "what"),
    [
        ("image = 3\n", "image", "expected a table, got 3"),
        ('camera = "front"\n', "camera", 'expected a table, got "front"'),
        ("materials = [1]\n", "materials", "expected a table, got [1]"),
        ("[materials]\nred = 3\n", "materials.red", "expected a table, got 3"),
        ("[lights]\ntype = 'point'\n", "lights", 'expected an array of tables ([[lights]]), got {type = "point"}'),
        ("lights = [1]\n", "lights[0]", "expected a table, got 1"),
        ("objects = 'sphere'\n", "objects", 'expected an array of tables ([[objects]]), got "sphere"'),
        ('[image]\nwidth = "640"\n', "image.width", 'expected an integer, got "640"'),
        ("[image]\nwidth = 640.0\n", "image.width", "expected an integer, got 640.0"),
        ("[image]\nsamples = 1.5\n", "image.samples", "expected an integer, got 1.5"),
        ("[image]\nbackground = 0\n", "image.background", "expected an array of 3 numbers, got 0"),
        ('[image]\nbackground = [0, 0, "0"]\n', "image.background", 'expected an array of 3 numbers, got [0, 0, "0"]'),
        ("[image]\nbackground = [0, 0, 0, 0]\n", "image.background", "expected an array of 3 numbers"),
        ("[camera]\ntype = 1\n", "camera.type", "expected a string, got 1"),
        ("[camera]\nwindow = [-1, 1, -1]\n", "camera.window", "expected an array of 4 numbers, got [-1, 1, -1]"),
        ('[[lights]]\ntype = "point"\nposition = [0, 0, 0]\nname = 3\n', "lights[0].name", "expected a string, got 3"),
        ("[[lights]]\ntype = 3\n", "lights[0].type", "expected a string, got 3"),
        ("[[objects]]\nshape = ['sphere']\n", "objects[0].shape", 'expected a string, got ["sphere"]'),
        (SPHERE + "radius = 1\nmaterial = 3\n", "objects[0].material", "expected a string, got 3"),
        (SPHERE + "radius = [1]\n", "objects[0].radius", "expected a number, got [1]"),
        (SPHERE + "radius = 1\ntransform = 3\n", "objects[0].transform", "expected a table, got 3"),
        (SPHERE + "radius = 1\ntransform = { rotate = 30 }\n", "objects[0].transform.rotate", "expected a table"),
        (
            SPHERE + "radius = 1\ntransform = { scale = 'big' }\n",
            "objects[0].transform.scale",
            'expected a number or an array of 3 numbers, got "big"',
        ),
        (
            '[[objects]]\nshape = "cylinder"\nbase = [0, 0, 0]\ntop = [0, 1, 0]\nradius = 1\ncapped = 1\n',
            "objects[0].capped",
            "expected true or false, got 1",
        ),
        (
            '[[objects]]\nshape = "box"\nsize = [1, 2]\n',
            "objects[0].size",
            "expected a number or an array of 3 numbers, got [1, 2]",
        ),
        ('[[objects]]\nshape = "mesh"\nfile = 3\n', "objects[0].file", "expected a string, got 3"),
        (
            BOX + "transform = { matrix = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]] }\n",
            "objects[0].transform.matrix",
            "expected an array of 4 rows of 4 numbers",
        ),
        (
            BOX + "transform = { matrix = [[1, 0, 0, 0], [0, 1, 0], [0, 0, 1, 0], [0, 0, 0, 1]] }\n",
            "objects[0].transform.matrix[1]",
            "expected an array of 4 numbers, got [0, 1, 0]",
        ),
        ("[image]\nseed = 1979-05-27\n", "image.seed", "expected an integer, got 1979-05-27"),
    ],
)
def test_wrong_type(error, text, key_path, what):
    assert_error(error, text, key_path, what)


@pytest.mark.parametrize(
    ("text", "key_path", "what"),
    [
        (SPHERE + "radius = true\n", "objects[0].radius", "expected a number, got true"),
        ("[image]\nwidth = true\n", "image.width", "expected an integer, got true"),
        ("[image]\ntessellation_tolerance = true\n", "image.tessellation_tolerance", "expected a number, got true"),
        ("[camera]\nfov = true\n", "camera.fov", "expected a number, got true"),
        (
            SPHERE + "radius = 1\ncenter = [true, 0, 0]\n",
            "objects[0].center",
            "expected an array of 3 numbers, got [true, 0, 0]",
        ),
        ("[materials.m]\nshininess = false\n", "materials.m.shininess", "expected a number, got false"),
        ('[[objects]]\nshape = "box"\nsize = true\n', "objects[0].size", "got true"),
    ],
)
def test_boolean_is_not_a_number(error, text, key_path, what):
    assert_error(error, text, key_path, what)


# -- errors: out of range ---------------------------------------------------------

SPOT = '[[lights]]\ntype = "spot"\nposition = [0, 0, 0]\ndirection = [0, 0, -1]\n'


@pytest.mark.parametrize(
    ("text", "key_path", "what"),
    [
        (SPOT + "cutoff = 120\n", "lights[0].cutoff", "expected a number in (0, 90], got 120"),
        (SPOT + "cutoff = 0\n", "lights[0].cutoff", "expected a number in (0, 90], got 0"),
        (SPOT + "cutoff = 30\npenumbra = 40\n", "lights[0].penumbra", "expected a number in [0, 30]"),
        (SPOT + "cutoff = 30\npenumbra = -1\n", "lights[0].penumbra", "expected a number in [0, 30]"),
        (SPOT + "cutoff = 30\nexponent = -1\n", "lights[0].exponent", "expected a number >= 0, got -1"),
        (
            SPOT + "cutoff = 30\nattenuation = [1, -0.5, 0]\n",
            "lights[0].attenuation",
            "expected an array of 3 numbers, each >= 0, got [1, -0.5, 0]",
        ),
        ('[[lights]]\ntype = "ambient"\nambient = [-0.1, 0, 0]\n', "lights[0].ambient", "each >= 0"),
        (
            '[[lights]]\ntype = "directional"\ndirection = [0, -1, 0]\ndiffuse = [1, -1, 1]\n',
            "lights[0].diffuse",
            "each >= 0",
        ),
        (SPHERE + "radius = -1\n", "objects[0].radius", "expected a number > 0, got -1"),
        (SPHERE + "radius = 0\n", "objects[0].radius", "expected a number > 0, got 0"),
        ("[materials.m]\nshininess = 0\n", "materials.m.shininess", "expected a number > 0, got 0"),
        (
            "[materials.m]\ndiffuse = [1.5, 0, 0]\n",
            "materials.m.diffuse",
            "expected an array of 3 numbers, each in [0, 1], got [1.5, 0, 0]",
        ),
        ("[materials.m]\nambient = [0, -0.1, 0]\n", "materials.m.ambient", "each in [0, 1]"),
        ("[materials.m]\nspecular = [0, 0, 2]\n", "materials.m.specular", "each in [0, 1]"),
        ("[image]\nwidth = 0\n", "image.width", "expected an integer > 0, got 0"),
        ("[image]\nheight = -480\n", "image.height", "expected an integer > 0, got -480"),
        ("[image]\nsamples = 0\n", "image.samples", "expected an integer >= 1, got 0"),
        ("[image]\nseed = -1\n", "image.seed", "expected an integer >= 0, got -1"),
        ("[image]\nwidth = 99999999999999999999\n", "image.width", "expected a 64-bit integer"),
        ("[image]\ntessellation_tolerance = 0\n", "image.tessellation_tolerance", "expected a number > 0, got 0"),
        ("[image]\nbackground = [0, -1, 0]\n", "image.background", "each >= 0"),
        ("[camera]\nfov = 180\n", "camera.fov", "expected a number in (0, 180), got 180"),
        ("[camera]\nfov = 0\n", "camera.fov", "expected a number in (0, 180), got 0"),
        ("[camera]\nwindow = [-1, 1, -1, 1]\nnear = 0\n", "camera.near", "expected a number > 0, got 0"),
        ('[[objects]]\nshape = "box"\nsize = [1, 0, 1]\n', "objects[0].size", "each > 0, got [1, 0, 1]"),
        ('[[objects]]\nshape = "box"\nsize = -2\n', "objects[0].size", "each > 0, got -2"),
        ('[[objects]]\nshape = "plane"\nnormal = [0, 1, 0]\nsize = 0\n', "objects[0].size", "> 0"),
        ('[[objects]]\nshape = "cone"\nbase = [0, 0, 0]\napex = [0, 1, 0]\nradius = -1\n', "objects[0].radius", "> 0"),
        (SPHERE + "radius = 1\ntransform = { scale = 0 }\n", "objects[0].transform.scale", "each > 0, got 0"),
        (SPHERE + "radius = 1\ntransform = { scale = [1, -1, 1] }\n", "objects[0].transform.scale", "each > 0"),
    ],
)
def test_out_of_range(error, text, key_path, what):
    assert_error(error, text, key_path, what)


@pytest.mark.parametrize(
    ("text", "key_path", "what"),
    [
        (SPHERE + "radius = nan\n", "objects[0].radius", "expected a finite number, got nan"),
        (SPHERE + "radius = inf\n", "objects[0].radius", "expected a finite number, got inf"),
        (
            SPHERE + "radius = 1\ncenter = [0, -inf, 0]\n",
            "objects[0].center",
            "expected an array of 3 finite numbers, got [0, -inf, 0]",
        ),
        ("[camera]\nfov = nan\n", "camera.fov", "expected a finite number, got nan"),
        ("[camera]\neye = [0, 0, inf]\n", "camera.eye", "finite"),
        ("[camera]\nwindow = [-1, 1, nan, 1]\n", "camera.window", "finite"),
        ("[image]\nbackground = [nan, 0, 0]\n", "image.background", "finite"),
        (
            "[image]\ntessellation_tolerance = inf\n",
            "image.tessellation_tolerance",
            "expected a finite number, got inf",
        ),
        ('[[lights]]\ntype = "point"\nposition = [nan, 0, 0]\n', "lights[0].position", "finite"),
        ('[[lights]]\ntype = "point"\nposition = [0, 0, 0]\ndiffuse = [inf, 1, 1]\n', "lights[0].diffuse", "finite"),
        (SPOT + "cutoff = 30\nexponent = inf\n", "lights[0].exponent", "expected a finite number, got inf"),
        ("[materials.m]\nshininess = inf\n", "materials.m.shininess", "expected a finite number, got inf"),
        (
            SPHERE + "radius = 1\ntransform = { rotate = { axis = [0, 1, 0], degrees = nan } }\n",
            "objects[0].transform.rotate.degrees",
            "expected a finite number, got nan",
        ),
        (
            BOX + "transform = { matrix = [[1, 0, 0, nan], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]] }\n",
            "objects[0].transform.matrix[0]",
            "expected an array of 4 finite numbers, got [1, 0, 0, nan]",
        ),
        (SPHERE + "radius = 1e999\n", "objects[0].radius", "expected a finite number, got inf"),
    ],
)
def test_nan_and_inf(error, text, key_path, what):
    assert_error(error, text, key_path, what)


def test_integer_too_big_for_a_float_is_not_finite():
    with pytest.raises(SceneError) as info:
        parse_scene({"objects": [{"shape": "sphere", "radius": 10**400}]})
    assert str(info.value).startswith("objects[0].radius: expected a finite number, got 1000")


# -- errors: missing and unknown values ------------------------------------------


@pytest.mark.parametrize(
    ("text", "key_path"),
    [
        ("[[lights]]\nname = 'x'\n", "lights[0].type"),
        ('[[lights]]\ntype = "point"\n', "lights[0].position"),
        ('[[lights]]\ntype = "spot"\ndirection = [0, 0, -1]\ncutoff = 30\n', "lights[0].position"),
        ('[[lights]]\ntype = "spot"\nposition = [0, 0, 0]\ncutoff = 30\n', "lights[0].direction"),
        (SPOT, "lights[0].cutoff"),
        ('[[lights]]\ntype = "directional"\n', "lights[0].direction"),
        ("[[objects]]\nradius = 1\n", "objects[0].shape"),
        (SPHERE, "objects[0].radius"),
        ('[[objects]]\nshape = "cylinder"\ntop = [0, 1, 0]\nradius = 1\n', "objects[0].base"),
        ('[[objects]]\nshape = "cylinder"\nbase = [0, 0, 0]\nradius = 1\n', "objects[0].top"),
        ('[[objects]]\nshape = "cylinder"\nbase = [0, 0, 0]\ntop = [0, 1, 0]\n', "objects[0].radius"),
        ('[[objects]]\nshape = "cone"\nbase = [0, 0, 0]\nradius = 1\n', "objects[0].apex"),
        ('[[objects]]\nshape = "cone"\nbase = [0, 0, 0]\napex = [0, 1, 0]\n', "objects[0].radius"),
        ('[[objects]]\nshape = "plane"\nsize = 1\n', "objects[0].normal"),
        ('[[objects]]\nshape = "plane"\nnormal = [0, 1, 0]\n', "objects[0].size"),
        ('[[objects]]\nshape = "mesh"\n', "objects[0].file"),
        (SPHERE + "radius = 1\ntransform = { rotate = { degrees = 30 } }\n", "objects[0].transform.rotate.axis"),
        (SPHERE + "radius = 1\ntransform = { rotate = { axis = [0, 1, 0] } }\n", "objects[0].transform.rotate.degrees"),
    ],
)
def test_missing_required_key(error, text, key_path):
    assert_error(error, text, key_path, "missing required key")


@pytest.mark.parametrize(
    ("text", "key_path", "what"),
    [
        (
            '[[lights]]\ntype = "sun"\n',
            "lights[0].type",
            'expected one of "point", "spot", "directional", "ambient", got "sun"',
        ),
        (
            '[[objects]]\nshape = "torus"\n',
            "objects[0].shape",
            'expected one of "sphere", "box", "cylinder", "cone", "plane", "mesh", got "torus"',
        ),
        ('[camera]\ntype = "fisheye"\n', "camera.type", 'expected one of "perspective", "orthographic", got "fisheye"'),
        (
            SPHERE + 'radius = 1\nnormals = "phong"\n',
            "objects[0].normals",
            'expected one of "auto", "smooth", "flat", "exact", got "phong"',
        ),
        ('[[objects]]\nshape = "Sphere"\nradius = 1\n', "objects[0].shape", 'got "Sphere"'),
    ],
)
def test_unknown_type(error, text, key_path, what):
    assert_error(error, text, key_path, what)


def test_undefined_material(error):
    assert_error(
        error,
        SPHERE + 'radius = 1\nmaterial = "red"\n',
        "objects[0].material",
        "no material named 'red' (defined: none)",
    )
    assert_error(
        error,
        "[materials.red]\n" + SPHERE + 'radius = 1\nmaterial = "Red"\n',
        "objects[0].material",
        "no material named 'Red' (defined: red)",
    )


# -- errors: degenerate geometry ---------------------------------------------------


@pytest.mark.parametrize(
    ("text", "key_path", "what"),
    [
        ("[camera]\neye = [1, 2, 3]\nlook_at = [1, 2, 3]\n", "camera.look_at", "equals camera.eye"),
        (
            "[camera]\neye = [0, 5, 0]\nlook_at = [0, 0, 0]\nup = [0, 2, 0]\n",
            "camera.up",
            "parallel to the view direction",
        ),
        ("[camera]\nup = [0, 0, 0]\n", "camera.up", "parallel to the view direction (or zero)"),
        ("[camera]\nwindow = [1, 1, -1, 1]\n", "camera.window", "has zero area"),
        ("[camera]\nwindow = [-1, 1, 2, 2]\n", "camera.window", "has zero area"),
        ('[camera]\ntype = "orthographic"\nwindow = [0, 0, 0, 0]\n', "camera.window", "has zero area"),
        ('[camera]\ntype = "orthographic"\n', "camera.window", "missing required key"),
        (
            '[camera]\ntype = "orthographic"\nfov = 30\nwindow = [-1, 1, -1, 1]\n',
            "camera.fov",
            "an orthographic camera has no field of view",
        ),
        ("[camera]\nfov = 30\nwindow = [-1, 1, -1, 1]\n", "camera.fov", "give either fov or window, not both"),
        ("[camera]\nnear = 2\n", "camera.near", "only allowed with window"),
        (
            SPOT.replace("[0, 0, -1]", "[0, 0, 0]") + "cutoff = 30\n",
            "lights[0].direction",
            "expected a nonzero vector, got [0, 0, 0]",
        ),
        ('[[lights]]\ntype = "directional"\ndirection = [0, 0, 0]\n', "lights[0].direction", "nonzero"),
        ('[[objects]]\nshape = "plane"\nnormal = [0, 0, 0]\nsize = 1\n', "objects[0].normal", "nonzero"),
        (
            '[[objects]]\nshape = "cylinder"\nbase = [1, 1, 1]\ntop = [1, 1, 1]\nradius = 1\n',
            "objects[0].top",
            "equals base, so the cylinder has no axis",
        ),
        (
            '[[objects]]\nshape = "cone"\nbase = [0, 0, 0]\napex = [0, 0, 0]\nradius = 1\n',
            "objects[0].apex",
            "equals base, so the cone has no axis",
        ),
        (
            SPHERE + "radius = 1\ntransform = { rotate = { axis = [0, 0, 0], degrees = 30 } }\n",
            "objects[0].transform.rotate.axis",
            "expected a nonzero vector",
        ),
        (
            BOX + "transform = { matrix = [[1, 2, 0, 0], [2, 4, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]] }\n",
            "objects[0].transform.matrix",
            "the 3x3 part is not invertible",
        ),
        (
            BOX + "transform = { matrix = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1]] }\n",
            "objects[0].transform.matrix",
            "the last row must be [0, 0, 0, 1]",
        ),
        (
            '[[objects]]\nshape = "box"\ntransform = { translate = [1, 0, 0], matrix = [[1, 0, 0, 0], [0, 1, 0, 0], '
            "[0, 0, 1, 0], [0, 0, 0, 1]] }\n",
            "objects[0].transform.matrix",
            "cannot be combined with translate",
        ),
        (
            SPHERE + "radius = 1\ntransform = { scale = [1e-300, 1, 1e-300] }\n",
            "objects[0].transform.scale",
            "not invertible",
        ),
    ],
)
def test_degenerate(error, text, key_path, what):
    assert_error(error, text, key_path, what)


# -- errors: meshes -----------------------------------------------------------------


@pytest.mark.parametrize(
    ("file", "what"),
    [
        ("https://example.com/bunny.obj", 'expected a local file, got the URL "https://example.com/bunny.obj"'),
        ("file:///etc/passwd", "URLs are not followed"),
        ("", 'expected a path, got ""'),
        ("missing.obj", "does not exist"),
    ],
)
def test_bad_mesh_file(error, file, what):
    assert_error(error, f'[[objects]]\nshape = "mesh"\nfile = "{file}"\n', "objects[0].file", what)


def test_mesh_errors_get_the_scene_file_prefix(tmp_path, error):
    (tmp_path / "broken.obj").write_text("v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n")
    (tmp_path / "notes.txt").write_text("hello\n")
    assert_error(error, '[[objects]]\nshape = "mesh"\nfile = "broken.obj"\n', "objects[0].file", "NaN")
    assert_error(error, '[[objects]]\nshape = "mesh"\nfile = "notes.txt"\n', "objects[0].file", "is not a mesh format")


def test_exact_normals_are_for_primitives_only(tmp_path, error):
    (tmp_path / "tet.obj").write_text(TETRAHEDRON_OBJ)
    assert_error(
        error,
        '[[objects]]\nshape = "mesh"\nfile = "tet.obj"\nnormals = "exact"\n',
        "objects[0].normals",
        '"exact" is only for primitives',
    )


# -- errors: the file itself ------------------------------------------------------------


def test_invalid_toml(error):
    message, file = error("[image\nwidth = 3\n")
    assert message.startswith(f"{file}: invalid TOML: ")
    assert "line 1" in message
    message, file = error("[image]\nwidth = \n")
    assert message.startswith(f"{file}: invalid TOML: ")


def test_duplicate_key_is_invalid_toml(error):
    message, file = error("[image]\nwidth = 3\nwidth = 4\n")
    assert message.startswith(f"{file}: invalid TOML: ")


def test_missing_file(tmp_path):
    path = tmp_path / "nope.toml"
    with pytest.raises(SceneError) as info:
        load_scene(path)
    assert str(info.value) == f"{path}: cannot read scene file: No such file or directory"


def test_directory(tmp_path):
    with pytest.raises(SceneError) as info:
        load_scene(tmp_path)
    assert str(info.value) == f"{tmp_path}: cannot read scene file: Is a directory"


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() == 0, reason="root reads any file")
def test_unreadable_file(scene_file):
    path = scene_file("")
    path.chmod(0)
    try:
        with pytest.raises(SceneError) as info:
            load_scene(path)
    finally:
        path.chmod(0o600)
    assert str(info.value) == f"{path}: cannot read scene file: Permission denied"


def test_not_utf8(error):
    message, file = error("[image]\nwidth = 3 # caf\xe9\n".encode("latin-1"))
    assert message == f"{file}: cannot read scene file: not UTF-8 text (byte 0xe9 at offset 23)"


def test_binary_garbage(error):
    # A PNG signature: not UTF-8.
    message, file = error(b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR")
    assert message.startswith(f"{file}: cannot read scene file: not UTF-8 text")
    # Valid UTF-8 but control characters: not TOML.
    message, file = error(b"\x00\x01\x02\x03 garbage")
    assert message.startswith(f"{file}: invalid TOML: ")


def test_top_level_that_is_not_a_table():
    with pytest.raises(SceneError) as info:
        parse_scene([1, 2])
    assert str(info.value) == "expected a table, got [1, 2]"


def test_long_values_are_shortened_in_messages():
    with pytest.raises(SceneError) as info:
        parse_scene({"camera": {"eye": list(range(1000))}})
    assert str(info.value) == "camera.eye: expected an array of 3 numbers, got [0, 1, 2, 3, 4, 5, 6, 7, ...]"


# -- the schema, the documentation and the loader agree --------------------------------


def _documented_keys() -> dict[str, list[str]]:
    """Keys (first column, in backticks) of the tables under each heading that ends in `section`."""
    sections: dict[str, list[str]] = {}
    current = None
    for line in DOC.read_text(encoding="utf-8").splitlines():
        if line.startswith("#"):
            m = re.search(r"`([^`]+)`\s*$", line)
            current = m.group(1) if m else None
            if current is not None:
                assert current not in sections, f"two headings for {current}"
                sections[current] = []
        elif current is not None and (m := re.match(r"\|\s*`([^`]+)`\s*\|", line)):
            sections[current].append(m.group(1))
    return sections


def test_docs_list_exactly_the_schema_keys():
    documented = _documented_keys()
    assert set(documented) == set(SCHEMA)
    for section, keys in SCHEMA.items():
        assert documented[section] == list(keys), section


# Two scenes that between them use every key of every section.
FULL_SCENES = [
    """
    [image]
    width = 8
    height = 6
    samples = 2
    background = [0.1, 0.2, 0.3]
    tessellation_tolerance = 0.5
    seed = 3
    texture_filter = "nearest"

    [camera]
    type = "perspective"
    eye = [0, 0, 5]
    look_at = [0, 0, 0]
    up = [0, 1, 0]
    fov = 50

    [materials.m]
    ambient = [0.1, 0.1, 0.1]
    diffuse = [0.5, 0.5, 0.5]
    specular = [1, 1, 1]
    shininess = 20

    [[lights]]
    type = "point"
    name = "p"
    ambient = [0.1, 0.1, 0.1]
    position = [1, 1, 1]
    diffuse = [1, 1, 1]
    specular = [1, 1, 1]
    attenuation = [1, 0, 0]

    [[lights]]
    type = "spot"
    position = [0, 5, 0]
    direction = [0, -1, 0]
    cutoff = 20
    exponent = 1
    penumbra = 2
    diffuse = [1, 1, 1]
    specular = [1, 1, 1]
    attenuation = [1, 0.1, 0]

    [[lights]]
    type = "directional"
    direction = [1, -1, 0]
    diffuse = [1, 1, 1]
    specular = [1, 1, 1]

    [[lights]]
    type = "ambient"
    ambient = [0.2, 0.2, 0.2]

    [[objects]]
    shape = "sphere"
    material = "m"
    normals = "exact"
    name = "s"
    center = [0, 0, 0]
    radius = 1
    transform = { translate = [1, 0, 0], rotate = { axis = [0, 1, 0], degrees = 10 }, scale = 2 }

    [[objects]]
    shape = "box"
    center = [0, 0, 0]
    size = 1
    transform = { matrix = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]] }

    [[objects]]
    shape = "cylinder"
    base = [0, 0, 0]
    top = [0, 1, 0]
    radius = 1
    capped = true

    [[objects]]
    shape = "cone"
    base = [0, 0, 0]
    apex = [0, 1, 0]
    radius = 1
    capped = false

    [[objects]]
    shape = "plane"
    point = [0, 0, 0]
    normal = [0, 1, 0]
    size = 4

    [[objects]]
    shape = "mesh"
    file = "tet.obj"
    """,
    """
    [camera]
    type = "orthographic"
    window = [-1, 1, -1, 1]
    near = 0.5
    """,
]


def test_every_schema_key_is_accepted(tmp_path):
    import tomllib

    (tmp_path / "tet.obj").write_text(TETRAHEDRON_OBJ)
    used: dict[str, set[str]] = defaultdict(set)
    for i, text in enumerate(FULL_SCENES):
        path = tmp_path / f"full{i}.toml"
        path.write_text(text)
        load_scene(path)  # must not raise
        data = tomllib.loads(text)
        used["scene"] |= data.keys()
        for section in ("image", "camera"):
            used[section] |= data.get(section, {}).keys()
        for material in data.get("materials", {}).values():
            used["materials.*"] |= material.keys()
        for array, variant_key in (("lights", "type"), ("objects", "shape")):
            for item in data.get(array, []):
                used[array] |= item.keys() & SCHEMA[array].keys()
                used[f"{array}.{item[variant_key]}"] |= item.keys() - SCHEMA[array].keys()
                transform = item.get("transform", {})
                used["transform"] |= transform.keys()
                used["transform.rotate"] |= transform.get("rotate", {}).keys()
    for section, keys in SCHEMA.items():
        assert used[section] == set(keys), section


# -- robustness: anything a TOML file can hold gives a Scene or a SceneError --------------

_values = st.recursive(
    st.booleans()
    | st.integers(min_value=-(2**70), max_value=2**70)
    | st.floats(min_value=-1e6, max_value=1e6)
    | st.sampled_from([math.nan, math.inf, -math.inf, 0.0, 1.0, -1.0, 90.0, 180.0])
    | st.sampled_from(["point", "spot", "sphere", "mesh", "auto", "exact", "orthographic", "m", "", "a://b"]),
    lambda children: st.lists(children, max_size=5),
    max_leaves=8,
)


def _table(section: str, extra: tuple[str, ...] = ()) -> st.SearchStrategy:
    """Tables with any subset of the section's keys (and ``extra``), mostly of the wrong kind."""
    return st.fixed_dictionaries({}, optional={key: _NESTED.get(key, _values) for key in (*SCHEMA[section], *extra)})


# Sub-tables, so that transforms and rotations are exercised too.
_NESTED = {
    "transform": st.deferred(lambda: _table("transform") | _values),
    "rotate": st.deferred(lambda: _table("transform.rotate") | _values),
}


def _variant_table(array: str, variant_key: str, variants: list[str]) -> st.SearchStrategy:
    def build(kind):
        extra = (*SCHEMA[f"{array}.{kind}"], "bogus")
        return _table(array, extra).map(lambda d: {variant_key: kind, **d})

    return st.sampled_from(variants).flatmap(build)


_scenes = st.fixed_dictionaries(
    {},
    optional={
        "image": _table("image"),
        "camera": _table("camera"),
        "materials": st.dictionaries(st.sampled_from(["m", "n"]), _table("materials.*"), max_size=2),
        "lights": st.lists(_variant_table("lights", "type", ["point", "spot", "directional", "ambient"]), max_size=3),
        "objects": st.lists(
            _variant_table("objects", "shape", ["sphere", "box", "cylinder", "cone", "plane", "mesh"]), max_size=3
        ),
    },
)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_scenes)
def test_any_data_gives_a_scene_or_a_scene_error(data):
    try:
        parse_scene(data, Path("fuzz.toml"))
    except SceneError as exc:
        assert str(exc).startswith("fuzz.toml: ")


def test_not_utf8_after_a_byte_order_mark(error):
    message, file = error(b"\xef\xbb\xbf[image]\n\xff")
    assert message == f"{file}: cannot read scene file: not UTF-8 text (byte 0xff at offset 11)"


def test_the_worked_example_in_the_docs_loads(tmp_path):
    example = re.search(r"## Worked example\n\n```toml\n(.*?)```", DOC.read_text(encoding="utf-8"), re.S).group(1)
    (tmp_path / "models").mkdir()
    (tmp_path / "models" / "bunny.obj").write_text(TETRAHEDRON_OBJ)  # stands in for the bunny
    (tmp_path / "example.toml").write_text(example)
    scene = load_scene(tmp_path / "example.toml")
    assert [obj.shape.kind for obj in scene.objects] == ["sphere", "plane", "mesh"]
    assert [light.name for light in scene.lights] == ["lights[0]", "key light"]


# -- magnitudes: what float32 Embree and float64 shading can hold -----------------------


def test_numbers_beyond_the_largest_magnitude():
    with pytest.raises(SceneError) as info:
        parse_scene({"camera": {"eye": [1e13, 0, 0]}}, "x.toml")
    assert str(info.value) == (
        "x.toml: camera.eye: expected an array of 3 numbers, each of magnitude at most 1e12, "
        "got [10000000000000.0, 0, 0]"
    )
    with pytest.raises(SceneError) as info:
        parse_scene({"objects": [{"shape": "sphere", "radius": 2**70}]}, "x.toml")
    assert str(info.value) == (
        "x.toml: objects[0].radius: expected a number of magnitude at most 1e12, got 1180591620717411303424"
    )


def test_image_integers_are_64_bit_not_held_to_the_largest_magnitude():
    # docs/scene-format.md: [image] integers are exempt from the 1e12 rule (memory is
    # checked when rendering starts); beyond 64 bits they are still an error.
    image = parse_scene({"image": {"seed": 2**63 - 1, "samples": 10**13}}).image
    assert (image.seed, image.samples) == (2**63 - 1, 10**13)
    with pytest.raises(SceneError, match=r"image\.seed: expected a 64-bit integer"):
        parse_scene({"image": {"seed": 2**63}})


@pytest.mark.parametrize(
    ("obj", "reach"),
    [
        ({"shape": "sphere", "center": [1e12, 0, 0], "radius": 1e12}, "2e+12"),
        ({"shape": "sphere", "radius": 1e6, "transform": {"scale": 1e7}}, "1e+13"),
        ({"shape": "box", "size": 1e12}, "8.66e+11"),  # within: half the diagonal
    ],
)
def test_an_object_may_not_reach_beyond_the_largest_magnitude(obj, reach):
    if reach == "8.66e+11":
        parse_scene({"objects": [obj]})
        return
    with pytest.raises(SceneError) as info:
        parse_scene({"objects": [obj]}, "x.toml")
    assert str(info.value) == (
        f"x.toml: objects[0]: reaches {reach} from the origin; a scene must lie within 1e12 of it "
        "(Embree traces in float32)"
    )
