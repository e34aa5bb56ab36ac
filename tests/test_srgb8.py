"""The table display transform (raycaster.srgb8) against OpenImageIO's own chain, to the byte.

The reference every test compares with is OpenImageIO itself, as film's PNG
path used it before the table: ``film.encode_srgb`` (exposure, clamp,
``colorconvert``, clamp) handed as floats to OpenImageIO's PNG writer, which
quantises them; the PNG is read back as 8 bits. Nothing here is the table's own
output written down.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

import raycaster
from raycaster import film, srgb8

oiio = pytest.importorskip("OpenImageIO")

ROOT = Path(__file__).resolve().parent.parent
ONE = int(np.float32(1.0).view(np.int32))


def oiio_png_codes(linear: np.ndarray, folder: Path, exposure: float = 0.0) -> np.ndarray:
    """(H, W, C) uint8: the old chain, float pixels through OpenImageIO's PNG writer, read back."""
    y = film.encode_srgb(linear, exposure)
    h, w, c = y.shape
    path = str(folder / "ref.png")
    spec = oiio.ImageSpec(w, h, c, oiio.UINT8)
    spec.attribute("png:compressionLevel", 0)  # the pixels do not depend on it; the test's time does
    out = oiio.ImageOutput.create(path)
    assert out.open(path, spec) and out.write_image(np.ascontiguousarray(y)) and out.close()
    inp = oiio.ImageInput.open(path)
    pixels = np.asarray(inp.read_image(0, 0, 0, c, oiio.UINT8)).reshape(h, w, c)
    inp.close()
    return pixels


def as_image(values: np.ndarray, width: int) -> np.ndarray:
    """``values`` (float32) laid out as an (H, width, 3) image, padded by repeating them."""
    n = -(-values.size // (width * 3)) * width * 3
    return np.resize(values.astype(np.float32), n).reshape(-1, width, 3)


def ambiguous(values: np.ndarray) -> np.ndarray:
    """Where OpenImageIO's two roundings (scalar half-up, SIMD half-even) may disagree after its conversion."""
    flat = values.reshape(-1)
    clamped = np.clip(np.nan_to_num(flat, nan=0.0), 0.0, 1.0)
    low, high = srgb8._codes(srgb8.oiio_srgb(clamped))
    return (low != high).reshape(values.shape)


def without_ambiguous(values: np.ndarray) -> np.ndarray:
    return values[~ambiguous(values)]


@pytest.fixture(scope="module")
def table():
    tab = srgb8.table()
    if tab is None:
        pytest.skip("this OpenImageIO's conversion does not fit a table (the float path is used)")
    return tab


@pytest.fixture(params=["compiled", "numpy"])
def path(request, monkeypatch):
    """Both look-ups: numba's (where installed) and numpy's."""
    if request.param == "compiled":
        if srgb8._compiled() is None:
            pytest.skip("numba is not installed or turned off")
    else:
        monkeypatch.setattr(srgb8, "_compiled", lambda: None)
    return request.param


def test_conversion_is_per_value(tmp_path):
    # What makes a table possible: a value's conversion depends on nothing but the
    # value (not its channel, its neighbours, its place or the image's shape).
    rng = np.random.default_rng(7)
    x = rng.random(30_000).astype(np.float32)
    alone = np.concatenate([srgb8.oiio_srgb(x[i : i + 1]) for i in range(0, 600)])
    row = srgb8.oiio_srgb(x)
    assert np.array_equal(alone, row[:600])
    img = x.reshape(100, 100, 3)
    buf = oiio.ImageBuf(oiio.ImageSpec(100, 100, 3, oiio.FLOAT))
    buf.set_pixels(oiio.ROI(0, 100, 0, 100, 0, 1, 0, 3), img)
    whole = np.clip(oiio.ImageBufAlgo.colorconvert(buf, srgb8._LINEAR, srgb8._SRGB).get_pixels(oiio.FLOAT), 0, 1)
    assert np.array_equal(whole.reshape(-1), row)
    # A channel's output does not depend on the others'.
    mixed = np.stack([x[:1000], x[1000:2000], np.full(1000, 0.5, np.float32)], -1).reshape(1, 1000, 3)
    buf = oiio.ImageBuf(oiio.ImageSpec(1000, 1, 3, oiio.FLOAT))
    buf.set_pixels(oiio.ROI(0, 1000, 0, 1, 0, 1, 0, 3), mixed)
    out = np.clip(oiio.ImageBufAlgo.colorconvert(buf, srgb8._LINEAR, srgb8._SRGB).get_pixels(oiio.FLOAT), 0, 1)
    assert np.array_equal(out[0, :, 0], row[:1000]) and np.array_equal(out[0, :, 1], row[1000:2000])


#: The sweep's stride in float32 bit patterns: every 64th by default (16.6 million
#: values, a few seconds); ``RAYCASTER_SRGB8_SWEEP=1`` sweeps every float32 in
#: [0, 1] (1.07 billion, a few minutes), as was done once for docs/design.md.
SWEEP_STRIDE = int(os.environ.get("RAYCASTER_SRGB8_SWEEP", "64"))


def test_the_chain_is_monotone_but_for_the_windows(table, tmp_path):
    # A dense sweep through OpenImageIO's PNG. Outside the windows the code is
    # the table's count of thresholds (monotone in x); inside them only the
    # ambiguous values (an exact half after the conversion) may differ, and the
    # table says so.
    chunk = 1 << 24
    last = -1
    for start in range(0, ONE + 1, chunk * SWEEP_STRIDE):
        bits = np.arange(start, min(start + chunk * SWEEP_STRIDE, ONE + 1), SWEEP_STRIDE, dtype=np.int32)
        x = bits.view(np.float32)
        ref = oiio_png_codes(as_image(x, 4096), tmp_path).reshape(-1)[: x.size]
        codes, unsure = srgb8.table_codes(table, bits)
        settled = ~unsure
        assert np.array_equal(codes[settled], ref[settled])
        # The OpenImageIO codes never step down outside the windows: the sweep is monotone.
        steps = np.diff(np.concatenate([[last], ref[settled].astype(np.int64)]))
        assert (steps >= 0).all()
        last = int(ref[settled][-1])
    assert last == 255
    # And the windows' own ends, exactly: the first pattern of each is code k or more
    # by some rounding, the one before it below k by every rounding.
    starts = table.starts.astype(np.int32)
    _, high = srgb8._codes(srgb8.oiio_srgb(starts.view(np.float32)))
    _, before_high = srgb8._codes(srgb8.oiio_srgb((starts - 1).view(np.float32)))
    assert (high >= np.arange(1, 256)).all() and (before_high < np.arange(1, 256)).all()


def test_every_value_near_every_threshold(table, path, tmp_path):
    # Every float32 within 8 ulps of each window's ends, in images of three widths
    # (640: all of OpenImageIO's SIMD loop; 641 and 97: its scalar tails too).
    ends = np.concatenate([table.starts, table.ends])[:, None] + np.arange(-8, 9)[None, :]
    x = np.unique(np.clip(ends, 0, ONE)).astype(np.int32).view(np.float32)
    x = without_ambiguous(x)
    for width in (640, 641, 97):
        img = as_image(x, width)
        fast = srgb8.encode_srgb8(img)
        assert fast.dtype == np.uint8
        assert np.array_equal(fast, oiio_png_codes(img, tmp_path)), width


@pytest.mark.parametrize("exposure", [0.0, 1.0, -2.5, 0.37, 12.0])
def test_dense_random_values_and_exposures(table, path, exposure, tmp_path, rng):
    x = np.concatenate([rng.random(640 * 480 * 3 // 2), rng.random(640 * 480 * 3 // 2) ** 4]).astype(np.float32)
    # Exposed as film exposes them, so that the ambiguous ones are found where the conversion sees them.
    exposed = (x.astype(np.float64) * 2.0**exposure).astype(np.float32)
    img = as_image(x[~ambiguous(exposed)], 640)
    fast = srgb8.encode_srgb8(img, exposure)
    assert fast.dtype == np.uint8
    assert np.array_equal(fast, oiio_png_codes(img, tmp_path, exposure))


@pytest.mark.parametrize("exposure", [0.0, 3.0, -3.0, 2000.0, -2000.0])
def test_special_values(table, path, exposure, tmp_path):
    f32 = np.finfo(np.float32)
    below_one, above_one = np.nextafter(np.float32(1), np.float32(0)), np.nextafter(np.float32(1), np.float32(2))
    specials = [np.nan, -np.nan, np.inf, -np.inf, 0.0, -0.0, 1.0, -1.0, 2.0, 1e30, -1e30, f32.max, f32.tiny, 1e-45]
    values = np.array([*specials, 0.5, below_one, above_one], np.float32)
    img = as_image(values, 17)
    fast = srgb8.encode_srgb8(img, exposure)
    assert fast.dtype == np.uint8
    assert np.array_equal(fast, oiio_png_codes(img, tmp_path, exposure))


def test_a_float64_pass_is_exposed_as_film_exposes_it(table, path, tmp_path, rng):
    x = rng.random((48, 64, 3))  # float64: exposure 0 still goes through the float64 product, as film's path
    x = np.where(ambiguous(x.astype(np.float32)), 0.25, x)
    fast = srgb8.encode_srgb8(x)
    assert fast.dtype == np.uint8 and np.array_equal(fast, oiio_png_codes(x, tmp_path))


def test_an_ambiguous_value_leaves_its_rounding_to_the_writer(table, path, tmp_path):
    ends = np.concatenate([table.starts, table.ends])[:, None] + np.arange(-8, 9)[None, :]
    near = np.unique(np.clip(ends, 0, ONE)).astype(np.int32).view(np.float32)
    tie = near[ambiguous(near)]
    assert tie.size, "no value of this OpenImageIO's chain depends on its place (then no float image is needed)"
    # Every ambiguous value at many places (widths 7 and 640, so in OpenImageIO's scalar and SIMD loops both).
    for width in (7, 640):
        frame = raycaster.Frame.empty(max(6, 2 * tie.size // width + 1), width, np.zeros(3))
        rng = np.random.default_rng(width)
        frame.color[:] = rng.random(frame.color.shape).astype(np.float32)
        frame.color.reshape(-1)[rng.choice(frame.color.size, tie.size * 3, replace=False)] = np.repeat(tie, 3)
        pixels = srgb8.encode_srgb8(frame.color)
        assert pixels.dtype == np.float32  # the writer rounds: the codes are not all known
        written = raycaster.write_image(frame, tmp_path / "new.png").read_bytes()
        assert written == old_png_bytes(frame, tmp_path / "old.png")


def test_each_codes_centre_is_written_as_that_code(tmp_path):
    # What the float image relies on: code / 255 comes back as the code from
    # OpenImageIO's writer, at every place (97 wide, 40 rows: SIMD loops and scalar tails).
    shape = (40, 97, 3)
    codes = np.resize(np.arange(256, dtype=np.uint8), 40 * 97 * 3).reshape(shape)
    nowhere = (np.array([], np.int64),) * 3
    values = srgb8._carrier(codes, nowhere, np.array([], np.float32))
    path = str(tmp_path / "c.png")
    out = oiio.ImageOutput.create(path)
    assert out.open(path, oiio.ImageSpec(97, 40, 3, oiio.UINT8)) and out.write_image(values) and out.close()
    inp = oiio.ImageInput.open(path)
    written = np.asarray(inp.read_image(0, 0, 0, 3, oiio.UINT8)).reshape(shape)
    inp.close()
    assert np.array_equal(written, codes)


def old_png_bytes(frame, path: Path, pass_name: str = "beauty", exposure: float = 0.0, **attributes) -> bytes:
    """The PNG as film wrote it before the table: pass_image's floats to OpenImageIO's writer."""
    img = film.pass_image(frame, pass_name, exposure)
    spec = oiio.ImageSpec(frame.width, frame.height, 3, oiio.UINT8)
    spec.attribute("oiio:ColorSpace", "srgb_rec709_scene")
    for key, value in attributes.items():
        spec.attribute(key, value)
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), spec) and out.write_image(np.ascontiguousarray(img)) and out.close()
    return path.read_bytes()


@pytest.mark.parametrize("scene", ["lecture", "spotlight", "textured", "colored-lights"])
def test_write_image_png_is_byte_for_byte_the_old_one(scene, tmp_path):
    frame = raycaster.render(raycaster.load_scene(ROOT / "scenes" / f"{scene}.toml"), 200, 150)
    for pass_name in ("beauty", "ambient", "diffuse", "specular", "normal", "depth"):
        for exposure in (0.0, 1.5, -1.0):
            new = raycaster.write_image(frame, tmp_path / "new.png", pass_name=pass_name, exposure=exposure)
            assert new.read_bytes() == old_png_bytes(frame, tmp_path / "old.png", pass_name, exposure), (
                pass_name,
                exposure,
            )


def test_streamed_png_and_notebook_png_are_the_old_one(tmp_path):
    scene = raycaster.load_scene(ROOT / "scenes" / "lecture.toml")
    frame = raycaster.render(scene, 160, 120)
    old = old_png_bytes(frame, tmp_path / "old.png")
    streamed = raycaster.render_to_file(scene, tmp_path / "streamed.png", 160, 120)
    assert streamed.read_bytes() == old
    assert frame._repr_png_() == old


def test_the_viewers_png_has_the_clis_pixels(tmp_path):
    # The viewer's zlib level and filter change the bytes, never the pixels.
    frame = raycaster.render(raycaster.load_scene(ROOT / "scenes" / "lecture.toml"), 160, 120)
    fast = raycaster.write_image(frame, tmp_path / "fast.png", png_compression=1, png_filter=32)
    cli = raycaster.write_image(frame, tmp_path / "cli.png")
    # write_png (the viewer's, no rename) writes write_image's bytes for the same settings.
    plain = film.write_png(frame, tmp_path / "plain.png", png_compression=1, png_filter=32)
    assert plain.read_bytes() == fast.read_bytes()

    def pixels(p):
        inp = oiio.ImageInput.open(str(p))
        px = np.asarray(inp.read_image(0, 0, 0, 3, oiio.UINT8))
        inp.close()
        return px

    assert np.array_equal(pixels(fast), pixels(cli))
