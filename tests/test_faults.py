"""Faults outside the scene file: too little memory, unwritable or full disks, Ctrl-C.

Each fault is produced for real where this machine allows it (a subprocess as a
user who may not write, a tiny tmpfs that fills up, SIGINT to a rendering
process) and skipped, saying why, where it does not.
"""

from __future__ import annotations

import re
import sys

import pytest

from raycaster import resources
from raycaster.errors import SceneError
from raycaster.parser import parse_scene
from raycaster.render import render

TINY = {
    "image": {"width": 16, "height": 8},
    "objects": [{"shape": "sphere", "radius": 1}],
    "camera": {"eye": [0, 0, 5]},
}


# -- memory ---------------------------------------------------------------------------


def test_estimate_counts_the_frame_and_the_bands_in_flight():
    # 100 x 10 pixels, 4 samples: rows of 400 rays, 40 rows per 16384-ray band, so
    # one band holds the whole image (4000 rays); two threads cannot share it.
    frame = 100 * 10 * 15 * 4 * 2
    assert resources.estimate_render_bytes(100, 10, 4, threads=2) == frame + 4000 * resources.BYTES_PER_RAY
    assert resources.estimate_render_bytes(100, 10, 4, threads=2, streaming=True) == 4000 * resources.BYTES_PER_RAY
    # A row longer than a band is a band: 10 rows of 10**6 rays, two in flight.
    assert resources.estimate_render_bytes(1000, 10, 1000, threads=2, streaming=True) == 2 * 10**6 * 512


@pytest.mark.parametrize(
    ("size", "expected"), [("2G", 2 * 2**30), ("500M", 500 * 2**20), ("1.5K", 1536), ("123", 123), ("4GiB", 4 * 2**30)]
)
def test_memory_limit_setting(size, expected):
    assert resources.parse_size(size) == expected


def test_bad_memory_limit_setting(monkeypatch):
    monkeypatch.setenv(resources.LIMIT_VARIABLE, "lots")
    with pytest.raises(SceneError, match="RAYCASTER_MEMORY_LIMIT: expected a size such as 2G"):
        resources.available_memory()


def test_the_machine_reports_its_memory():
    limit, source = resources.available_memory()
    assert limit is not None and limit > 2**20, "no MemAvailable in /proc/meminfo?"
    assert source in ("available memory", "this container's memory limit")


def test_a_render_too_large_for_the_machine_is_refused_before_any_work(monkeypatch):
    scene = parse_scene(TINY)
    # Would fail loudly if the render had started: nothing is tessellated or traced.
    monkeypatch.setattr(sys.modules["raycaster.render"], "prepare", lambda *a, **k: pytest.fail("prepare() ran"))
    with pytest.raises(SceneError) as info:
        render(scene, 200_000, 200_000, 1, 2)
    message = str(info.value)
    assert message.startswith("image: 200000 x 200000 pixels at 1 sample per pixel need about 4.4 TiB of memory, ")
    assert re.search(r"more than the [\d.]+ [KMGT]iB of (available memory|this container's memory limit); ", message)


def test_samples_too_many_for_the_machine_are_refused(monkeypatch):
    monkeypatch.setenv(resources.LIMIT_VARIABLE, "1G")
    with pytest.raises(SceneError) as info:
        render(parse_scene(TINY), 64, 48, 10**7, 1)
    assert str(info.value) == (
        "image: 64 x 48 pixels at 10000000 samples per pixel need about 305.2 GiB of memory, "
        f"more than the 1.0 GiB of the {resources.LIMIT_VARIABLE} setting; lower the width, height or samples"
    )


def test_a_render_that_fits_the_limit_runs(monkeypatch):
    monkeypatch.setenv(resources.LIMIT_VARIABLE, "64M")
    frame = render(parse_scene(TINY), 16, 8, 1, 1)
    assert frame.color.shape == (8, 16, 3)
