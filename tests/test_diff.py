"""``raycaster diff``: idiff-style statistics, thresholds and exit codes, on images the test writes."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from raycaster.imagediff import compare_arrays, compare_files, read_image


def run(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "raycaster.cli", "diff", *args], capture_output=True, text=True, timeout=120, cwd=cwd
    )


def write_exr(path: Path, pixels: np.ndarray, channels=("R", "G", "B")) -> Path:
    import OpenImageIO as oiio

    h, w, c = pixels.shape
    spec = oiio.ImageSpec(w, h, c, oiio.FLOAT)
    spec.channelnames = tuple(channels)
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), spec) and out.write_image(np.ascontiguousarray(pixels, np.float32))
    out.close()
    return path


@pytest.fixture
def base(rng) -> np.ndarray:
    return rng.random((20, 30, 3)).astype(np.float32) * 0.8 + 0.1


def test_identical_images_pass(tmp_path, base):
    a = write_exr(tmp_path / "a.exr", base)
    proc = run(str(a), str(a))
    assert proc.returncode == 0, proc.stderr
    assert "RMSE 0" in proc.stdout and "PSNR inf dB" in proc.stdout and proc.stdout.strip().endswith("PASS")
    assert "0 pixels (0.000%) over 0.004" in proc.stdout and "FLIP mean 0" in proc.stdout


def test_statistics_match_a_hand_computation(tmp_path, base):
    b = base.copy()
    b[3, 4] += [0.1, 0.0, 0.0]  # one pixel off by 0.1 in red: over hardfail 0.012
    b[10, 20] += [0.002, 0.002, 0.002]  # under fail 0.004
    a_path, b_path = write_exr(tmp_path / "a.exr", base), write_exr(tmp_path / "b.exr", b)
    proc = run(str(a_path), str(b_path), "--json")
    assert proc.returncode == 1
    data = json.loads(proc.stdout)
    err = (b.astype(np.float64) - base.astype(np.float64)).ravel()
    assert data["rmse"] == pytest.approx(math.sqrt(np.mean(err**2)), rel=1e-4)
    assert data["psnr"] == pytest.approx(20 * math.log10(1.0 / math.sqrt(np.mean(err**2))), rel=1e-3)
    assert data["max_error"] == pytest.approx(0.1, rel=1e-4)
    assert data["max_pixel"] == [3, 4]  # (row, col)
    assert data["n_fail"] == 1 and data["passed"] is False
    assert data["nan_a"] == data["nan_b"] == data["inf_a"] == data["inf_b"] == 0
    assert 0 < data["flip_mean"] < 0.01


def test_thresholds_decide_the_exit_status(tmp_path, base):
    b = base.copy()
    b[:2, :] += 0.006  # 60 of 600 pixels (10%) over fail 0.004, all under hardfail 0.012
    a_path, b_path = write_exr(tmp_path / "a.exr", base), write_exr(tmp_path / "b.exr", b)
    assert run(str(a_path), str(b_path)).returncode == 1  # 10% > 0.02%
    assert run(str(a_path), str(b_path), "--failpercent", "11").returncode == 0
    assert run(str(a_path), str(b_path), "--failpercent", "11", "--hardfail", "0.005").returncode == 1
    assert run(str(a_path), str(b_path), "--fail", "0.01").returncode == 0  # none over 0.01
    text = run(str(a_path), str(b_path)).stdout
    assert "60 pixels (10.000%) over 0.004" in text and text.strip().endswith("FAILURE")


def test_nan_and_inf_fail_and_are_counted(tmp_path, base):
    b = base.copy()
    b[0, 0, 1] = np.nan
    b[1, 1, 2] = np.inf
    proc = run(str(write_exr(tmp_path / "a.exr", base)), str(write_exr(tmp_path / "b.exr", b)))
    assert proc.returncode == 1
    assert "NaN/inf: A 0/0, B 1/1" in proc.stdout


def test_an_infinity_in_both_at_the_same_place_is_equal(tmp_path, base):
    # A render's Z is +inf wherever nothing is hit: a file compared with itself must pass.
    layers = np.concatenate([base, base[..., :1]], axis=-1)
    layers[:3, :, 3] = np.inf
    a = write_exr(tmp_path / "a.exr", layers, ("R", "G", "B", "Z"))
    proc = run(str(a), str(a), "--channels", "Z")
    assert proc.returncode == 0, proc.stdout
    assert (
        f"NaN/inf: A 0/{3 * base.shape[1]}, B 0/{3 * base.shape[1]} ({3 * base.shape[1]} equal infinities in both)"
        in proc.stdout
    )
    # Not shared (inf against a number, or +inf against -inf): a failure.
    for other in (1.0, -np.inf):
        changed = layers.copy()
        changed[0, 0, 3] = other
        b = write_exr(tmp_path / "b.exr", changed, ("R", "G", "B", "Z"))
        assert run(str(a), str(b), "--channels", "Z").returncode == 1, other


def test_output_is_the_absolute_difference(tmp_path, base):
    b = base.copy()
    b[5, 6] -= [0.25, 0.5, 0.0625]
    out = tmp_path / "d.exr"
    proc = run(str(write_exr(tmp_path / "a.exr", base)), str(write_exr(tmp_path / "b.exr", b)), "-o", str(out))
    assert proc.returncode == 1
    diff = read_image(out)
    expected = np.abs(b - base)
    np.testing.assert_allclose(diff, expected, atol=1e-7)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.exr", "b.exr", "d.exr"]  # no temporary left


def test_other_channels(tmp_path, base):
    layers = np.concatenate([base, base[..., :1] * 2], axis=-1)
    a = write_exr(tmp_path / "a.exr", layers, ("R", "G", "B", "Z"))
    b_layers = layers.copy()
    b_layers[..., 3] += 1.0
    b = write_exr(tmp_path / "b.exr", b_layers, ("R", "G", "B", "Z"))
    assert run(str(a), str(b)).returncode == 0  # R, G, B agree
    assert run(str(a), str(b), "--channels", "Z").returncode == 1


@pytest.mark.parametrize("case", ["size", "missing", "channel", "extension"])
def test_bad_input_exits_2_with_one_line(tmp_path, base, case):
    a = write_exr(tmp_path / "a.exr", base)
    args = {
        "size": [str(a), str(write_exr(tmp_path / "b.exr", base[:10]))],
        "missing": [str(a), str(tmp_path / "nowhere.exr")],
        "channel": [str(a), str(a), "--channels", "R,Q"],
        "extension": [str(a), str(a), "-o", str(tmp_path / "d.tiff")],
    }[case]
    proc = run(*args)
    assert proc.returncode == 2, proc.stdout
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:"), proc.stderr
    if case == "size":
        assert "30x20" in lines[0] and "30x10" in lines[0]


def test_cli_uses_the_function_the_image_tests_use(tmp_path, base):
    # tests/test_images.py compares with compare_arrays; the CLI's compare_files
    # must give the same statistics on the same pixels.
    b = base + np.float32(0.003)
    a_path, b_path = write_exr(tmp_path / "a.exr", base), write_exr(tmp_path / "b.exr", b)
    from_files, _ = compare_files(a_path, b_path)
    from_arrays = compare_arrays(read_image(a_path), read_image(b_path))
    assert from_files == from_arrays
    assert json.loads(run(str(a_path), str(b_path), "--json").stdout)["rmse"] == pytest.approx(from_arrays.rmse)
