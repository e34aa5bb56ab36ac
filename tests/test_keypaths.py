"""Key paths and scenes re-made with values written in (raycaster.edits).

The expected scene of an edit is the file with the value written into its text
by hand (a string replacement here, not the module's own writer), parsed afresh.
"""

from __future__ import annotations

import numpy as np
import pytest

from raycaster import SceneError, load_scene, render
from raycaster.edits import SceneDocument, format_key, parse_key, parse_values
from raycaster.film import PASS_REGISTRY
from raycaster.geometry import prepare, scene_cache

LECTURE = "scenes/lecture.toml"


@pytest.mark.parametrize(
    "key, parts",
    [
        ("camera.eye", ("camera", "eye")),
        ("lights[0].position", ("lights", 0, "position")),
        ('materials."my red".diffuse', ("materials", "my red", "diffuse")),
        ("objects[2].transform.rotate.degrees", ("objects", 2, "transform", "rotate", "degrees")),
    ],
)
def test_key_paths_round_trip(key, parts):
    assert parse_key(key) == parts
    assert format_key(parts) == key


@pytest.mark.parametrize("bad", ["", "lights[x]", "a..b", "camera.eye=3", "lights[0]position"])
def test_malformed_key_paths_are_refused(bad):
    with pytest.raises(SceneError, match="not a key path"):
        parse_key(bad)


def test_values_forms():
    assert parse_values("[1, 5, 20, 50]") == [1, 5, 20, 50]
    assert parse_values("[[3, 4, 5], [-3, 4, 5]]") == [[3, 4, 5], [-3, 4, 5]]
    # numpy's linspace: COUNT numbers from START to STOP inclusive.
    assert parse_values("1:2:5") == [1.0, 1.25, 1.5, 1.75, 2.0]
    for bad in ["[]", "5", "1:2:0", "1:x:3", "[1, "]:
        with pytest.raises(SceneError, match="--sweep"):
            parse_values(bad)


def test_edited_scene_equals_the_file_with_the_value_written_in(tmp_path):
    text = open(LECTURE).read()
    doc = SceneDocument.from_file(LECTURE)
    name = "shiny_5"
    old = doc.get(f"materials.{name}.shininess")
    edited = doc.scene({f"materials.{name}.shininess": 77})
    # The same edit made in the text of the file.
    lines = text.splitlines()
    header = lines.index(f"[materials.{name}]")
    for i in range(header + 1, len(lines)):
        if lines[i].split("=")[0].strip() == "shininess":
            assert float(lines[i].split("=")[1].split("#")[0]) == old
            lines[i] = "shininess = 77"
            break
    else:
        pytest.fail("no shininess line under the material")
    file = tmp_path / "lecture.toml"
    file.write_text("\n".join(lines) + "\n")
    expected = render(load_scene(file))
    got = render(edited)
    for name in (p.field for p in PASS_REGISTRY):
        # Depth is +inf where nothing is hit (its documented background); no pass has a NaN.
        assert not np.isnan(getattr(expected, name)).any()
        assert np.isfinite(expected.color).all()
        assert np.array_equal(getattr(got, name), getattr(expected, name)), name


@pytest.mark.parametrize("file", ["scenes/mesh.toml", LECTURE])
def test_a_light_or_material_edit_rebuilds_nothing(file):
    doc = SceneDocument.from_file(file)
    render(doc.scene())
    before = dict(scene_cache(doc._last).counts)
    render(
        doc.scene(
            {"lights[0].position": [2, 7, 4], "materials.shiny_5.shininess": 9}
            if file == LECTURE
            else {"lights[0].position": [2, 7, 4]}
        )
    )
    after = dict(scene_cache(doc._last).counts)
    # Primitives (the lecture's spheres) are re-parsed as new objects: their
    # parameters, not their identity, find the tessellation.
    assert after == before


def test_a_camera_edit_rebuilds_no_bvh():
    doc = SceneDocument.from_file("scenes/mesh.toml")
    render(doc.scene())
    before = dict(scene_cache(doc._last).counts)
    render(doc.scene({"lights[0].position": [2, 7, 4], "camera.eye": [3, 4, 6]}))
    after = dict(scene_cache(doc._last).counts)
    assert after["tessellate"] == before["tessellate"]
    from raycaster.accel.embree import EmbreeAccelerator

    if isinstance(prepare(doc._last).accel, EmbreeAccelerator):
        # Embree's C API backend places each shape's BVH by an instance: a camera
        # move recommits only the top level.
        assert after["bvh"] == before["bvh"]
    else:
        # The embreex fallback (no numba) holds one BVH in the eye's frame
        # (docs/design.md), so a camera move rebuilds it, once.
        assert after["bvh"] == before["bvh"] + 1


def test_structure_errors_name_the_file_and_key():
    doc = SceneDocument.from_file(LECTURE)
    cases = {
        "materials.nope.shininess": "materials.nope: not in the file",
        "lights[9].position": "lights[9]: no such entry",
        "camera.eyes": "camera.eyes: unknown key",
        "image.width": "image.width: expected an integer > 0",
    }
    for key, message in cases.items():
        with pytest.raises(SceneError, match=f"^{LECTURE}: " + message.replace("[", r"\[").replace("]", r"\]")):
            doc.scene({key: -1})
