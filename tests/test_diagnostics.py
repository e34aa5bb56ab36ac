"""Warnings that explain a black, empty, flat or blown-out image, and none on a normal render."""

from __future__ import annotations

import math
import subprocess
import sys
import warnings

import numpy as np
import pytest
from conftest import SCENES, assert_finite

import raycaster
from raycaster.errors import RaycasterWarning
from raycaster.parser import parse_scene

SPHERE = {"shape": "sphere", "radius": 1.0}
WHITE = {"type": "point", "position": [3, 3, 5], "diffuse": [1, 1, 1], "specular": [1, 1, 1]}
SIZE = {"width": 64, "height": 48}


def scene(**tables):
    data = {"image": dict(SIZE), "lights": [WHITE], "objects": [SPHERE], "materials": {"m": {"diffuse": [0.7] * 3}}}
    data.update(tables)
    if data.get("materials"):
        data["objects"] = [{"material": "m", **obj} for obj in data["objects"]]
    return parse_scene(data)


def messages(s, **kwargs) -> list[str]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        frame = raycaster.render(s, **kwargs)
    assert_finite(frame.color, frame.alpha)
    assert all(issubclass(w.category, RaycasterWarning) for w in caught), [str(w.message) for w in caught]
    return [str(w.message) for w in caught]


def test_a_normal_render_gives_no_warning():
    assert messages(scene()) == []


@pytest.mark.parametrize("path", sorted(SCENES.glob("*.toml")) + sorted(SCENES.glob("*.gltf")), ids=lambda p: p.name)
def test_no_project_scene_gives_a_warning(path):
    s = raycaster.load_scene(path)
    assert messages(s, width=96) == []


def test_every_light_of_zero_intensity():
    # A point light with only its position: the documented defaults are all zero.
    msgs = messages(scene(lights=[{"type": "point", "position": [3, 3, 5]}]))
    assert len(msgs) == 1 and msgs[0].startswith("every light has zero intensity (1 light,")
    assert messages(scene(lights=[]))[0].startswith("the scene has no lights")


def test_every_light_pointing_away():
    away = {"type": "directional", "direction": [0, 0, 1], "diffuse": [1, 1, 1]}  # travels towards the camera
    spot = {"type": "spot", "position": [0, 0, 3], "direction": [0, 0, 1], "cutoff": 20, "diffuse": [1, 1, 1]}
    for light in (away, spot):
        msgs = messages(scene(lights=[light]))
        assert len(msgs) == 1 and msgs[0].startswith("no light reaches any surface in view")


def test_black_materials():
    msgs = messages(scene(materials={"m": {}}))
    assert msgs == ["every surface is black: the materials' ambient, diffuse and specular are all 0"]


def test_nothing_in_view_says_whether_the_objects_are_behind():
    behind = messages(scene(camera={"eye": [0, 0, 5], "look_at": [0, 0, 10]}))
    assert len(behind) == 1
    assert behind[0].startswith("nothing is in view: the one object is behind the camera at [0, 0, 5]")
    aside = messages(scene(camera={"eye": [0, 0, 5], "look_at": [5, 0, 5]}))
    assert len(aside) == 1 and "sees no object; the object lies within [-1, -1, -1] .. [1, 1, 1]" in aside[0]
    assert messages(scene(objects=[])) == ["the scene has no objects: the image is the background alone"]
    # In view, but edge on: a square seen exactly along its plane, through no pixel centre's ray.
    edge = messages(
        scene(
            camera={"eye": [0, 0, 5], "look_at": [0, 0, 0]},
            objects=[{"shape": "plane", "point": [0, 0, 0], "normal": [0, 1, 0], "size": 2}],
        ),
        width=64,
        height=48,  # an even number of rows: no row's centre lies in the plane y = 0
    )
    assert len(edge) == 1 and edge[0].startswith("nothing is hit, though the camera at [0, 0, 5] looking at [0, 0, 0]")


def test_camera_inside_an_object():
    msgs = messages(scene(camera={"eye": [0.2, 0.1, 0.0], "look_at": [0, 0, -1]}, objects=[{**SPHERE, "radius": 2}]))
    assert len(msgs) == 1 and msgs[0].startswith("the camera (eye [0.2, 0.1, 0]) is inside objects[0]")
    # Inside a room whose walls face inwards is not inside an object: they are front faces.
    assert messages(raycaster.load_scene(SCENES / "room.toml"), width=64) == []


def test_one_colour_throughout():
    # A plane filling the view, lit by ambient light only: every pixel the same.
    msgs = messages(
        scene(
            camera={"eye": [0, 0, 1], "look_at": [0, 0, 0]},
            lights=[{"type": "ambient", "ambient": [0.5, 0.5, 0.5]}],
            materials={"m": {"ambient": [1, 1, 1]}},
            objects=[{"shape": "plane", "normal": [0, 0, 1], "size": 10}],
        )
    )
    assert msgs == [
        "the image is one colour throughout (linear [0.5, 0.5, 0.5]): the view is filled by one evenly lit "
        "surface, or the object's outline misses every pixel centre"
    ]


def test_saturation_says_the_exposure_that_fits(tmp_path):
    bright = {**WHITE, "diffuse": [40, 40, 40]}
    s = scene(lights=[bright])
    with pytest.warns(RaycasterWarning, match=r"% of covered pixels are over 1") as caught:
        frame = raycaster.render(s)
    message = str(caught[0].message)
    share, ev = re_numbers(message)
    covered = frame.alpha > 0
    brightest = frame.color[covered].max(axis=1).astype(np.float64)
    assert share == round(100 * np.mean(brightest > 1))
    # The suggested exposure fits 99 % of the covered pixels, and is not far from the least that does.
    assert np.mean(brightest * 2.0**ev <= 1) >= 0.99
    assert np.mean(brightest * 2.0 ** (ev + 0.3) <= 1) < 0.99

    # An EXR is stored unclipped, and an exposure chosen by hand is not second-guessed.
    def file_messages(path, **kwargs):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            raycaster.render_to_file(s, path, **kwargs)
        return [str(w.message) for w in caught]

    assert file_messages(tmp_path / "s.exr") == []
    assert file_messages(tmp_path / "s.png", exposure=-2.0) == []
    assert len(file_messages(tmp_path / "s.png")) == 1


def re_numbers(message: str) -> tuple[int, float]:
    import re

    m = re.fullmatch(r"(\d+)% of covered pixels are over 1 \(white in the PNG\); --exposure (-?[\d.]+) would fit them",
                     message)  # fmt: skip
    assert m, message
    return int(m.group(1)), float(m.group(2))


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "raycaster.cli", *args], capture_output=True, text=True, timeout=300)


def test_the_cli_prints_each_warning_as_one_line_and_exits_0(tmp_path):
    path = tmp_path / "dark.toml"
    path.write_text('[[lights]]\ntype = "point"\nposition = [3, 3, 3]\n[[objects]]\nshape = "sphere"\nradius = 1\n')
    for out in (tmp_path / "d.png", tmp_path / "d.exr"):
        proc = run("render", str(path), "-o", str(out), "--width", "64", "-q")
        assert proc.returncode == 0 and out.is_file()
        assert proc.stderr.startswith("warning: every light has zero intensity") and proc.stderr.count("\n") == 1
    bright = tmp_path / "bright.toml"
    bright.write_text(
        '[[lights]]\ntype = "point"\nposition = [3, 3, 5]\ndiffuse = [40, 40, 40]\n'
        '[materials.m]\ndiffuse = [0.7, 0.7, 0.7]\n[[objects]]\nshape = "sphere"\nradius = 1\nmaterial = "m"\n'
    )
    png = run("render", str(bright), "-o", str(tmp_path / "b.png"), "--width", "64", "-q")
    assert png.returncode == 0 and png.stderr.startswith("warning: ") and "--exposure -" in png.stderr
    # Stored unclipped (EXR), or exposed by hand: no saturation warning.
    assert run("render", str(bright), "-o", str(tmp_path / "b.exr"), "--width", "64", "-q").stderr == ""
    exposed = run("render", str(bright), "-o", str(tmp_path / "c.png"), "--width", "64", "-q", "--exposure", "-2")
    assert exposed.returncode == 0 and exposed.stderr == ""
    # A normal scene prints no warning.
    normal = run("render", str(SCENES / "lecture.toml"), "-o", str(tmp_path / "l.png"), "--width", "64", "-q")
    assert normal.returncode == 0 and normal.stderr == ""


def test_the_saturation_histogram_quantile_is_exact_to_its_bin():
    from raycaster.diagnostics import ImageStats
    from raycaster.film import Frame

    values = np.geomspace(0.01, 100.0, 1000, dtype=np.float32)  # log-uniform brightness
    frame = Frame.allocate(1, values.size)
    for name in ("ambient", "diffuse", "specular", "normal"):
        getattr(frame, name)[:] = 0
    frame.color[0] = values[:, None]
    frame.alpha[:] = 1
    stats = ImageStats()
    stats.add(frame)
    ev = stats.fitting_exposure()
    # The 99th percentile of a log-uniform spread over 4 decades: 10 ** (-2 + 4 * 0.99).
    target = -math.log2(10 ** (-2 + 4 * 0.99))
    assert target - 0.2 <= ev <= target
