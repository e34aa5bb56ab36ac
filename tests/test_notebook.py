"""Notebook display: Frame._repr_png_, Frame.show, and the example notebook run in a real Jupyter kernel."""

from __future__ import annotations

import base64
import os

import numpy as np
import pytest
from conftest import ROOT, SCENES, assert_finite

import raycaster
from raycaster.film import pass_image

NOTEBOOK = ROOT / "docs" / "lecture-notebook.ipynb"


def decode_png(data: bytes) -> np.ndarray:
    """(H, W, C) uint8 pixels of PNG bytes, read with OpenImageIO from memory through a file."""
    import tempfile

    import OpenImageIO as oiio

    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    with tempfile.NamedTemporaryFile(suffix=".png") as f:
        f.write(data)
        f.flush()
        buf = oiio.ImageBuf(f.name)
        pixels = buf.get_pixels(oiio.UINT8)
    assert not buf.has_error, buf.geterror()
    return pixels


@pytest.fixture(scope="module")
def lecture_frame():
    return raycaster.render(raycaster.load_scene(SCENES / "lecture.toml"), width=96, height=36)


def test_repr_png_is_the_png_write_image_writes(lecture_frame, tmp_path):
    frame = lecture_frame
    assert_finite(frame.color)
    data = frame._repr_png_()
    written = raycaster.write_image(frame, tmp_path / "f.png").read_bytes()
    assert data == written
    pixels = decode_png(data)
    assert pixels.shape == (frame.height, frame.width, 3)
    # The encoding, derived here independently: clamp, the sRGB curve (IEC 61966-2-1), 8 bits.
    x = np.clip(frame.color.astype(np.float64), 0, 1)
    srgb = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    assert np.abs(pixels.astype(np.int64) - np.round(srgb * 255)).max() <= 1


def test_show_tiles_the_passes_each_labelled(lecture_frame):
    pytest.importorskip("matplotlib")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = ["beauty", "diffuse", "specular", "depth"]
    fig = lecture_frame.show(names, columns=3)
    try:
        axes = [ax for ax in fig.axes if ax.images]
        assert [ax.get_title() for ax in axes] == names
        for ax, name in zip(axes, names, strict=True):
            np.testing.assert_array_equal(ax.images[0].get_array(), pass_image(lecture_frame, name))
        assert len(fig.axes) == 6  # two rows of three; the two spare tiles are blank
    finally:
        plt.close(fig)
    with pytest.raises(ValueError, match="passes"):
        lecture_frame.show(["beauty", "uvw"])


def test_example_notebook_runs_in_a_kernel():
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    nb = nbformat.read(NOTEBOOK, as_version=4)
    # The kernel must import this checkout's raycaster, as the tests do.
    path = os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env = {**os.environ, "PYTHONPATH": path, "MPLBACKEND": "module://matplotlib_inline.backend_inline"}
    # kernel_name python3 is ipykernel's own spec, which runs this interpreter (jupyter_client puts
    # sys.executable for its "python"), so the kernel is the test's venv.
    client = nbclient.NotebookClient(
        nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(ROOT)}}
    )
    client.execute(env=env)  # raises CellExecutionError on any error in a cell
    outputs = [out for cell in nb.cells if cell.cell_type == "code" for out in cell.outputs]
    assert not [out for out in outputs if out.output_type == "error"]
    pictures = [out for out in outputs if "image/png" in out.get("data", {})]
    assert len(pictures) >= 4  # the frame, the passes, the edited frame, the torus
    first = decode_png(base64.b64decode(pictures[0]["data"]["image/png"]))
    assert first.shape == (180, 480, 3)  # width 480, and the scene's 640 x 240 aspect
    texts = " ".join(out.get("data", {}).get("text/plain", "") for out in outputs)
    assert "every light has zero intensity" in texts
