"""Image diffs: renders of scenes/ against the reviewed reference EXRs in tests/references.

Origin of the references: rendered by ``python tests/make_references.py`` (see
tests/references/MANIFEST.md for the commit of each), inspected by eye, and for
the primitive-only scenes checked against the analytic renderer
(raycaster.reference) by the last test below. A failing test never rewrites them: it writes the
render, the reference and their difference to tests/artifacts/images/<scene>/.

Thresholds, in idiff's terms: a pixel fails over 1e-5 in any channel (about 80
units in the last place of float32 at 1.0; renders on the reference machine
differ from the references by at most 8e-7), at most 0.02% of pixels may fail,
and none may exceed idiff's hardfail 0.012. That leaves room for float rounding
that differs between numpy builds and CPUs (fused multiply-adds, for one), not
for a changed picture. Depth, inf on a miss, is compared apart: the same misses,
and a relative error under 1e-5 elsewhere, with the same 0.02% allowance.

One kind of pixel is excused first: a ray exactly through an edge shared by two
triangles meets both at the same point, and which of the two Embree names
depends on its traversal order and on the CPU kernel it dispatches to (an AVX2
machine of this project's kind names the other wall along room.toml's corner,
whose diagonal runs through a line of pixel centres, than the machine the
reference was made on). A failing pixel is excused only if its ray, met again in
float64 here (Moller-Trumbore on the world-space triangle the render names),
passes within :data:`EDGE` of one of that triangle's edges, and at most
:data:`MAX_EDGE_TIES` of a scene's pixels may be.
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
    "normal": ("N.X", "N.Y", "N.Z"),
}
#: A channel differing by more than this fails the pixel (see above).
FAIL = 1e-5
#: idiff's default: the share of pixels, in percent, that may fail.
FAIL_PERCENT = 0.02
SCENE_NAMES = sorted(p.stem for p in SCENES.glob("*.toml"))
#: A ray this close to an edge of its triangle, in float64 barycentrics, is an edge tie.
EDGE = 1e-5
#: The most pixels of a scene, as a share, that may be excused as edge ties.
MAX_EDGE_TIES = 0.005


def edge_ties(scene, width: int, height: int, candidates: np.ndarray) -> np.ndarray:
    """Which ``candidates`` pixels' rays meet the triangle the render names within :data:`EDGE` of an edge."""
    prep = raycaster.prepare(scene, width, height)
    ties = np.zeros_like(candidates)
    for row, col in zip(*np.nonzero(candidates), strict=True):
        origin, direction = scene.camera.pixel_ray(row, col, width, height)
        hit = raycaster.shade_ray(scene, origin, direction, prepared=prep)
        if not hit.hit:
            continue
        m = scene.objects[hit.object].transform
        p0, p1, p2 = prep.vertices[prep.faces[prep.offsets[hit.object] + hit.triangle]] @ m[:3, :3].T + m[:3, 3]
        o = np.asarray(origin, np.float64)
        d = np.asarray(direction, np.float64)
        e1, e2 = p1 - p0, p2 - p0
        h = np.cross(d, e2)
        det = e1 @ h
        if det == 0.0:
            continue
        s_ = o - p0
        u = (s_ @ h) / det
        v = (d @ np.cross(s_, e1)) / det
        ties[row, col] = min(u, v, 1.0 - u - v) <= EDGE
    return ties


def test_every_scene_has_a_reference():
    missing = [n for n in SCENE_NAMES if not (REFS / f"{n}.exr").is_file()]
    assert not missing, f"no reference for {missing}: run python tests/make_references.py {' '.join(missing)}"


def save_failure(name: str, frame, over_nothing: np.ndarray, ref_path: Path) -> Path:
    """The render, the reference and ``|beauty - reference|``, both beauties premultiplied over nothing."""
    folder = ARTIFACTS / name
    folder.mkdir(parents=True, exist_ok=True)
    raycaster.write_image(frame, folder / "img.exr")
    ref = read_image(ref_path)
    raycaster.write_image(frame, folder / "img.png")
    diff = over_nothing - ref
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
    # The EXR's R, G, B are the beauty over nothing (premultiplied, no background:
    # docs/design.md, "Output"); Frame.color has the background where coverage is short.
    bg = np.asarray(scene.image.background, np.float32)
    over_nothing = frame.color - (np.float32(1) - frame.alpha[..., None]) * bg
    images = {}
    for label, chans in CHANNELS.items():
        ref = read_image(ref_path, chans)
        img = {"beauty": over_nothing, "alpha": frame.alpha[..., None]}.get(label)
        if img is None:
            img = getattr(frame, label)
        assert_finite(img, ref)
        images[label] = (ref, img)
    # The edge ties (module docstring), found among the pixels that fail, then
    # compared as equal to the reference.
    failing = np.zeros((h, w), bool)
    for ref, img in images.values():
        failing |= (np.abs(img.astype(np.float64) - ref) > FAIL).any(axis=-1)
    ties = edge_ties(scene, w, h, failing) if failing.mean() * 100 > FAIL_PERCENT else np.zeros_like(failing)
    assert ties.mean() <= MAX_EDGE_TIES, f"{int(ties.sum())} edge-tie pixels, over {MAX_EDGE_TIES:.1%}"
    for label, (ref, img) in images.items():
        img = np.where(ties[..., None], ref, img)
        result = compare_arrays(ref, img, fail=FAIL, fail_percent=FAIL_PERCENT)
        if not result.passed:
            failures.append(f"{label}: {result.summary()}")
    ref_z = read_image(ref_path, ("Z",))[..., 0]
    assert not np.isnan(ref_z).any() and not np.isnan(frame.depth).any()
    miss = np.isinf(ref_z)
    assert (ref_z[miss] == np.inf).all() and (ref_z[~miss] > 0).all()  # +inf only, and only on a miss
    with np.errstate(invalid="ignore"):  # inf - inf where both miss; masked out below
        rel = np.abs(frame.depth - ref_z) / ref_z
    bad = ((miss != np.isinf(frame.depth)) | (~miss & ~(rel <= FAIL))) & ~ties
    if bad.mean() * 100 > FAIL_PERCENT:
        failures.append(f"depth: {int(bad.sum())} pixels differ (misses, or relative error over {FAIL})")
    if failures:
        folder = save_failure(name, frame, over_nothing, ref_path)
        pytest.fail(f"{name} differs from its reference (artifacts in {folder}):\n" + "\n".join(failures))


def _primitives_only(scene) -> bool:
    from raycaster.shapes import Mesh

    return all(not isinstance(obj.shape, Mesh) for obj in scene.objects)


@pytest.mark.parametrize(
    "name",
    [
        n
        for n in SCENE_NAMES
        if (REFS / f"{n}.exr").is_file() and _primitives_only(raycaster.load_scene(SCENES / f"{n}.toml"))
    ],
)
def test_reference_of_a_primitive_scene_matches_the_analytic_renderer(name):
    """The committed references of primitive-only scenes against an independent
    renderer (raycaster.reference: closed-form intersections in float64, no Embree,
    no tessellation), with the accuracy targets of tests/test_accuracy.py. A
    reference regenerated from a broken renderer would fail here, whatever the
    renderer-against-reference test above says."""
    from _helpers_accuracy import assert_targets

    from raycaster.reference import compare, render_reference

    scene = raycaster.load_scene(SCENES / f"{name}.toml")
    w, h = reference_size(scene)
    path = REFS / f"{name}.exr"
    passes = {label: read_image(path, chans) for label, chans in CHANNELS.items()}
    # The analytic frame's colour has the background; put it back under the stored
    # R, G, B (premultiplied over nothing), as a compositor would.
    bg = np.asarray(scene.image.background, np.float32)
    color = passes["beauty"] + (np.float32(1) - passes["alpha"]) * bg
    stored = raycaster.Frame(
        color=color, alpha=passes["alpha"][..., 0], depth=read_image(path, ("Z",))[..., 0],
        normal=passes["normal"], ambient=passes["ambient"], diffuse=passes["diffuse"], specular=passes["specular"],
    )  # fmt: skip
    assert stored.color.shape == (h, w, 3)
    exact, labels = render_reference(scene, w, h, scene.image.samples)
    assert_targets(compare(stored, exact, labels), f"{name}.exr")
