"""Image diffs: renders of scenes/ against the reviewed reference EXRs in tests/references.

Origin of the references: rendered by ``python tests/make_references.py`` (see
tests/references/MANIFEST.md for the commit of each), inspected by eye, and for
the primitive scenes cross-checked against the analytic renderer in
tests/test_accuracy.py. A failing test never rewrites them: it writes the
render, the reference and their difference to tests/artifacts/images/<scene>/.

Thresholds are idiff's (OIIO's test suite): a pixel fails over 0.004 in any
channel; at most 0.02% of pixels may fail; none may exceed 0.012. That leaves
room only for float rounding that differs between numpy builds and CPUs.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT, SCENES, assert_finite
from make_references import reference_size

import raycaster
from raycaster.imagediff import compare_arrays, read_image

REFS = ROOT / "tests" / "references"
ARTIFACTS = ROOT / "tests" / "artifacts" / "images"
CHANNELS = {
    "beauty": ("R", "G", "B"),
    "ambient": ("ambient.R", "ambient.G", "ambient.B"),
    "diffuse": ("diffuse.R", "diffuse.G", "diffuse.B"),
    "specular": ("specular.R", "specular.G", "specular.B"),
    "alpha": ("A",),
}
SCENE_NAMES = sorted(p.stem for p in SCENES.glob("*.toml"))


def test_every_scene_has_a_reference():
    missing = [n for n in SCENE_NAMES if not (REFS / f"{n}.exr").is_file()]
    assert not missing, f"no reference for {missing}: run python tests/make_references.py {' '.join(missing)}"


def save_failure(name: str, frame, ref_path: Path) -> Path:
    folder = ARTIFACTS / name
    folder.mkdir(parents=True, exist_ok=True)
    raycaster.write_image(frame, folder / "img.exr")
    ref = read_image(ref_path)
    raycaster.write_image(frame, folder / "img.png")
    diff = frame.color - ref
    diff_frame = raycaster.Frame.empty(*frame.alpha.shape, np.zeros(3))
    diff_frame.color = np.abs(diff).astype(np.float32)
    raycaster.write_image(diff_frame, folder / "diff.exr")
    (folder / "ref.exr").write_bytes(ref_path.read_bytes())
    return folder


@pytest.mark.parametrize("name", [n for n in SCENE_NAMES if (REFS / f"{n}.exr").is_file()])
def test_scene_matches_reference(name):
    scene = raycaster.load_scene(SCENES / f"{name}.toml")
    w, h = reference_size(scene)
    frame = raycaster.render(scene, w, h, threads=2)
    ref_path = REFS / f"{name}.exr"
    failures = []
    for label, chans in CHANNELS.items():
        ref = read_image(ref_path, chans)
        img = {"beauty": frame.color, "alpha": frame.alpha[..., None]}.get(label)
        if img is None:
            img = getattr(frame, label)
        assert_finite(img, ref)
        result = compare_arrays(ref, img)
        if not result.passed:
            failures.append(f"{label}: {result.summary()}")
    if failures:
        folder = save_failure(name, frame, ref_path)
        pytest.fail(f"{name} differs from its reference (artifacts in {folder}):\n" + "\n".join(failures))
