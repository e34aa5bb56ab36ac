"""The ``raycaster`` command, run as a user would: in a subprocess."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import SCENES, assert_finite

import raycaster
from raycaster.imagediff import read_image

LECTURE = SCENES / "lecture.toml"


def run(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "raycaster.cli", *args], capture_output=True, text=True, cwd=cwd, timeout=120
    )


def test_render_exr_has_every_channel_and_metadata(tmp_path):
    import OpenImageIO as oiio

    out = tmp_path / "lecture.exr"
    proc = run("render", str(LECTURE), "-o", str(out), "--width", "160", "--height", "60")
    assert proc.returncode == 0, proc.stderr
    assert "160x60" in proc.stderr and "Mrays/s" in proc.stderr  # the one-line summary
    inp = oiio.ImageInput.open(str(out))
    spec = inp.spec()
    inp.close()
    names = list(spec.channelnames)
    for c in ["R", "G", "B", "A", "Z", "N.X", "N.Y", "N.Z"] + [
        f"{p}.{c}" for p in ("ambient", "diffuse", "specular") for c in "RGB"
    ]:
        assert c in names
    assert spec.format == oiio.FLOAT
    assert spec.getattribute("worldtocamera") is not None
    assert spec.getattribute("worldtoscreen") is not None
    assert spec.getattribute("raycaster:samples") == 1
    rgb = read_image(out, ("R", "G", "B"))
    a = read_image(out, ("A",))[..., 0]
    z = read_image(out, ("Z",))[..., 0]
    passes = sum(read_image(out, tuple(f"{p}.{c}" for c in "RGB")) for p in ("ambient", "diffuse", "specular"))
    assert_finite(rgb, a, passes)
    covered = a == 1.0
    assert covered.any() and (~covered).any()
    np.testing.assert_allclose(rgb[covered], passes[covered], atol=1e-6)
    assert np.isinf(z[a == 0]).all() and np.isfinite(z[covered]).all()


@pytest.mark.parametrize("how", ["streamed by the CLI", "write_image"])
def test_exr_beauty_is_premultiplied_over_nothing(tmp_path, how):
    """With a background that is not black, the EXR's R, G, B leave it out: they
    are the sum of the three passes (premultiplied by A, as OpenEXR means it),
    and compositing them over the header's raycaster:background gives back the
    in-memory beauty, Frame.color, which the PNG shows."""
    import OpenImageIO as oiio

    scene_path = SCENES / "primitives.toml"
    scene = raycaster.load_scene(scene_path)
    assert np.all(scene.image.background > 0)
    out = tmp_path / "p.exr"
    frame = raycaster.render(scene, 80, 60, 4, threads=1)  # 4 spp: fractional coverage on the outlines
    if how == "write_image":
        raycaster.write_image(frame, out)
    else:
        proc = run("render", str(scene_path), "-o", str(out), "--width", "80", "--height", "60", "--samples", "4")
        assert proc.returncode == 0, proc.stderr
    rgb, a = read_image(out, ("R", "G", "B")), read_image(out, ("A",))
    passes = sum(read_image(out, tuple(f"{p}.{c}" for c in "RGB")) for p in ("ambient", "diffuse", "specular"))
    assert_finite(rgb, a, passes)
    edge = (a > 0) & (a < 1)
    assert edge.any() and (a == 0).any()
    np.testing.assert_allclose(rgb, passes, atol=1e-6)
    assert (rgb[a[..., 0] == 0] == 0).all()  # nothing there: exactly 0, not the background
    inp = oiio.ImageInput.open(str(out))
    bg = np.asarray(inp.spec().getattribute("raycaster:background"), np.float32)
    inp.close()
    np.testing.assert_allclose(bg, scene.image.background, rtol=1e-7)
    np.testing.assert_allclose(rgb + (1 - a) * bg, frame.color, atol=2e-7)


def srgb_encode(x):
    x = np.clip(x, 0, 1)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def test_render_png_is_srgb_of_the_exposed_beauty(tmp_path):
    exr, png = tmp_path / "a.exr", tmp_path / "a.png"
    assert run("render", str(LECTURE), "-o", str(exr), "--width", "96", "--height", "36", "-q").returncode == 0
    proc = run("render", str(LECTURE), "-o", str(png), "--width", "96", "--height", "36", "--exposure", "1", "-q")
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""  # --quiet
    import OpenImageIO as oiio

    buf = oiio.ImageBuf(str(png))
    assert buf.spec().format == oiio.UINT8 and buf.spec().nchannels == 3
    got = buf.get_pixels(oiio.FLOAT)
    expected = srgb_encode(read_image(exr) * 2.0)  # exposure +1 EV doubles the linear value
    assert np.abs(got - expected).max() <= 1.0 / 255 + 1e-6


def test_default_output_is_scene_stem_exr_in_cwd(tmp_path):
    proc = run("render", str(LECTURE), "--width", "32", "--height", "12", "-q", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "lecture.exr").is_file()
    assert [p.name for p in tmp_path.iterdir()] == ["lecture.exr"]  # no temporary file left


@pytest.mark.parametrize("name", ["normal", "depth", "diffuse", "specular", "ambient"])
def test_single_pass_png(tmp_path, name):
    out = tmp_path / f"{name}.png"
    proc = run("render", str(LECTURE), "-o", str(out), "--pass", name, "--width", "64", "--height", "24", "-q")
    assert proc.returncode == 0, proc.stderr
    import OpenImageIO as oiio

    px = oiio.ImageBuf(str(out)).get_pixels(oiio.FLOAT)
    assert px.max() > 0.1  # something visible
    if name == "normal":
        # Pixel (12, 32) sees the middle sphere (centre 0, radius 1.1) from (0, 0, 9),
        # fov 30: its normal, worked out here, is mapped as 0.5 n + 0.5.
        top = np.tan(np.radians(15))
        right = top * 64 / 24
        d = np.array([-right + 2 * right * 32.5 / 64, top - 2 * top * 12.5 / 24, -1.0])
        d /= np.linalg.norm(d)
        o = np.array([0.0, 0.0, 9.0])
        b = o @ d
        t = -b - np.sqrt(b * b - (o @ o - 1.1**2))
        n = (o + t * d) / 1.1
        np.testing.assert_allclose(px[12, 32], 0.5 * n + 0.5, atol=1.0 / 255)


def write(tmp_path: Path, text: str, name: str = "bad.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


GOOD_HEAD = """
[image]
width = 16
height = 8
[materials.m]
diffuse = [0.5, 0.5, 0.5]
"""


@pytest.mark.parametrize(
    ("body", "key"),
    [
        ("[image]\nwidht = 3\n", "image.widht"),  # unknown key
        ("[image]\nwidth = 'wide'\n", "image.width"),  # wrong type
        (
            GOOD_HEAD + "[[lights]]\ntype = 'spot'\nposition = [0,0,0]\ndirection = [0,0,-1]\ncutoff = 120\n",
            "lights[0].cutoff",
        ),  # out of range
        (GOOD_HEAD + "[[objects]]\nshape = 'mesh'\nfile = 'nowhere.obj'\n", "objects[0].file"),  # missing mesh
        (GOOD_HEAD + "[[objects]]\nshape = 'sphere'\nradius = 1\nmaterial = 'gold'\n", "objects[0].material"),
        ("[camera]\neye = [0, 0, 0]\nlook_at = [0, 0, 0]\n", "camera"),  # degenerate camera
    ],
)
def test_bad_scene_exits_2_with_one_line(tmp_path, body, key):
    scene = write(tmp_path, body)
    out = tmp_path / "out.exr"
    proc = run("render", str(scene), "-o", str(out))
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("error: ") and str(scene) in lines[0] and key in lines[0]
    assert "Traceback" not in proc.stderr
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.toml"]


def test_unreadable_and_missing_scene(tmp_path):
    proc = run("render", str(tmp_path / "missing.toml"), "-o", str(tmp_path / "x.exr"))
    assert proc.returncode == 2 and "missing.toml" in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_unknown_output_extension(tmp_path):
    proc = run("render", str(LECTURE), "-o", str(tmp_path / "out.jpgx"))
    assert proc.returncode == 2
    assert "out.jpgx" in proc.stderr and ".jpgx" in proc.stderr
    assert list(tmp_path.iterdir()) == []


def test_missing_output_directory(tmp_path):
    proc = run("render", str(LECTURE), "-o", str(tmp_path / "no" / "such" / "out.exr"))
    assert proc.returncode == 2 and "does not exist" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_single_pass_is_for_png_only(tmp_path):
    out = tmp_path / "x.exr"
    proc = run("render", str(LECTURE), "-o", str(out), "--pass", "diffuse")
    assert proc.returncode == 2 and "--pass diffuse" in proc.stderr and "PNG" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and not out.exists()


def test_exposure_is_for_png_only(tmp_path):
    out = tmp_path / "x.exr"
    proc = run("render", str(LECTURE), "-o", str(out), "--exposure", "1")
    assert proc.returncode == 2 and "--exposure" in proc.stderr and "PNG" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and not out.exists()


def test_bad_argument_exits_2(tmp_path):
    proc = run("render", str(LECTURE), "--width", "-3")
    assert proc.returncode == 2 and proc.stderr.startswith("error: ")


@pytest.mark.parametrize("ev", ["200", "2000", "-2000"])
def test_extreme_exposure_saturates_or_blackens_quietly(tmp_path, ev):
    # 2**200 times the smallest positive float32 (2**-149) is still >= 1: from
    # +150 EV up every lit pixel is white and every black one stays black; at
    # -2000 EV even float32's largest value (2**128) is far below one 8-bit step.
    # Before the fix 2**2000 raised OverflowError (a traceback) and 2**200
    # printed numpy overflow warnings.
    exr, png = tmp_path / "a.exr", tmp_path / "a.png"
    assert run("render", str(LECTURE), "-o", str(exr), "--width", "48", "--height", "18", "-q").returncode == 0
    proc = run("render", str(LECTURE), "-o", str(png), "--width", "48", "--height", "18", "-q", f"--exposure={ev}")
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""
    import OpenImageIO as oiio

    got = oiio.ImageBuf(str(png)).get_pixels(oiio.FLOAT)
    linear = read_image(exr)
    expected = (linear > 0).astype(np.float32) if not ev.startswith("-") else np.zeros_like(linear)
    assert (linear > 0).any() and (linear == 0).any()
    np.testing.assert_array_equal(got, expected)


def test_empty_output_name_is_an_error_not_the_default(tmp_path):
    # "-o ''" names no file: before the fix render fell back to <scene stem>.exr
    # and diff silently wrote no difference image.
    proc = run("render", str(LECTURE), "-o", "", "--width", "8", "--height", "4", "-q", cwd=tmp_path)
    assert proc.returncode == 2
    assert proc.stderr == "error: -o: the output path is empty\n"
    assert len(proc.stderr.strip().splitlines()) == 1
    assert list(tmp_path.iterdir()) == []
    image = tmp_path / "a.exr"
    assert run("render", str(LECTURE), "-o", str(image), "--width", "8", "--height", "4", "-q").returncode == 0
    proc = run("diff", str(image), str(image), "-o", "", cwd=tmp_path)
    assert proc.returncode == 2
    assert proc.stderr == "error: -o: the output path is empty\n"
    assert len(proc.stderr.strip().splitlines()) == 1
    assert [p.name for p in tmp_path.iterdir()] == ["a.exr"]


def test_version_and_a_usage_error_point_somewhere():
    import raycaster as package

    proc = run("--version")
    assert proc.returncode == 0 and proc.stdout == f"raycaster {package.__version__}\n"
    proc = run("render")
    assert proc.returncode == 2
    assert proc.stderr == "error: the following arguments are required: scene (see raycaster render --help)\n"


def test_a_slow_step_shows_its_status_on_a_terminal_and_clears_it(monkeypatch):
    import io
    import time

    from raycaster import cli

    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    screen = Terminal()
    monkeypatch.setattr(sys, "stderr", screen)
    with cli._status("building the BVH", quiet=False, after=0.01):
        deadline = time.monotonic() + 30  # a hang guard: the status shows after 0.01 s
        while "building the BVH..." not in screen.getvalue():
            assert time.monotonic() < deadline
            time.sleep(0.01)
    assert screen.getvalue().startswith("\rbuilding the BVH... ") and screen.getvalue().endswith("\r\x1b[K")
    # Not on a terminal, or with --quiet: nothing at all.
    log = io.StringIO()
    monkeypatch.setattr(sys, "stderr", log)
    with cli._status("building the BVH", quiet=False, after=0.0):
        time.sleep(0.05)
    quiet = Terminal()
    monkeypatch.setattr(sys, "stderr", quiet)
    with cli._status("building the BVH", quiet=True, after=0.0):
        time.sleep(0.05)
    assert log.getvalue() == "" and quiet.getvalue() == ""
