"""The fast paths give the answers of the plain ones.

Each optimisation of the render path is checked against the code it replaces:
the compiled kernels (raycaster.kernels_numba) against the numpy code they
transcribe, the fused band loop against trace + shade_surface + film, the
streamed EXR against the in-memory one, a reused PreparedScene against a fresh
one. Tolerances: the kernels compute in float64 like the numpy code, so passes
(float32 in the Frame) agree to float32 rounding, 1e-6 here.
"""

from __future__ import annotations

import copy
import sys
import threading
import time

import numpy as np
import pytest
from conftest import PASSES, SCENES, assert_finite, assert_same_frame, assert_valid_frame

import raycaster
from raycaster import Camera, Cone, Cylinder, Material, Scene, SceneObject, Sphere, integrator, kernels, schedule
from raycaster.film import FRAME_CHANNELS
from raycaster.options import RenderOptions

#: Scenes that cover every light type, both cameras, curved primitives (refined,
#: unfused path), a mesh (fused path) and texture maps (the staged path with UVs).
SCENE_NAMES = [
    "lecture", "mesh", "spotlight", "colored-lights", "directional", "orthographic", "spot-penumbra", "textured"
]  # fmt: skip
needs_numba = pytest.mark.skipif(kernels.get() is None, reason="numba is not installed (or RAYCASTER_NUMBA=0)")


#: Many bands, so that a 2-thread render really runs two (conftest.many_bands).
pytestmark = pytest.mark.usefixtures("many_bands")


def load(name: str):
    path = SCENES / f"{name}.toml"
    if not path.is_file():
        pytest.skip(f"{path} is absent")
    return raycaster.load_scene(path)


def assert_frames_close(a, b, atol=1e-6):
    assert_valid_frame(a)
    assert_valid_frame(b)
    for name in PASSES:
        x, y = getattr(a, name), getattr(b, name)
        assert x.shape == y.shape, name
        finite = np.isfinite(x)
        np.testing.assert_array_equal(finite, np.isfinite(y), err_msg=name)
        np.testing.assert_allclose(x[finite], y[finite], atol=atol, rtol=1e-6, err_msg=name)


@needs_numba
@pytest.mark.parametrize("samples", [1, 4])
@pytest.mark.parametrize("name", SCENE_NAMES)
def test_compiled_kernels_match_numpy(name, samples, monkeypatch):
    scene = load(name)
    fast = raycaster.render(scene, 96, 64, samples, threads=2)
    monkeypatch.setenv("RAYCASTER_NUMBA", "0")
    assert kernels.get() is None
    plain = raycaster.render(scene, 96, 64, samples, threads=2)
    assert_frames_close(fast, plain)


@needs_numba
@pytest.mark.parametrize("samples", [1, 3])
@pytest.mark.parametrize(
    "name", ["mesh", "spotlight", "orthographic", "colored-lights", "directional", "spot-penumbra", "lecture"]
)
def test_fused_band_loop_matches_trace_and_shade_surface(name, samples):
    scene = load(name)
    # Curved primitive parts (the lecture's spheres) are refined inside the
    # fused loops too (kernels_numba.refine_lane), as in the unfused ones.
    assert integrator._context(raycaster.prepare(scene, 80, 60)).fused
    fused = raycaster.render(scene, 80, 60, samples, 1)
    # Force trace + shade_surface + film on the same triangles.
    unfused_options = RenderOptions(fuse=False)
    assert not integrator._context(raycaster.prepare(scene, 80, 60, options=unfused_options)).fused
    unfused = raycaster.render(scene, 80, 60, samples, 1, options=unfused_options)
    # The same arithmetic in the same order, only in other loops: equal to the bit.
    assert_same_frame(fused, unfused)


@needs_numba
def test_surface_and_shade_kernels_match_numpy_lane_for_lane(monkeypatch):
    scene = load("spotlight")
    prep = raycaster.prepare(scene, 64, 48)
    rows, cols = np.divmod(np.arange(64 * 48), 64)
    o, d = scene.camera.generate_rays(rows + 0.5, cols + 0.5, 64, 48, relative=True)
    fast = integrator.trace(prep, o, d)
    fast_terms = integrator.shade_surface(prep, fast, d)[:3]
    monkeypatch.setenv("RAYCASTER_NUMBA", "0")
    plain = integrator.trace(prep, o, d)
    plain_terms = integrator.shade_surface(prep, plain, d)[:3]
    np.testing.assert_array_equal(fast.lanes, plain.lanes)
    assert fast.lanes.size > 100
    for field in ("t", "point", "normal", "geometric_normal"):
        np.testing.assert_allclose(getattr(fast, field), getattr(plain, field), atol=1e-12, err_msg=field)
    for field in ("obj", "triangle", "material"):
        np.testing.assert_array_equal(getattr(fast, field), getattr(plain, field), err_msg=field)
    for a, b in zip(fast_terms, plain_terms, strict=True):
        np.testing.assert_allclose(a, b, atol=1e-12)


@needs_numba  # without numba, _band_rays is generate_rays itself
@pytest.mark.parametrize("samples", [1, 3])
@pytest.mark.parametrize("name", ["lecture", "orthographic"])
def test_float32_rays_are_the_float64_camera_rays_rounded(name, samples):
    """The renderer's float32 rays (compiled or numpy) are Camera.generate_rays rounded once, bit for bit."""
    scene = load(name)
    width, height = 333, 97
    prep = raycaster.prepare(scene, width, height)
    ctx = integrator._context(prep)
    o32, d32, _, _ = integrator._band_rays(prep, 3, 90, samples, 7, ctx, cull=False)
    rows, cols = integrator.pixel_samples(3, 90, width, samples, 7)
    o, d = scene.camera.generate_rays(rows, cols, width, height, relative=True)
    assert o32.dtype == d32.dtype == np.float32
    np.testing.assert_array_equal(d32, d.astype(np.float32))
    np.testing.assert_array_equal(o32, o.astype(np.float32))
    # With the cull, the rays of the pixels kept are the same rays, bit for bit.
    oc, dc, first, last = integrator._band_rays(prep, 3, 90, samples, 7, ctx)
    keep = np.concatenate([
        np.arange((i * width + start) * samples, (i * width + stop) * samples)
        for i, (start, stop) in enumerate(zip(first, last, strict=True))
    ])  # fmt: skip
    assert 0 < keep.size < rows.size  # both scenes have background around their spheres
    np.testing.assert_array_equal(dc, d32[keep])
    np.testing.assert_array_equal(oc, o32[keep])


@pytest.mark.parametrize("name", ["mesh", "lecture"])
def test_shade_ray_matches_the_rendered_pixel(name):
    scene = load(name)
    w, h = 64, 40
    prep = raycaster.prepare(scene, w, h)
    frame = raycaster.render(scene, w, h, 1, 2, prepared=prep)
    checked = 0
    for row, col in [(h // 2, w // 2), (h // 3, w // 4), (2 * h // 3, 3 * w // 5), (1, 1)]:
        o, d = scene.camera.pixel_ray(row, col, w, h)
        hit = raycaster.shade_ray(scene, o, d, prepared=prep)
        if hit.hit:
            checked += 1
            assert_finite(hit.color, hit.diffuse, frame.color[row, col], frame.diffuse[row, col])
            np.testing.assert_allclose(hit.color, frame.color[row, col], atol=2e-5)
            np.testing.assert_allclose(hit.diffuse, frame.diffuse[row, col], atol=2e-5)
        else:
            assert frame.alpha[row, col] == 0
    assert checked


def test_threads_do_not_change_a_bit():
    scene = load("mesh")
    one = raycaster.render(scene, 90, 70, 2, threads=1)
    two = raycaster.render(scene, 90, 70, 2, threads=2)
    assert (one.metadata["raycaster:threads"], two.metadata["raycaster:threads"]) == (1, 2)
    assert_same_frame(one, two)


def test_a_second_render_rebuilds_nothing_and_gives_the_same_frame():
    from raycaster.geometry import choose_backend, scene_cache

    scene = load("mesh")
    first = raycaster.render(scene, 72, 48, 1, 2)
    built = dict(scene_cache(scene).counts)
    # One BVH per shape under instances, one for the whole flattened scene on embreex.
    per_shape = choose_backend(RenderOptions()) == "embree"
    assert built["bvh"] == (len(scene.objects) if per_shape else 1)
    assert built["tessellate"] == len(scene.objects)
    again = raycaster.render(scene, 72, 48, 1, 2)
    assert dict(scene_cache(scene).counts) == built
    assert_same_frame(first, again)


@pytest.mark.parametrize(("name", "samples"), [("lecture", 1), ("mesh", 3)])  # unfused and fused bands
@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.parametrize("chunk_rows", [2, 5, 64])
def test_streamed_exr_equals_in_memory_exr(tmp_path, threads, name, samples, chunk_rows, monkeypatch):
    import OpenImageIO as oiio

    # Small bands (3 rows) so that the stream really is many bands. Chunks of 2
    # rows: each band goes to OpenEXR by itself; of 5: 3 rows at a time (the next
    # band does not fit); of 64: the whole image at the end.
    monkeypatch.setattr(sys.modules["raycaster.film"], "CHUNK_ROWS", chunk_rows)
    scene = load(name)
    began = time.perf_counter()
    streamed = schedule.render_to_file(
        scene, tmp_path / "s.exr", 100, 37, samples, threads, options=RenderOptions(band_pixels=300)
    )
    elapsed = time.perf_counter() - began
    frame = raycaster.render(scene, 100, 37, samples, threads)
    raycaster.write_image(frame, tmp_path / "m.exr")
    a, b = oiio.ImageInput.open(str(streamed)), oiio.ImageInput.open(str(tmp_path / "m.exr"))
    try:
        sa, sb = a.spec(), b.spec()
        assert sa.channelnames == sb.channelnames
        assert (sa.format, sa.alpha_channel, sa.z_channel) == (sb.format, sb.alpha_channel, sb.z_channel)
        # The same header but for the clocks. The render's seconds were written
        # into the streamed header after the pixels: a float between 0 and the
        # time the call took, and the header still reads whole.
        clocks = ("DateTime", "raycaster:render_seconds")
        header = {x.name: x.value for x in sb.extra_attribs if x.name not in clocks}
        assert {x.name: x.value for x in sa.extra_attribs if x.name not in clocks} == header
        seconds = sa.getattribute("raycaster:render_seconds")
        assert isinstance(seconds, float) and 0 < seconds <= elapsed
        assert "worldToCamera" in header and "worldToScreen" in header
        np.testing.assert_array_equal(a.read_image(oiio.FLOAT), b.read_image(oiio.FLOAT))
    finally:
        a.close()
        b.close()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.exr", "s.exr"]


def test_cancelled_stream_leaves_no_file(tmp_path, monkeypatch):
    scene = load("lecture")
    cancel = threading.Event()

    def progress(done, total):
        cancel.set()  # as the CLI's Ctrl-C handler would, after the first band

    with pytest.raises(KeyboardInterrupt):
        schedule.render_to_file(
            scene, tmp_path / "x.exr", 80, 40, 1, 2, options=RenderOptions(band_pixels=200), progress=progress,
            cancel=cancel,
        )  # fmt: skip
    assert list(tmp_path.iterdir()) == []


def test_png_through_render_to_file_equals_write_image(tmp_path):
    import OpenImageIO as oiio

    scene = load("lecture")
    schedule.render_to_file(scene, tmp_path / "a.png", 60, 30, 1, 1)
    raycaster.write_image(raycaster.render(scene, 60, 30, 1, 1), tmp_path / "b.png")
    a = oiio.ImageBuf(str(tmp_path / "a.png")).get_pixels(oiio.UINT8)
    b = oiio.ImageBuf(str(tmp_path / "b.png")).get_pixels(oiio.UINT8)
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("value", ["0", "false", "False", "OFF", " no "])
def test_numba_switch_reads_any_spelling_of_off(value, monkeypatch):
    # RAYCASTER_NUMBA=False (or OFF) used to leave the compiled path on.
    monkeypatch.setenv("RAYCASTER_NUMBA", value)
    assert not kernels.enabled()
    assert kernels.get() is None


@needs_numba
def test_integral_shininess_by_squaring_matches_pow():
    """The compiled loops raise phong to an integral shininess by repeated squaring;
    libm's pow (numpy's ``**``) is the independent answer, to 1e-13 relative."""
    power = kernels.get()._power
    rng = np.random.default_rng(5)
    xs = np.concatenate([rng.random(200), 1.0 - rng.random(50) * 1e-6, [1.0, 0.5, 1e-3]])
    for n in [0, 1, 2, 3, 5, 30, 64, 100, 333, 1000, 1024]:
        # Squaring's error bound: about n ulps (each squaring at most doubles the
        # error so far and adds half an ulp); pow is within an ulp. Allow twice that.
        bound = 2.0 * max(n, 1) * np.finfo(float).eps
        for x in xs:
            want = float(x) ** n
            got = power(float(x), float(n), n)
            assert abs(got - want) <= bound * want + 1e-300, (x, n, got, want)
    # -1: not integral (or too large), so pow itself.
    assert power(0.7, 2.5, -1) == 0.7**2.5


def test_specular_power_codes():
    scene = load("lecture")
    prep = raycaster.prepare(scene, 8, 4)
    prep.alpha = np.array([0.0, 30.0, 2.5, 1024.0, 1025.0, 40.0])
    prep.rho_s = np.array([[1.0, 0, 0]] * 5 + [[0.0, 0, 0]])
    np.testing.assert_array_equal(integrator.specular_powers(prep), [0, 30, -1, 1024, -1, -2])


@needs_numba
@pytest.mark.parametrize("alpha", [2.5, 2000.0, 7.0])
@pytest.mark.parametrize("name", ["mesh", "lecture"])
def test_every_kind_of_shininess_matches_numpy(name, alpha, monkeypatch):
    """libm's pow (2.5: not integral; 2000: beyond squaring) and squaring (7), on the
    fused (mesh) and unfused (lecture) paths, against numpy's ``**``."""
    scene = load(name)
    prep = raycaster.prepare(scene, 64, 40)
    prep.alpha = np.full_like(prep.alpha, alpha)
    code = {2.5: -1, 2000.0: -1, 7.0: 7}[alpha]
    assert set(integrator.specular_powers(prep)) <= {code, -2}
    fast = raycaster.render(scene, 64, 40, 2, 2, prepared=prep)
    assert fast.specular.max() > 0
    monkeypatch.setenv("RAYCASTER_NUMBA", "0")
    plain = raycaster.render(scene, 64, 40, 2, 2, prepared=prep)
    assert_frames_close(fast, plain)


@pytest.mark.parametrize("numba", [True, False])
@pytest.mark.parametrize("name", ["mesh", "lecture"])
def test_render_into_a_given_frame_reuses_it_and_matches_a_fresh_render(name, numba, monkeypatch):
    if numba and kernels.get() is None:
        pytest.skip("numba is not installed (or RAYCASTER_NUMBA=0)")
    if not numba:
        monkeypatch.setenv("RAYCASTER_NUMBA", "0")
    scene = load(name)
    prep = raycaster.prepare(scene, 48, 32)
    fresh = raycaster.render(scene, 48, 32, 2, 2, prepared=prep)
    # A frame of garbage: every pixel of every pass must be overwritten.
    out = raycaster.Frame.allocate(32, 48)
    for name in PASSES:
        getattr(out, name)[...] = np.nan
    got = raycaster.render(scene, 48, 32, 2, 2, prepared=prep, out=out)
    assert got is out
    assert_same_frame(got, fresh)
    assert got.metadata["raycaster:samples"] == 2


@pytest.mark.parametrize(
    "spoil, message",
    [
        (lambda f: setattr(f, "depth", np.zeros((32, 47), np.float32)), "out.depth: must be float32 of shape (32, 48)"),
        (lambda f: setattr(f, "color", f.color.astype(np.float64)), "out.color: must be float32"),
        (lambda f: setattr(f, "normal", np.zeros((48, 32, 3), np.float32).transpose(1, 0, 2)), "C-contiguous"),
    ],
)
def test_render_into_a_wrong_frame_is_refused_before_any_work(spoil, message, monkeypatch):
    scene = load("mesh")
    out = raycaster.Frame.allocate(32, 48)
    spoil(out)
    monkeypatch.setattr(schedule, "prepare", lambda *a, **k: pytest.fail("prepare() ran"))
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        raycaster.render(scene, 48, 32, 1, 1, out=out)


class _RecordingEXR:
    """Stands in for OpenImageIO's ImageOutput: records each write_scanlines range."""

    def __init__(self, fail_at: int | None = None) -> None:
        self.writes: list[tuple[int, int]] = []
        self.fail_at = fail_at
        self.closed = False

    def write_scanlines(self, row0, row1, z, data) -> bool:
        assert data.shape == (row1 - row0, 640, FRAME_CHANNELS) and data.dtype == np.float32
        self.writes.append((row0, row1))
        return self.fail_at is None or row0 < self.fail_at

    def geterror(self) -> str:
        return "No space left on device"

    def close(self) -> bool:
        self.closed = True
        return True


def _stream_bands(stream, height: int, band_rows: int) -> None:
    for row0 in range(0, height, band_rows):
        rows = min(band_rows, height - row0)
        band = raycaster.Frame.allocate(rows, 640)
        for name in PASSES:
            getattr(band, name)[...] = row0
        stream.write_rows(row0, band)


@pytest.mark.parametrize("band_rows", [25, 7, 100])
def test_streaming_writes_whole_chunks_whatever_the_band_height(band_rows, monkeypatch, tmp_path):
    """640 wide at 1 spp makes 25-row bands: they are split across chunks, so that
    OpenEXR gets whole chunks (and whole 16-row zip blocks) but for the last write."""
    film = sys.modules["raycaster.film"]
    monkeypatch.setattr(film, "CHUNK_ROWS", 32)
    stream = film.StreamingEXR(tmp_path / "x.exr", 640, 240, {})
    stream.out = fake = _RecordingEXR()
    _stream_bands(stream, 240, band_rows)
    stream.__exit__(None, None, None)
    assert fake.writes == [(r, min(r + 32, 240)) for r in range(0, 240, 32)]
    assert fake.closed


def test_streaming_reports_a_failed_last_write(monkeypatch, tmp_path):
    film = sys.modules["raycaster.film"]
    monkeypatch.setattr(film, "CHUNK_ROWS", 32)
    stream = film.StreamingEXR(tmp_path / "x.exr", 640, 240, {}, final=tmp_path / "final.exr")
    stream.out = fake = _RecordingEXR(fail_at=224)  # the short last chunk, written on exit
    _stream_bands(stream, 240, 25)
    with pytest.raises(film.OutputError, match=r"final\.exr: writing failed: No space left on device"):
        stream.__exit__(None, None, None)
    assert fake.closed


@pytest.mark.parametrize(("pass_name", "exposure"), [("beauty", 0.0), ("beauty", 1.5), ("diffuse", -0.5),
                                                     ("normal", 0.0), ("depth", 0.0)])  # fmt: skip
def test_streamed_png_equals_the_png_of_the_whole_frame(tmp_path, pass_name, exposure, monkeypatch):
    """render_to_file streams a PNG band by band (depth excepted, which needs the whole
    image's range); the file must hold the very bytes' pixels write_image gives."""
    import OpenImageIO as oiio

    scene = load("lecture")
    streamed = schedule.render_to_file(
        scene, tmp_path / "s.png", 100, 37, 2, 2, exposure=exposure, pass_name=pass_name,
        options=RenderOptions(band_pixels=300),  # 3-row bands: many of them
    )  # fmt: skip
    frame = raycaster.render(scene, 100, 37, 2, 2)
    raycaster.write_image(frame, tmp_path / "m.png", exposure=exposure, pass_name=pass_name)
    a, b = oiio.ImageBuf(str(streamed)), oiio.ImageBuf(str(tmp_path / "m.png"))
    assert (a.spec().width, a.spec().height, a.spec().nchannels) == (100, 37, 3)
    assert a.spec().format == b.spec().format == oiio.UINT8
    pixels = a.get_pixels(oiio.UINT8)
    np.testing.assert_array_equal(pixels, b.get_pixels(oiio.UINT8))
    assert pixels.max() > 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.png", "s.png"]


@needs_numba
@pytest.mark.parametrize("samples", [1, 2])
def test_fused_loop_with_every_light_type_at_once(samples, monkeypatch):
    """One light of each type, a point light with a black I_s (its power loop is
    skipped) and one with attenuation, on the fused path: the same to the bit as
    trace + shade_surface + film, and as numpy to float32 rounding."""
    from raycaster import Light

    scene = copy.deepcopy(load("mesh"))
    scene.lights = [
        Light("ambient", ambient=(0.05, 0.1, 0.15)),
        Light("directional", direction=(-0.3, -1.0, -0.4), diffuse=(0.4, 0.3, 0.2), specular=(0.5, 0.5, 0.5)),
        Light("point", position=(2.0, 3.0, 4.0), diffuse=(0.6, 0.6, 0.6), specular=(0.0, 0.0, 0.0)),
        Light("point", position=(-3.0, 1.0, 2.0), diffuse=(0.9, 0.5, 0.5), specular=(1.0, 1.0, 1.0),
              attenuation=(0.2, 0.1, 0.05)),
        Light("spot", position=(0.0, 4.0, 3.0), direction=(0.0, -1.0, -0.7), diffuse=(0.7, 0.7, 0.9),
              specular=(0.8, 0.8, 0.8), cutoff_deg=30.0, exponent=2.0, penumbra_deg=5.0),
    ]  # fmt: skip
    assert integrator._context(raycaster.prepare(scene, 72, 54)).fused
    fused = raycaster.render(scene, 72, 54, samples, 2)
    assert fused.specular.max() > 0 and fused.diffuse.max() > 0
    # The unfused compiled kernels on the same triangles.
    unfused_options = RenderOptions(fuse=False)
    assert not integrator._context(raycaster.prepare(scene, 72, 54, options=unfused_options)).fused
    unfused = raycaster.render(scene, 72, 54, samples, 2, options=unfused_options)
    assert_same_frame(fused, unfused)
    monkeypatch.setenv("RAYCASTER_NUMBA", "0")
    plain = raycaster.render(scene, 72, 54, samples, 2)
    assert_frames_close(fused, plain)


def test_late_attribute_needs_a_float_placeholder(tmp_path):
    from raycaster.film import StreamingEXR

    stream = StreamingEXR(tmp_path / "x.exr", 4, 4, {"raycaster:samples": 1})
    with pytest.raises(ValueError, match="raycaster:samples: needs a float placeholder"):
        stream.set_late_attribute("raycaster:samples", 2.0)
    with pytest.raises(ValueError, match="raycaster:render_seconds: needs a float placeholder"):
        stream.set_late_attribute("raycaster:render_seconds", 2.0)


def test_late_attribute_patch_refuses_a_header_without_its_placeholder(tmp_path):
    import OpenImageIO as oiio

    from raycaster.film import OutputError, StreamingEXR, _exr_header_attributes

    path = tmp_path / "x.exr"
    spec = oiio.ImageSpec(4, 4, 3, oiio.FLOAT)
    spec.attribute("raycaster:render_seconds_other", 0.0)  # a longer name: must not match
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), spec) and out.write_image(np.ones((4, 4, 3), np.float32)) and out.close()
    before = path.read_bytes()
    assert "raycaster:render_seconds_other" in _exr_header_attributes(before)
    stream = StreamingEXR(path, 4, 4, {"raycaster:render_seconds": 0.0})
    stream.set_late_attribute("raycaster:render_seconds", 1.5)
    with pytest.raises(OutputError, match="has no float attribute raycaster:render_seconds to set"):
        stream._patch_late_attributes()
    assert path.read_bytes() == before  # untouched
    path.write_bytes(b"not an image")
    with pytest.raises(OutputError, match="cannot read back the header written: not an OpenEXR file"):
        stream._patch_late_attributes()


@needs_numba
def test_compiled_crease_fans_match_numpy(monkeypatch):
    """triangles._smooth_normals compiled (kernels_numba.crease_fans) against its numpy
    code: the same fans and vertices, to the bit, and normals to an ulp or two
    (libm's atan2 and numpy's may round the corner angles apart)."""
    import trimesh

    from raycaster import triangles

    def both(v, f):
        compiled = triangles._smooth_normals(v, f)
        monkeypatch.setenv("RAYCASTER_NUMBA", "0")
        plain = triangles._smooth_normals(v, f)
        monkeypatch.setenv("RAYCASTER_NUMBA", "1")
        return compiled, plain

    ico = trimesh.creation.icosphere(subdivisions=3)
    split = ico.vertices[ico.faces].reshape(-1, 3)  # every corner its own vertex, as an STL
    cases = [
        (ico.vertices, ico.faces),
        (trimesh.creation.box().vertices, trimesh.creation.box().faces),  # creases on every edge
        (split, np.arange(len(split)).reshape(-1, 3)),
        # Three faces on one edge, a degenerate face, -0.0 against 0.0.
        (np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [-0.0, 0, 0], [2, 0, 0]], float),
         np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4], [5, 1, 2], [0, 1, 6]])),
    ]  # fmt: skip
    rng = np.random.default_rng(3)
    for _ in range(100):
        n = int(rng.integers(3, 30))
        cases.append(
            (rng.integers(0, 4, size=(n, 3)).astype(float), rng.integers(0, n, size=(int(rng.integers(1, 40)), 3)))
        )
    for v, f in cases:
        (vc, fc, nc), (vp, fp, np_) = both(v, f)
        np.testing.assert_array_equal(fc, fp)
        np.testing.assert_array_equal(vc, vp)
        assert_finite(nc, np_)
        np.testing.assert_allclose(nc, np_, rtol=0, atol=1e-15)


@needs_numba
def test_crease_fans_split_between_threads_give_the_one_thread_bits(monkeypatch):
    """triangles._crease_fans (the stages shared out in chunks between two threads)
    against kernels_numba.crease_fans (the same stages on one thread, which the test
    above holds to the numpy code): the same fans, vertices and normals, to the bit.
    Chunks of 7 faces or corners make both threads take many, interleaved; the
    split is forced below its size threshold. Int32 faces (a plain PLY's,
    triangles.index_array) give an int32 order and fans of the same values."""
    import math

    import trimesh

    from raycaster import triangles

    kern = kernels.get()
    monkeypatch.setattr(triangles, "SPLIT_FROM", 0)
    monkeypatch.setattr(triangles, "_CHUNK", 7)
    monkeypatch.setattr(triangles, "_threads", 2)
    ico = trimesh.creation.icosphere(subdivisions=4)
    box = trimesh.creation.box()
    rng = np.random.default_rng(5)
    cases = [(ico.vertices, ico.faces), (box.vertices, box.faces)]
    for _ in range(30):
        n = int(rng.integers(3, 30))
        faces = rng.integers(0, n, size=(int(rng.integers(1, 60)), 3))
        cases.append((rng.integers(0, 4, size=(n, 3)).astype(float), faces))
    cos = math.cos(math.radians(triangles.CREASE_ANGLE_DEG))
    for v, f in cases:
        v, f = np.ascontiguousarray(v, np.float64), np.ascontiguousarray(f, np.int64)
        ids = triangles._positions(v)
        order = kern.edge_order(f, ids, int(ids.max()) + 1)
        one = kern.crease_fans(v, f, ids, order, cos)
        split = triangles._crease_fans(kern, v, f, ids, order, cos)
        assert_finite(one[2], split[2])
        for a, b in zip(one, split, strict=True):
            np.testing.assert_array_equal(a, b)
        f32 = f.astype(np.int32)
        order32 = kern.edge_order(f32, ids, int(ids.max()) + 1)
        assert order32.dtype == np.int32
        np.testing.assert_array_equal(order32, order)
        split32 = triangles._crease_fans(kern, v, f32, ids, order32, cos)
        assert split32[1].dtype == np.int32
        for a, b in zip(one, split32, strict=True):
            np.testing.assert_array_equal(a, b)


def _numpy_and_compiled(monkeypatch, fn, *args, **kwargs):
    """``fn`` run on the compiled path, then with ``RAYCASTER_NUMBA=0`` (numpy's)."""
    monkeypatch.setenv("RAYCASTER_NUMBA", "1")
    compiled = fn(*args, **kwargs)
    monkeypatch.setenv("RAYCASTER_NUMBA", "0")
    plain = fn(*args, **kwargs)
    monkeypatch.setenv("RAYCASTER_NUMBA", "1")
    return compiled, plain


@needs_numba
@pytest.mark.parametrize("split", [False, True], ids=["one thread", "two threads"])
def test_compiled_position_ids_group_rows_as_numpy_unique_does(monkeypatch, split):
    """kernels_numba.position_ids (a hash table) against np.unique(axis=0): the
    same groups of rows, ids dense from 0, 0.0 and -0.0 one position, and every
    NaN row a position of its own (NaN equals nothing), in float64, float32 and int input.
    Split, the table's two halves filled by two threads (forced below the size
    threshold), the ids must also be position_ids' own, number for number."""
    from raycaster import triangles

    if split:
        monkeypatch.setattr(triangles, "SPLIT_FROM", 0)
        monkeypatch.setattr(triangles, "_threads", 2)
    rng = np.random.default_rng(11)
    for trial in range(300):
        n = int(rng.integers(1, 60))
        rows = rng.integers(-2, 3, size=(n, 3)).astype([np.float64, np.float32, np.int64][trial % 3])
        if rows.dtype.kind == "f":
            rows[rng.random(rows.shape) < 0.2] *= -0.0
            if trial % 5 == 0:
                rows[rng.random(rows.shape) < 0.1] = np.nan
        ids = triangles._positions(rows)
        assert ids.dtype == np.int64 and ids.shape == (n,)
        if split:
            np.testing.assert_array_equal(ids, kernels.get().position_ids(rows.astype(np.float64))[0])
        assert sorted(set(ids.tolist())) == list(range(int(ids.max()) + 1))
        # Expected: rows without NaN grouped by np.unique (-0.0 made 0.0 first), each NaN row alone.
        nan = np.isnan(rows.astype(np.float64)).any(axis=1)
        clean = np.flatnonzero(~nan)
        _, u_ids = np.unique(rows[clean] + rows.dtype.type(0), axis=0, return_inverse=True)
        u_ids = u_ids.reshape(-1)
        expect = np.eye(n, dtype=bool)
        expect[np.ix_(clean, clean)] = u_ids[:, None] == u_ids[None, :]
        assert np.array_equal(ids[:, None] == ids[None, :], expect)


@needs_numba
def test_compiled_lexsort2_is_numpy_lexsort():
    """kernels_numba.lexsort2 (counting sort, then each bucket by insertion or
    merge sort) gives np.lexsort((hi, lo))'s order exactly, ties included, with
    buckets short and long (over its 16-row switch) and empty."""
    rng = np.random.default_rng(5)
    for trial in range(200):
        n = int(rng.integers(0, 400))
        buckets = int(rng.integers(1, 8 if trial % 2 else 200))
        lo = rng.integers(0, buckets, size=n).astype(np.int64)
        hi = rng.integers(-5, 5 if trial % 3 else 10**12, size=n).astype(np.int64)
        for kind in (np.int32, np.int64):  # the order's type is the caller's (triangles.index_array)
            got = kernels.get().lexsort2(lo, hi, buckets, np.empty(n, kind))
            assert got.dtype == kind
            np.testing.assert_array_equal(got, np.lexsort((hi, lo)))


def _messy_meshes():
    """Meshes with what the checks drop: zero-area faces (repeated corners,
    collinear ones, areas that underflow when squared), the same face again in
    the other winding or on a copy of its positions (an STL), -0.0 against 0.0."""
    import trimesh

    ico = trimesh.creation.icosphere(subdivisions=2)
    split = ico.vertices[ico.faces].reshape(-1, 3)
    cases = [
        (np.asarray(ico.vertices), np.asarray(ico.faces)),
        (split, np.arange(len(split)).reshape(-1, 3)),
        (
            np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 0, 0], [-0.0, 0, 0], [1e-170, 0, 0], [0, 1e-170, 0]]),
            np.array([[0, 1, 2], [2, 1, 0], [4, 1, 2], [0, 1, 3], [0, 0, 2], [0, 5, 6], [1, 2, 0], [0, 1, 2]]),
        ),
    ]
    rng = np.random.default_rng(9)
    for _ in range(150):
        n = int(rng.integers(3, 25))
        v = rng.integers(0, 3, size=(n, 3)).astype(float)
        v[rng.random(v.shape) < 0.2] *= -0.0
        cases.append((v, rng.integers(0, n, size=(int(rng.integers(1, 60)), 3))))
    return cases


@needs_numba
def test_compiled_validate_triangles_matches_numpy(monkeypatch):
    """triangles.validate_triangles compiled (kernels_numba.keep_triangles) against
    its numpy code: the same faces kept, on meshes full of what it drops."""
    from raycaster import triangles

    dropped = 0
    for v, f in _messy_meshes():
        compiled, plain = _numpy_and_compiled(monkeypatch, triangles.validate_triangles, v, f, "m")
        np.testing.assert_array_equal(compiled, plain)
        # Int32 faces (a plain PLY's) keep the same faces.
        np.testing.assert_array_equal(triangles.validate_triangles(v, np.asarray(f, np.int32), "m"), plain)
        dropped += int((~plain).sum())
    assert dropped > 500  # the cases do exercise the drops


@needs_numba
def test_compiled_mesh_load_matches_numpy(monkeypatch, tmp_path):
    """A mesh file without normals through load_mesh, compiled and in numpy: the
    same triangles and vertices, to the bit, and normals to 1e-12."""
    import trimesh

    from raycaster.meshes import load_mesh

    for k, (v, f) in enumerate(_messy_meshes()[:40]):
        path = tmp_path / f"m{k}.ply"
        path.write_bytes(trimesh.exchange.ply.export_ply(trimesh.Trimesh(v, f, process=False), vertex_normal=False))
        compiled, plain = _numpy_and_compiled(monkeypatch, load_mesh, path)
        np.testing.assert_array_equal(compiled.faces, plain.faces)
        np.testing.assert_array_equal(compiled.vertices, plain.vertices)
        assert_finite(compiled.normals, plain.normals)
        np.testing.assert_allclose(compiled.normals, plain.normals, rtol=0, atol=1e-12)


@needs_numba
@pytest.mark.parametrize(
    "shape",
    [
        Sphere(center=(0.3, -0.2, 0.1), radius=1.3),
        Cylinder(base=(0.1, -1.0, 0.2), top=(0.4, 1.2, -0.3), radius=0.8, capped=True),
        Cylinder(base=(0.0, -1.0, 0.0), top=(0.0, 1.0, 0.0), radius=0.7, capped=False),
        Cone(base=(0.0, -0.5, 0.1), apex=(0.2, 1.5, 0.0), radius=0.9, capped=True),
        Cone(base=(0.0, -0.5, 0.0), apex=(0.0, 1.0, 0.0), radius=0.6, capped=False),
    ],
    ids=["sphere", "cylinder", "tube", "cone", "open-cone"],
)
def test_compiled_refinement_is_the_shapes_own(shape):
    """kernels_numba.refine_lane against the numpy refinement the renderer's numpy
    path runs (Shape.refine under integrator._refine_curved's transforms), ray by
    ray, under a rotated, non-uniformly scaled and moved object and a scene origin
    away from 0: the same t to 1e-12 and world normal to 1e-9."""
    from raycaster.integrator import curve_table
    from raycaster.kernels_numba import refine_lane
    from raycaster.transform import rotate, scale, transform_normals, transform_points, translate

    scene = Scene(
        camera=Camera(eye=np.array([0.5, 0.8, 6.0]), look_at=np.zeros(3)),
        objects=[
            SceneObject(
                shape=shape,
                material="m",
                transform=translate([0.3, -0.4, 0.2]) @ rotate([1, 2, 0.5], 37.0) @ scale([1.4, 0.7, 1.1]),
            )
        ],
        materials={"m": Material()},
        lights=[],
    )
    prep = raycaster.prepare(scene, 32, 24)
    table = curve_table(prep)
    rng = np.random.default_rng(5)
    # Rays from the eye (camera-relative, as the renderer has them) towards points
    # near the object, and the triangle hit's t as a hint, a little off the truth.
    m = scene.objects[0].transform
    targets = transform_points(m, rng.uniform(-1.2, 1.2, (400, 3)))
    o = np.broadcast_to(scene.camera.eye - prep.origin, (400, 3)).copy()
    d = targets - scene.camera.eye
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    t_hint = np.linalg.norm(targets - scene.camera.eye, axis=1) * rng.uniform(0.98, 1.02, 400)
    m_inv = prep.inverse[0]
    t_np, n_obj = shape.refine(transform_points(m_inv, o + prep.origin), d @ m_inv[:3, :3].T, t_hint)
    n_np = transform_normals(m, n_obj)
    n_np[np.einsum("ij,ij->i", n_np, d) > 0.0] *= -1.0
    got = np.array([refine_lane(table, 0, *o[i], *d[i], t_hint[i]) for i in range(400)])
    assert np.isfinite(t_np).all() and np.isfinite(got).all()
    np.testing.assert_allclose(got[:, 0], t_np, rtol=1e-12, atol=1e-12)
    # A ray that misses the true surface (it grazes it, or hit an inscribed
    # triangle only) gets the tangent point, where n.d is 0 to rounding and the
    # facing flip may go either way: compare those normals up to sign.
    grazing = np.abs(np.einsum("ij,ij->i", n_np, d)) < 1e-9
    assert grazing.mean() < 0.5
    # Near tangency the root is ill-conditioned (a sum's last-bit difference
    # moves it by about the square root of that): normals to 1e-9 there.
    np.testing.assert_allclose(got[~grazing, 1:], n_np[~grazing], rtol=0, atol=1e-9)
    sign = np.sign(np.einsum("ij,ij->i", got[grazing, 1:], n_np[grazing]))
    np.testing.assert_allclose(got[grazing, 1:] * sign[:, None], n_np[grazing], rtol=0, atol=1e-9)
