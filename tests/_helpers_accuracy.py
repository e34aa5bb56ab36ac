"""Scenes and checks shared by test_accuracy.py and test_stability.py."""

from __future__ import annotations

import numpy as np

import raycaster
from raycaster import Camera, ImageSettings, Light, Material, Scene, SceneObject, Sphere
from raycaster.reference import Accuracy, compare, render_reference

#: The targets of issue 3 (docs/accuracy.md), on pixels hit in both renders and
#: more than 2 pixels from an outline; mismatches over all pixels.
MAE_MAX = 1e-3
P999_MAX = 1e-2
MISMATCH_MAX = 0.005
DEPTH_REL_MAX = 1e-4

#: Where the default settings land on the project's scenes (docs/accuracy.md's
#: table): float32 rounding of the output and of the rays, a few units in the
#: last place of values near 1 (2^-23 = 1.2e-7). Ten times the largest measured
#: value of each, so that a regression far inside the targets above still fails.
FLOAT32_MAE_MAX = 10 * 2.6e-8
FLOAT32_P999_MAX = 10 * 6.0e-7
FLOAT32_DEPTH_REL_MAX = 10 * 4.1e-7


def accuracy(scene: Scene, width: int, height: int, samples: int = 1, **prepare_options) -> tuple[Accuracy, object]:
    """Render ``scene`` and its analytic reference at the same rays; compare them."""
    prep = raycaster.prepare(scene, width, height, **prepare_options)
    frame = raycaster.render(scene, width, height, samples, prepared=prep)
    ref, labels = render_reference(scene, width, height, samples)
    return compare(frame, ref, labels), prep


def assert_targets(acc: Accuracy, what: str = "") -> None:
    """Each target on its own, so a failure says which one and by how much."""
    assert acc.compared > 0, f"{what}: no pixels to compare"
    assert acc.mae < MAE_MAX, f"{what}: {acc}"
    assert acc.p999 < P999_MAX, f"{what}: {acc}"
    assert acc.mismatch <= MISMATCH_MAX, f"{what}: {acc}"
    assert acc.depth_rel < DEPTH_REL_MAX, f"{what}: {acc}"


def assert_float32_level(acc: Accuracy, what: str = "") -> None:
    """The default settings' error: float32 rounding, well inside the targets (:data:`FLOAT32_MAE_MAX`)."""
    assert acc.mae < FLOAT32_MAE_MAX, f"{what}: {acc}"
    assert acc.p999 < FLOAT32_P999_MAX, f"{what}: {acc}"
    assert acc.depth_rel < FLOAT32_DEPTH_REL_MAX, f"{what}: {acc}"


def lit_sphere_scene(
    eye=(0.0, 0.0, 5.0), *, radius: float = 1.0, shininess: float = 50.0, normals: str = "auto", **image
) -> Scene:
    """A unit sphere at the origin, a point light beside the eye, ambient, diffuse and specular."""
    eye = np.asarray(eye, dtype=np.float64)
    return Scene(
        image=ImageSettings(**image),
        camera=Camera(eye=eye, look_at=(0.0, 0.0, 0.0), fov_deg=40.0),
        materials={
            "m": Material(ambient=(0.1, 0.1, 0.1), diffuse=(0.7, 0.5, 0.3), specular=(0.6, 0.6, 0.6),
                          shininess=shininess, name="m"),
        },
        lights=[Light("point", position=eye + np.array([2.0, 3.0, 0.0]), ambient=(0.2, 0.2, 0.2), diffuse=(1, 1, 1),
                      specular=(1, 1, 1))],
        objects=[SceneObject(Sphere(radius=radius), material="m", normals=normals)],
    )  # fmt: skip


def translated(scene: Scene, offset) -> Scene:
    """``scene`` with camera, lights and objects all moved by ``offset`` (3,)."""
    return scene.translated(offset)
