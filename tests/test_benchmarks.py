"""Smoke tests of the benchmark scripts: each runs to the end in its ``--quick`` mode and prints finite numbers.

Nothing here asserts on a time: timings on a shared machine say nothing about
correctness, and a benchmark is what prints them (``docs/performance.md``).
Peers that are not installed (Open3D, Mitsuba 3: the ``bench`` extra) must be
reported as skipped, not crash the script.
"""

from __future__ import annotations

import math
import re
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # each runs a whole benchmark script, about 15 s

ROOT = Path(__file__).resolve().parent.parent
#: A number as the scripts print them: 0.123, 15.78, 81,920, 2.98e-07, 6.924%, 1.81x.
NUMBER = re.compile(r"^[-+]?\d[\d,]*(?:\.\d+)?(?:e[-+]?\d+)?(?:%|x faster|x)?(?: \(Mpix/s\))?$")
NON_FINITE = re.compile(r"\b(?:nan|inf|-inf)\b", re.IGNORECASE)


def run_script(name: str, *args: str, cwd: Path) -> str:
    done = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / name), *args],
        capture_output=True,
        text=True,
        timeout=900,
        cwd=cwd,
    )
    assert done.returncode == 0, f"{name} failed:\n{done.stderr[-3000:]}"
    return done.stdout


def value(cell: str) -> float:
    """The number in a printed cell ("81,920" -> 81920.0, "1.81x faster" -> 1.81, "6.9%" -> 6.9)."""
    return float(re.match(r"[-+]?\d[\d,]*(?:\.\d+)?(?:e[-+]?\d+)?", cell).group(0).replace(",", ""))


def table_rows(text: str) -> list[list[str]]:
    rows = []
    for line in text.splitlines():
        if line.startswith("|") and not set(line) <= set("|-: "):
            rows.append([c.strip() for c in line.strip("|").split("|")])
    return rows


@pytest.fixture(scope="module")
def throughput_output(tmp_path_factory) -> str:
    return run_script("throughput.py", "--quick", cwd=tmp_path_factory.mktemp("throughput"))


def test_throughput_quick_prints_every_table(throughput_output):
    out = throughput_output
    for heading in (
        "## Throughput",
        "## Time against pixels",
        "## Load and build against triangles",
        "## Peak memory",
        "## Start-up",
    ):
        assert heading in out, heading
    assert not NON_FINITE.search(out), "a non-finite number was printed"


def test_throughput_quick_numbers_are_finite_and_positive(throughput_output):
    rows = table_rows(throughput_output)
    numbers = 0
    for row in rows:
        for cell in row[1:]:
            if NUMBER.match(cell):
                x = value(cell)
                assert math.isfinite(x) and x >= 0, row
                numbers += 1
    assert numbers > 60
    by_name = {}
    for row in rows:
        by_name.setdefault(row[0], []).append(row)
    # The rows the issue asks for, each with its seconds and Mrays/s, on 1 and 2 threads.
    for what in ("bare embreex `run(output=1)`", "raycaster render, all passes",
                 "raycaster render, all passes, into a reused frame (`out=`)"):  # fmt: skip
        got = by_name[what]
        assert [r[1] for r in got] == ["1", "2"]
        for r in got:
            assert value(r[2]) > 0 and value(r[3]) > 0
    for ratio in ("render / bare embreex, 1 thread", "render / bare embreex, 2 threads",
                  "render into a reused frame / bare embreex, 1 thread",
                  "render into a reused frame / bare embreex, 2 threads",
                  "render speed-up, 2 threads over 1"):  # fmt: skip
        assert value(by_name[ratio][0][1]) > 0
    # A peer is either measured or said to be skipped.
    for peer in ("Open3D `cast_rays`", "Mitsuba 3 `scalar_rgb` `direct`, 1 spp"):
        cells = " ".join(" ".join(r) for r in by_name[peer])
        assert "skipped" in cells or all(value(r[2]) > 0 for r in by_name[peer])
    kinds = {r[0] for r in rows if len(r) == 4 and r[1].count("x") == 1}
    assert {"streamed EXR", "streamed PNG", "in memory, EXR"} <= kinds
    fits = re.findall(r"Fit, (fresh|reused) frame: seconds = (\S+) ms \+ (\S+) s x Mpix", throughput_output)
    assert len(fits) == 2 and all(math.isfinite(float(b)) for _, _, b in fits)


def test_speed_accuracy_quick_writes_its_chart_and_table(tmp_path):
    out = run_script("speed_accuracy.py", "--quick", "--out", str(tmp_path), cwd=tmp_path)
    assert not NON_FINITE.search(out)
    maes = [float(m) for m in re.findall(r"MAE (\S+)", out)]
    assert len(maes) >= 10 and all(math.isfinite(m) and m >= 0 for m in maes)
    png, md = tmp_path / "speed-vs-accuracy.png", tmp_path / "speed-vs-accuracy.md"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "|" in md.read_text()


def test_profile_render_quick_prints_its_stage_table(tmp_path):
    from raycaster import kernels

    if kernels.get() is None:
        pytest.skip("profile_render.py profiles the fused numba path; numba is absent or RAYCASTER_NUMBA=0")
    out = run_script("profile_render.py", "--quick", cwd=tmp_path)
    assert not NON_FINITE.search(out)
    rows = {r[0]: r[1:] for r in table_rows(out)}
    for stage in ("camera rays", "Embree run(output=1)", "fused kernel (surface, shading, film)", "total"):
        assert all(value(c) > 0 for c in rows[stage]), stage
    assert value(rows["bare embreex `run(output=1)`, same rays and bands"][0]) > 0
    # The cull's table: every project scene, shooting at least the pixels that hit.
    for scene in ("lecture", "mesh", "primitives", "room"):
        hit, shot, on, off = (value(c) for c in rows[scene])
        assert 0 < hit <= shot <= 100, scene
        assert on > 0 and off > 0, scene


def test_direct_stages_quick_cuts_the_loop_after_every_stage(tmp_path):
    from raycaster import kernels
    from raycaster.accel import capi

    if kernels.get() is None or not capi.available():
        pytest.skip("direct_stages.py times the direct loop: numba and Embree's C API are needed")
    out = run_script("direct_stages.py", "--quick", cwd=tmp_path)
    assert not NON_FINITE.search(out)
    rows = {r[0]: r[1:] for r in table_rows(out)}
    stages = {name: cells for name, cells in rows.items() if cells[0] != "ms" and not name.startswith("`render")}
    cumulative = [value(cells[0]) for cells in stages.values()]
    # Six cuts of the loop, the whole loop dearer than its first stage alone.
    assert len(cumulative) == 6 and all(t > 0 for t in cumulative)
    assert cumulative[-1] > cumulative[0]


def test_mesh_stages_quick_times_both_ways_and_finds_the_same_bits(tmp_path):
    from raycaster import kernels

    if kernels.get() is None:
        pytest.skip("mesh_stages.py times the compiled mesh stages: numba is needed")
    out = run_script("mesh_stages.py", "--quick", cwd=tmp_path)
    assert not NON_FINITE.search(out)
    rows = {r[0]: r[1:] for r in table_rows(out)}
    paired = [cells for cells in rows.values() if len(cells) == 4 and cells[0] != "one thread s"]
    assert len(paired) == 2
    for one, two, _, equal in paired:
        assert value(one) >= 0 and value(two) >= 0  # a small mesh's stage can round to 0.0000 s
        assert equal == "True"  # the two threads' answer is the one thread's, bit for bit
    alone = [cells for cells in rows.values() if len(cells) == 1 and cells[0] != "s"]
    assert len(alone) == 6 and all(value(c[0]) >= 0 for c in alone)


def test_fresh_memory_quick_prints_both_tables(tmp_path):
    pytest.importorskip("numba")  # it writes memory from two threads at once
    out = run_script("fresh_memory.py", "--quick", cwd=tmp_path)
    assert not NON_FINITE.search(out)
    rows = {r[0]: r[1:] for r in table_rows(out)}
    for threads in ("1", "2"):
        new, before, _ = (value(c) for c in rows[threads])
        assert new > 0 and before > 0, threads
    for variant in ("reused frame (`out=`)", "fresh frame (as shipped)", "one buffer", "faulted in on 2 threads",
                    "bands dealt from both halves", "no huge pages"):  # fmt: skip
        one, two = value(rows[variant][0]), value(rows[variant][1])
        assert one > 0 and two > 0, variant
    assert "identical, pass by pass" in out


def test_engine_quick_prints_every_table(tmp_path):
    out = run_script("engine.py", "--quick", cwd=tmp_path)
    assert not NON_FINITE.search(out)
    for heading in ("## The natural call", "## Full frame", "## Edits", "## Both backends"):
        assert heading in out, heading
    rows = {r[0]: r[1:] for r in table_rows(out)}
    assert value(rows["nothing changed"][0]) > 0 and value(rows["camera move"][0]) > 0
    # What the benchmark checks as it goes, not timings: no edit rebuilt a BVH, no
    # edited frame was stale, and the backends gave the same frame.
    if "backend embree," in out:  # embreex rebuilds its one flattened BVH when the camera moves
        assert "BVH builds during all the edits: 0." in out
    assert "Every edited frame equal to a fresh scene's: True." in out
    assert "The two frames identical, pass by pass: True." in out or "Skipped: the embree backend" in out


def test_big_mesh_quick_times_both_processes_and_the_split(tmp_path):
    out = run_script("big_mesh.py", "--quick", cwd=tmp_path)
    assert not NON_FINITE.search(out)
    rows = {r[0]: r[1:] for r in table_rows(out)}
    ours = rows["`raycaster render scene.toml -o out.exr`"]
    assert value(ours[0]) > 0 and value(ours[1]) > 0
    assert value(ours[4]) > 10 and value(ours[5]) > 0  # its own peak MB and minor faults
    # Mitsuba 3 is either timed the same way or said to be skipped.
    peer = rows["Mitsuba 3 `scalar_rgb`, `direct`, 1 spp"]
    assert "skipped" in peer[0] or (value(peer[0]) > 0 and value(peer[1]) > 0)
    for step in ("read (`meshcheck.read_plain_ply`: numpy, no trimesh)", "checks (`validate_triangles`)",
                 "smooth normals, alone (the command's worker thread computes them during prepare)",
                 "prepare (the BVH, then our arrays)",
                 "of which waiting for the normals after the BVH (`LoadingTriangleSet`)",
                 "render, into memory", "EXR write (`write_image`)"):  # fmt: skip
        assert value(rows[step][0]) >= 0, step


def test_textures_quick_prints_finite_tables(tmp_path):
    out = run_script("textures.py", "--quick", cwd=tmp_path)
    rows = table_rows(out)
    assert [r[0] for r in rows[1:]] == [
        "textured (staged path, texel lookups)",
        "maps removed (fused loops)",
        "maps removed, staged path (`fuse=False`)",
    ]
    assert all(math.isfinite(value(c)) and value(c) > 0 for r in rows[1:] for c in r[1:])
    assert not NON_FINITE.search(out)


def test_diagnostics_cost_quick_prints_both_timings(tmp_path):
    out = run_script("diagnostics_cost.py", "--quick", cwd=tmp_path)
    assert not NON_FINITE.search(out)
    rows = [line.split() for line in out.splitlines()[1:] if line.strip()]
    assert [row[0] for row in rows] == ["lecture.toml", "mesh.toml"]
    for row in rows:
        with_, without = value(row[-4]), value(row[-3])
        assert with_ > 0 and without > 0


def test_sequences_quick_prints_every_table(tmp_path):
    out = run_script("sequences.py", "--quick", cwd=tmp_path)
    for heading in ("## 6 frames of a", "## Cost per frame beyond rendering", "## Modelled: a 1,000-frame job"):
        assert heading in out, heading
    assert not NON_FINITE.search(out), "a non-finite number was printed"
    rows = table_rows(out)
    hows = {r[1] for r in rows if r[0] in ("sweep", "turntable")}
    assert {"sync", "local, 1 worker", "local, 2 workers", "loop: edit in place, render, write_image"} <= hows
    for r in rows:
        if r[0] in ("sweep", "turntable"):
            assert value(r[4]) > 0, r  # frames per second, whole job
    assert [r[0] for r in rows if r[0] in ("1", "2", "10", "100")] == ["1", "1", "2", "2", "10", "10", "100", "100"]
