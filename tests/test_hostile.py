"""Hostile files at bounded cost: small inputs that used to take minutes, gigabytes or a traceback.

Each class of hostile input is generated here at two or three sizes. Every test
asserts the outcome (one line and exit status 2, or a correct result) and, for
costs, that they grow no faster than linearly with the size: as a ratio between
sizes, with generous bounds, never as a wall-clock limit (the machine is
shared). ``docs/reliability.md`` lists each class, the sizes tried and the
limits.
"""

from __future__ import annotations

import subprocess
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

import raycaster
from raycaster.errors import SceneError
from raycaster.untrusted import MAX_NESTING


def run_cli(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    """The CLI as a user runs it (the child imports this checkout, as tests/test_cli.py's do)."""
    return subprocess.run(
        [sys.executable, "-m", "raycaster.cli", *args], capture_output=True, text=True, timeout=timeout
    )


#: Runs its arguments and writes their peak resident memory (KiB) to the file
#: named first. A small process of its own, because a child's ``ru_maxrss``
#: starts at the size of the process it was forked from: measured straight from
#: a pytest of several hundred MB, it would say more of pytest than of the child.
_MEASURE = """
import resource, subprocess, sys
status = subprocess.call(sys.argv[2:])
open(sys.argv[1], "w").write(str(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss))
sys.exit(status)
"""


def run_measured(args: list[str], **env: str) -> tuple[subprocess.CompletedProcess, int]:
    """The CLI in a subprocess, and its own peak resident memory in KiB."""
    import os
    import tempfile

    with tempfile.TemporaryDirectory() as scratch:
        report = Path(scratch) / "maxrss"
        proc = subprocess.run(
            [sys.executable, "-c", _MEASURE, str(report), sys.executable, "-m", "raycaster.cli", *args],
            capture_output=True, text=True, timeout=120, env={**os.environ, **env},
        )  # fmt: skip
        return proc, int(report.read_text())


def one_error_line(proc: subprocess.CompletedProcess) -> str:
    """Assert exit status 2 and one ``error:`` line without a traceback; return the line."""
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-2000:])
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr[-2000:]
    assert lines[0].startswith("error: ")
    return lines[0]


def cost(fn, *, memory: bool = False, repeat: int = 1) -> tuple[float, int]:
    """Seconds of this thread's CPU time of ``fn()`` (less disturbed by other jobs than wall time), and with
    ``memory`` its peak traced bytes (tracemalloc sees numpy's arrays too; it slows Python, so only then).

    With ``repeat``, the least time of that many runs: other jobs on the machine
    share its caches, and slow a run down but never speed one up.

    The garbage collector is paused while ``fn`` runs: its full collections
    scan every object of this process, so inside a large pytest they cost the
    loader in proportion to pytest's heap, not to the file (a test that passed
    alone failed in the full suite).

    This thread's time, not the process's: the loaders run in the calling
    thread, and in a full suite other threads of the process (a CLI test's
    daemon worker left to finish, a thread pool winding down) would be counted
    too (a ratio of 7.3x against the 2.1-2.2x per doubling measured by hand).
    """
    import gc

    best, peak = float("inf"), 0
    for _ in range(repeat):
        gc.collect()
        gc.disable()
        if memory:
            tracemalloc.start()
        start = time.thread_time()
        try:
            fn()
        except SceneError:
            pass
        finally:
            best = min(best, time.thread_time() - start)
            gc.enable()
        if memory:
            peak = max(peak, tracemalloc.get_traced_memory()[1])
            tracemalloc.stop()
    return best, peak


# -- nesting -------------------------------------------------------------------


@pytest.mark.parametrize("depth", [MAX_NESTING, 500, 5000])
def test_deeply_nested_toml_is_one_line(tmp_path, depth):
    """A value nested past the limit is refused by name; tomllib's own recursion
    (about 330 levels) never shows as a RecursionError. The top-level table is a
    level, so ``depth`` arrays make depth + 1."""
    scene = tmp_path / "deep.toml"
    scene.write_text("[image]\nwidth = 8\nx = " + "[" * depth + "]" * depth + "\n")
    line = one_error_line(run_cli("render", str(scene), "-o", str(tmp_path / "out.png")))
    assert line == (
        f"error: {scene}: image.x: arrays and tables nested {depth + 2} deep; at most {MAX_NESTING} levels are allowed"
    )
    assert not list(tmp_path.glob("*.png")) and not list(tmp_path.glob(".*"))
    with pytest.raises(SceneError, match=f"nested {depth + 2} deep"):
        raycaster.load_scene(scene)


def test_nesting_at_the_limit_is_read(tmp_path):
    """MAX_NESTING levels are allowed: the file is then refused for its unknown key, as any other."""
    depth = MAX_NESTING - 1  # arrays, under the top-level table
    scene = tmp_path / "deep.toml"
    scene.write_text("x = " + "[" * depth + "]" * depth + "\n")
    with pytest.raises(SceneError, match=r"deep.toml: x: unknown key"):
        raycaster.load_scene(scene)


@pytest.mark.parametrize("depth", [500, 2000])
def test_deeply_nested_gltf_json_is_one_line(tmp_path, depth):
    gltf = tmp_path / "deep.gltf"
    gltf.write_text('{"asset": {"version": "2.0"}, "extras": ' + "[" * depth + "]" * depth + "}")
    for command in (("render", str(gltf), "-o", str(tmp_path / "o.png")), ("probe", str(gltf), "0", "0")):
        line = one_error_line(run_cli(*command))
        assert line == (
            f"error: {gltf}: extras: arrays and objects nested {depth + 1} deep; "
            f"at most {MAX_NESTING} levels are allowed"
        )


def test_nesting_inside_strings_and_comments_does_not_count(tmp_path):
    """Brackets in strings and comments are text: a scene full of them loads."""
    scene = tmp_path / "s.toml"
    scene.write_text('# [[[[[[[[\n[[objects]]\nshape = "sphere"\nradius = 1\nname = "' + "[" * 900 + '"\n')
    assert raycaster.load_scene(scene).objects[0].name == "[" * 900


# -- costs out of proportion ---------------------------------------------------


def grid_obj(path: Path, n: int, *, usemtl: list[str] | None = None, header: str = "") -> Path:
    """An OBJ of ``n`` separate triangles (face i uses ``usemtl[i]`` when given) on a plane z = 0."""
    k = np.arange(n)
    corners = np.stack(
        [np.stack([k, k * 0, k * 0], 1), np.stack([k + 1, k * 0, k * 0], 1), np.stack([k, k * 0 + 1, k * 0], 1)], 1
    )
    lines = [header] if header else []
    lines += [f"v {x} {y} {z}" for x, y, z in corners.reshape(-1, 3)]
    for i in range(n):
        if usemtl is not None:
            lines.append(f"usemtl {usemtl[i]}")
        lines.append(f"f {3 * i + 1} {3 * i + 2} {3 * i + 3}")
    path.write_text("\n".join(lines) + "\n")
    return path


def test_distinct_usemtl_names_cost_linear_time(tmp_path):
    """20,000 distinct usemtl names without an MTL took 58 s (trimesh's
    unique_name, quadratic when no MTL names the groups). Now the names cost
    at most 3x what the same faces cost without them, at 2,000 names and at
    20,000: quadratic handling would be about 100x at 20,000. (Loading the
    plain OBJ itself grows a little faster than its size here, with Python's
    garbage collector, so it is the baseline rather than a size ratio. Names
    an MTL really defines are one group each: their cost is the next test's;
    here they are only checked to keep their materials.)"""
    from raycaster.meshes import load_mesh

    load_mesh(grid_obj(tmp_path / "warm.obj", 50, usemtl=["a"] * 50))  # imports and first-call costs
    for n in (2000, 20000):
        named = grid_obj(tmp_path / f"named{n}.obj", n, usemtl=[f"m{i}" for i in range(n)])
        plain = grid_obj(tmp_path / f"plain{n}.obj", n)
        t_plain, _ = cost(lambda plain=plain: load_mesh(plain))
        t_named, _ = cost(lambda named=named: load_mesh(named))
        assert t_named <= 3 * max(t_plain, 0.05), (n, t_plain, t_named)
    assert load_mesh(named).face_material is None  # no MTL: no materials of its own

    n = 1000
    mtl = tmp_path / "lib.mtl"
    # Kd of material i is i / n in red: a value the test can check per face.
    mtl.write_text("".join(f"newmtl m{i}\nKd {i / n} 0 0\n" for i in range(n)))
    with_mtl = grid_obj(tmp_path / "mtl.obj", n, usemtl=[f"m{i}" for i in range(n)], header=f"mtllib {mtl.name}")
    tris = load_mesh(with_mtl)
    # Each face is its own material, in file order or not: face -> red = its x-corner / n.
    red = np.array([tris.materials[m].diffuse[0] for m in tris.face_material])
    first_x = tris.vertices[tris.faces].min(axis=1)[:, 0]
    np.testing.assert_allclose(red, first_x / n)


def test_a_repeated_mtllib_is_parsed_once(tmp_path):
    """1,000 mtllib lines naming one 850 KB MTL took 160 s. The file is parsed
    once: 100 repeats cost at most twice what 10 do (they are the same work)."""
    from raycaster.meshes import load_mesh

    mtl = tmp_path / "big.mtl"
    mtl.write_text("".join(f"newmtl m{i}\nKd 0.5 0.25 0.125\nNs {i + 1}\n" for i in range(5000)))
    obj = {}
    for repeats in (10, 100):
        obj[repeats] = grid_obj(
            tmp_path / f"r{repeats}.obj", 4, usemtl=["m7"] * 4, header="\n".join(["mtllib big.mtl"] * repeats)
        )
    load_mesh(obj[10])
    t10, _ = cost(lambda: load_mesh(obj[10]))
    t100, _ = cost(lambda: load_mesh(obj[100]))
    assert t100 <= 2 * max(t10, 0.05), (t10, t100)
    m = load_mesh(obj[100]).materials[0]
    assert m.name == "m7" and m.shininess == 8 and m.diffuse.tolist() == [0.5, 0.25, 0.125]


def test_a_later_mtllib_still_overrides_an_earlier_one(tmp_path):
    """Parsed once each, but the last mention of a file still decides, as when each mention was parsed."""
    from raycaster.meshes import load_mesh

    (tmp_path / "a.mtl").write_text("newmtl x\nKd 1 0 0\n")
    (tmp_path / "b.mtl").write_text("newmtl x\nKd 0 1 0\n")
    obj = grid_obj(tmp_path / "o.obj", 1, usemtl=["x"], header="mtllib a.mtl\nmtllib b.mtl\nmtllib a.mtl")
    assert load_mesh(obj).materials[0].diffuse.tolist() == [1, 0, 0]


def zero_filled_gltf(path: Path, count: int) -> Path:
    """Three real vertices and an indices accessor of ``count`` with no bufferView (all zeros by the spec)."""
    from _gltf_build import GltfBuilder, quad

    b = GltfBuilder()
    positions, _, _ = quad()
    prim = b.primitive(positions)
    prim["indices"] = b._append("accessors", {"componentType": 5125, "count": count, "type": "SCALAR"})
    b.node(mesh=b.mesh(prim))
    return b.write(path)


def test_a_zero_filled_accessor_claiming_millions_is_refused_at_once(tmp_path):
    """A 500-byte glTF whose indices claim 67,108,864 zeros took 17 s and 3.8 GB
    and rendered. It is refused naming the accessor, and what the claim costs
    does not grow with it: 16x the count, at most 2x the peak memory."""
    from raycaster.gltf import MAX_ZERO_FILLED, load_gltf_scene

    small, large = zero_filled_gltf(tmp_path / "s.gltf", 2**22), zero_filled_gltf(tmp_path / "l.gltf", 2**26)
    assert large.stat().st_size < 1000
    line = one_error_line(run_cli("render", str(large), "-o", str(tmp_path / "o.png")))
    assert line == (
        f"error: {large}: accessors[1].count: 67108864 elements without a bufferView (all zeros) is more than "
        f"the {MAX_ZERO_FILLED} this reader allows beyond the sparse values"
    )
    _, peak_small = cost(lambda: load_gltf_scene(small), memory=True)
    _, peak_large = cost(lambda: load_gltf_scene(large), memory=True)
    assert peak_large <= 2 * max(peak_small, 2**20)
    assert peak_large < 64 * 2**20  # not the 512 MiB of 2^26 int64 indices


def test_a_zero_filled_claim_is_refused_as_such_whatever_memory_is_free(tmp_path, monkeypatch):
    """The claim is the file's fault, so its message must not depend on the machine.

    The count of 2**26 prices at 21.3 GiB of triangles; priced first, the
    refusal named this machine's free memory whenever less than that was free
    (the test above then failed in a busy suite). A limit far below the price
    stands in for a busy machine here.
    """
    from raycaster.gltf import MAX_ZERO_FILLED, load_gltf_scene

    monkeypatch.setenv("RAYCASTER_MEMORY_LIMIT", "64M")
    gltf = zero_filled_gltf(tmp_path / "z.gltf", 2**26)
    with pytest.raises(SceneError) as err:
        load_gltf_scene(gltf)
    assert str(err.value) == (
        f"{gltf}: accessors[1].count: 67108864 elements without a bufferView (all zeros) is more than "
        f"the {MAX_ZERO_FILLED} this reader allows beyond the sparse values"
    )


def test_indices_too_many_for_memory_are_refused_before_they_are_read(tmp_path, monkeypatch):
    """A count is a few bytes of JSON: it is priced before anything is expanded, like an image."""
    from raycaster.gltf import load_gltf_scene

    monkeypatch.setenv("RAYCASTER_MEMORY_LIMIT", "64M")
    gltf = zero_filled_gltf(tmp_path / "z.gltf", 2**20)  # allowed as zeros, 349,525 triangles
    with pytest.raises(SceneError) as err:
        load_gltf_scene(gltf)
    # 349525 triangles at 1 KiB each is 341.3 MiB.
    assert str(err.value) == (
        f"{gltf}: accessors[1]: 349525 triangles need about 341.3 MiB of memory to load, "
        "more than the 64.0 MiB of the RAYCASTER_MEMORY_LIMIT setting"
    )


def test_a_mesh_file_too_large_for_memory_is_refused_before_trimesh_reads_it(tmp_path, monkeypatch):
    """OBJ, PLY, STL and OFF files are priced from their own counts, as glTF accessors are."""
    from raycaster.meshes import load_mesh

    monkeypatch.setenv("RAYCASTER_MEMORY_LIMIT", "16M")
    obj = grid_obj(tmp_path / "m.obj", 20_000)
    with pytest.raises(SceneError) as err:
        load_mesh(obj, where="objects[0].file")
    # 20,000 triangles at 1 KiB each is 19.5 MiB.
    assert str(err.value) == (
        f"objects[0].file: {obj}: 20000 triangles need about 19.5 MiB of memory to load, "
        "more than the 16.0 MiB of the RAYCASTER_MEMORY_LIMIT setting"
    )
    monkeypatch.setenv("RAYCASTER_MEMORY_LIMIT", "32M")
    assert load_mesh(obj).faces.shape == (20_000, 3)


def test_repeated_mesh_objects_share_one_mesh_read_once(tmp_path):
    """200 [[objects]] of one OBJ took 3 minutes (each re-read and re-validated
    it). Objects naming one file with the same options now share one Mesh
    object, each placed by its own transform: 40 objects cost at most 3x one."""
    grid_obj(tmp_path / "m.obj", 12000)  # its load must outweigh 40 objects' own keys
    grid_obj(tmp_path / "tiny.obj", 10)

    def scene(n: int, file: str = "m.obj") -> Path:
        path = tmp_path / f"s{n}{file}.toml"
        path.write_text(
            "".join(
                f'[[objects]]\nshape = "mesh"\nfile = "{file}"\ntransform = {{ translate = [0, {2 * i}, 0] }}\n'
                for i in range(n)
            )
        )
        return path

    raycaster.load_scene(scene(1, "tiny.obj"))  # imports and first-call costs out of the way
    loaded = {}
    t1, _ = cost(lambda: raycaster.load_scene(scene(1)))
    t40, _ = cost(lambda: loaded.setdefault(40, raycaster.load_scene(scene(40))))
    assert t40 <= 3 * max(t1, 0.05), (t1, t40)
    objects = loaded[40].objects
    assert len({id(o.shape) for o in objects}) == 1
    assert [o.transform[1, 3] for o in objects] == [2.0 * i for i in range(40)]
    # Other options are another mesh: normals = "flat" is loaded on its own.
    flat = tmp_path / "flat.toml"
    flat.write_text(scene(2).read_text() + '[[objects]]\nshape = "mesh"\nfile = "m.obj"\nnormals = "flat"\n')
    assert len({id(o.shape) for o in raycaster.load_scene(flat).objects}) == 2


def test_gltf_nodes_instancing_one_mesh_share_it(tmp_path):
    """200 glTF nodes instancing one mesh: one Mesh object, in mesh space, each
    node's world matrix in its object's transform; 100 nodes cost at most 3x one."""
    from _gltf_build import GltfBuilder, quaternion

    from raycaster.gltf import load_gltf_scene

    rng = np.random.default_rng(7)
    positions = rng.normal(size=(3000, 3)).astype(np.float32)
    faces = rng.integers(0, 3000, size=(6000, 3))
    faces = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])]

    def build(n: int) -> Path:
        b = GltfBuilder()
        prim = b.primitive(positions)
        prim["indices"] = b.accessor(faces.reshape(-1, 1), 5125)
        mesh = b.mesh(prim)
        for i in range(n):
            b.node(mesh=mesh, translation=[3.0 * i, 0, 0], rotation=quaternion([0, 1, 0], 10 * i))
        b.camera(type="perspective", perspective={"yfov": 0.8})
        b.node(camera=0, translation=[0, 0, 20])
        return b.write(tmp_path / f"n{n}.gltf")

    one, many = build(1), build(100)
    load_gltf_scene(one)
    t1, _ = cost(lambda: load_gltf_scene(one))
    t100, _ = cost(lambda: load_gltf_scene(many))
    assert t100 <= 3 * max(t1, 0.05), (t1, t100)
    scene = load_gltf_scene(many)
    assert len(scene.objects) == 100 and len({id(o.shape) for o in scene.objects}) == 1
    # Mesh space: the file's positions, untransformed; the placement is in each transform.
    np.testing.assert_array_equal(
        np.sort(scene.objects[0].shape.triangles.vertices, axis=0)[:1], np.sort(positions, axis=0)[:1]
    )
    angle = np.radians(10 * 7)
    expected = np.array(
        [[np.cos(angle), 0, np.sin(angle), 21.0], [0, 1, 0, 0], [-np.sin(angle), 0, np.cos(angle), 0], [0, 0, 0, 1]]
    )
    np.testing.assert_allclose(scene.objects[7].transform, expected, atol=1e-12)


# -- raycaster diff ------------------------------------------------------------


def write_png(path: Path, pixels: np.ndarray) -> Path:
    """An 8-bit PNG of (H, W, C) values in [0, 1] (C = 1 writes a greyscale file, channel Y)."""
    import OpenImageIO as oiio

    h, w, c = pixels.shape
    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), oiio.ImageSpec(w, h, c, oiio.UINT8))
    out.write_image(np.ascontiguousarray(pixels, dtype=np.float32))
    out.close()
    return path


def zeros_png(path: Path, size: int) -> Path:
    """A ``size`` x ``size`` RGB PNG of zeros, written in bands so that the test itself stays small."""
    import OpenImageIO as oiio

    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), oiio.ImageSpec(size, size, 3, oiio.UINT8))
    band = np.zeros((500, size, 3), np.uint8)
    for y in range(0, size, 500):
        out.write_scanlines(y, min(y + 500, size), 0, band[: min(500, size - y)])
    out.close()
    return path


def test_diff_of_huge_images_is_refused_from_the_headers(tmp_path):
    """Two 400 KB PNGs of 12000 x 12000 zeros drove diff to 24 GB until the
    kernel killed it. The headers are read first: refused at once, in a few
    megabytes, with a message about comparing, not rendering. (8000 x 8000
    here, under an 8 GiB limit, to keep the test fast.)"""
    a = zeros_png(tmp_path / "a.png", 8000)
    assert a.stat().st_size < 1_000_000
    proc, peak_kib = run_measured(["diff", str(a), str(a)], RAYCASTER_MEMORY_LIMIT="8G")
    line = one_error_line(proc)
    assert line == (
        f"error: diff {a} {a}: 8000 x 8000 pixels: comparing 3 channels needs about 24.3 GiB of memory, "
        "more than the 8.0 GiB of the RAYCASTER_MEMORY_LIMIT setting; compare crops of the images, or fewer "
        "channels (--channels)"
    )  # 64e6 pixels x (4 x 6 + 64 x 3 + 192) bytes = 26.1e9 bytes = 24.3 GiB
    assert peak_kib < 400 * 1024  # the 768 MB of one image decoded as float was never allocated


def test_diff_sizes_are_compared_from_the_headers(tmp_path):
    a = write_png(tmp_path / "a.png", np.zeros((4, 6, 3)))
    b = write_png(tmp_path / "b.png", np.zeros((6, 4, 3)))
    assert one_error_line(run_cli("diff", str(a), str(b))) == (
        f"error: {a} is 6x4 but {b} is 4x6: images differ in size"
    )


def test_greyscale_images_can_be_diffed(tmp_path):
    """A greyscale PNG (channel Y, or Y and A) stands for R = G = B = Y: the same
    grey as an RGB file passes; a different one fails by the exact difference."""
    grey = np.linspace(0, 1, 24).reshape(4, 6, 1)
    y = write_png(tmp_path / "y.png", grey)
    ya = write_png(tmp_path / "ya.png", np.concatenate([grey, np.ones_like(grey)], axis=2))
    rgb = write_png(tmp_path / "rgb.png", np.repeat(grey, 3, axis=2))
    for other in (ya, rgb, y):
        proc = run_cli("diff", str(y), str(other))
        assert proc.returncode == 0 and proc.stdout.strip().endswith("PASS"), proc.stdout + proc.stderr
    assert run_cli("diff", str(ya), str(ya), "--channels", "Y,A").returncode == 0
    darker = write_png(tmp_path / "d.png", np.clip(grey - 51 / 255, 0, 1))
    from raycaster.imagediff import compare_files

    result, _ = compare_files(y, darker)
    expected = np.abs(np.round(grey * 255) - np.round(np.clip(grey - 51 / 255, 0, 1) * 255)).max() / 255
    assert not result.passed and result.max_error == pytest.approx(expected, abs=1e-6)


def test_diff_says_when_linear_meets_srgb(tmp_path):
    """A render's EXR against its own PNG fails (RMSE about 0.1): the note says why."""
    from conftest import SCENES

    exr, png = tmp_path / "x.exr", tmp_path / "x.png"
    for out in (exr, png):
        assert (
            run_cli(
                "render", str(SCENES / "lecture.toml"), "-o", str(out), "--width", "40", "--height", "15"
            ).returncode
            == 0
        )
    proc = run_cli("diff", str(exr), str(png))
    assert proc.returncode == 1
    assert "note: A is linear and B is sRGB: the values are compared as stored" in proc.stdout
    assert "note:" not in run_cli("diff", str(png), str(png)).stdout


def test_negative_thresholds_are_refused_by_the_cli_and_the_library(tmp_path):
    import raycaster.imagediff as imagediff

    a = write_png(tmp_path / "a.png", np.zeros((2, 2, 3)))
    assert one_error_line(run_cli("diff", str(a), str(a), "--fail", "-1")) == (
        "error: --fail: expected a number >= 0, got -1.0"
    )
    with pytest.raises(SceneError, match="--failpercent: expected a percentage"):
        imagediff.compare_arrays(np.zeros((2, 2)), np.zeros((2, 2)), fail_percent=101)


# -- one signal stops every phase ----------------------------------------------


def stop_after(cmd: list[str], wait: float, sig: int) -> tuple[subprocess.CompletedProcess, float]:
    """Start the CLI, send ``sig`` once after ``wait`` seconds; the outcome and the seconds it took to end."""
    import os

    proc = subprocess.Popen(
        [sys.executable, "-m", "raycaster.cli", *cmd], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        time.sleep(wait)
        assert proc.poll() is None, f"it ended before the signal: {proc.communicate()}"
        os.kill(proc.pid, sig)
        sent = time.monotonic()
        out, err = proc.communicate(timeout=120)  # a hang guard
        took = time.monotonic() - sent
    finally:
        proc.kill()
    return subprocess.CompletedProcess(cmd, proc.returncode, out, err), took


#: "About a second": the main thread notices within 0.05 s; the rest is slack for
#: a machine shared with other jobs. Every step stopped here runs far longer.
PROMPT = 5.0


def test_one_signal_stops_a_long_load(tmp_path):
    """Many meshes: 60 files of 8,000 triangles each load in about half a minute;
    one SIGTERM two seconds in ends it at once (it was honoured only when the
    load ended, 163 s in one report), with nothing left behind."""
    import signal

    text = grid_obj(tmp_path / "m0.obj", 8000).read_text()
    for i in range(1, 60):
        (tmp_path / f"m{i}.obj").write_text(text)
    scene = tmp_path / "many.toml"
    scene.write_text("".join(f'[[objects]]\nshape = "mesh"\nfile = "m{i}.obj"\n' for i in range(60)))
    out = tmp_path / "out" / "o.exr"
    out.parent.mkdir()
    proc, took = stop_after(["render", str(scene), "-o", str(out)], 2.5, signal.SIGTERM)
    assert proc.returncode == 143 and proc.stderr == "terminated: no output written\n", proc.stderr[-2000:]
    assert took < PROMPT
    assert list(out.parent.iterdir()) == []


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_one_signal_stops_a_scene_that_is_a_fifo_nobody_writes(tmp_path, sig):
    """Opening a FIFO with no writer blocks for ever; SIGINT was ignored for 10 minutes."""
    import os
    import signal

    fifo = tmp_path / "scene.toml"
    os.mkfifo(fifo)
    number = getattr(signal, sig)
    proc, took = stop_after(["render", str(fifo), "-o", str(tmp_path / "o.png")], 1.5, number)
    said = {"SIGINT": "interrupted", "SIGTERM": "terminated"}[sig]
    assert proc.returncode == 128 + number and proc.stderr == f"{said}: no output written\n", proc.stderr[-2000:]
    assert took < PROMPT
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene.toml"]


def test_one_signal_stops_the_bvh_build(tmp_path):
    """200 glTF meshes of 20,000 triangles each (one accessor, read once, but 200
    shapes: 200 BVHs, 4 M triangles, to build): a SIGINT sent while the command
    says it is building the BVH ends it at once.

    The signal goes when the step is seen, not after a fixed delay: the command's
    stderr is a terminal here (a pty), where it shows the step's status line
    once the step has taken a second. (200 *instances* of one mesh, this test's
    first workload, now build one BVH in a fraction of a second.)"""
    import os
    import pty
    import select
    import signal

    from _gltf_build import GltfBuilder

    n, meshes = 100, 200
    k = np.arange(n + 1, dtype=np.float32)
    xs, ys = np.meshgrid(k, k)
    positions = np.stack([xs.ravel(), ys.ravel(), np.zeros(xs.size, np.float32)], 1)
    a = (np.arange(n)[:, None] * (n + 1) + np.arange(n)[None, :]).ravel()
    faces = np.concatenate([np.stack([a, a + 1, a + n + 2], 1), np.stack([a, a + n + 2, a + n + 1], 1)])
    b = GltfBuilder()
    prim = b.primitive(positions)
    prim["indices"] = b.accessor(faces.reshape(-1, 1), 5125)
    for i in range(meshes):
        b.node(mesh=b.mesh(dict(prim)), translation=[0, 0, -float(i)])
    gltf = b.write(tmp_path / "many.glb")
    out = tmp_path / "out" / "o.png"
    out.parent.mkdir()
    master, slave = pty.openpty()
    proc = subprocess.Popen(
        [sys.executable, "-m", "raycaster.cli", "render", str(gltf), "-o", str(out)],
        stdout=subprocess.PIPE, stderr=slave, text=True,
    )  # fmt: skip
    os.close(slave)
    seen, deadline = b"", time.monotonic() + 120  # a hang guard
    try:
        while b"building the BVH" not in seen:
            assert time.monotonic() < deadline and proc.poll() is None, f"never seen building: {seen[-500:]!r}"
            if select.select([master], [], [], 0.05)[0]:
                seen += os.read(master, 4096)
        os.kill(proc.pid, signal.SIGINT)
        sent = time.monotonic()
        proc.wait(timeout=120)
        took = time.monotonic() - sent
        while select.select([master], [], [], 0.2)[0]:
            try:
                chunk = os.read(master, 4096)
            except OSError:  # the pty closed with the process
                break
            if not chunk:
                break
            seen += chunk
    finally:
        proc.kill()
        os.close(master)
    text = seen.decode().replace("\r\n", "\n")
    assert proc.returncode == 130 and text.rstrip().endswith("interrupted: no output written"), text[-2000:]
    assert "Traceback" not in text
    assert took < PROMPT
    assert list(out.parent.iterdir()) == []


def _catches_sigterm(pid: int) -> bool:
    """Whether process ``pid`` has a handler for SIGTERM (Python sets none of its own: raycaster's is there)."""
    import signal

    try:
        with open(f"/proc/{pid}/status") as f:
            caught = next(int(line.split()[1], 16) for line in f if line.startswith("SigCgt:"))
    except (OSError, StopIteration):
        return False
    return bool(caught & (1 << (signal.SIGTERM - 1)))


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs /proc to see the child's handlers")
@pytest.mark.parametrize("after", [0.0, 0.05, 0.15])
def test_a_ctrl_c_during_start_up_prints_no_traceback(tmp_path, after):
    """While Python imports numpy and the rest (about 0.2 s), a Ctrl-C printed
    Python's traceback. From raycaster's first line on (its handler is seen in
    the child's /proc status, about 0.03 s after launch here; before that,
    Python's own start-up is Python's), it is one line and status 130."""
    import os
    import signal

    from conftest import SCENES

    proc = subprocess.Popen(
        [sys.executable, "-m", "raycaster.cli", "render", str(SCENES / "lecture.toml"), "-o", str(tmp_path / "o.png")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 60  # a hang guard
        while not _catches_sigterm(proc.pid):
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.001)
        time.sleep(after)
        os.kill(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert "Traceback" not in err
    assert proc.returncode == 130 and err == "interrupted: no output written\n", err
    assert list(tmp_path.iterdir()) == []


def test_a_signal_after_the_output_is_complete_keeps_status_0(tmp_path, monkeypatch, capsys):
    """The file is complete and in place: a signal then (here just after the
    render's signal handlers are put back) must not say "no output written" and
    exit 130, as it did."""
    import contextlib
    import os
    import signal

    from conftest import SCENES

    import raycaster.cli as cli

    out = tmp_path / "o.png"
    real = cli._signals_cancel

    @contextlib.contextmanager
    def then_a_signal():
        with real() as stops:
            yield stops
        if out.exists():
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.5)  # delivered here, to main's handler, which raises

    monkeypatch.setattr(cli, "_signals_cancel", then_a_signal)
    status = cli.main(["render", str(SCENES / "lecture.toml"), "-o", str(out), "--width", "40", "--height", "15"])
    assert status == 0 and out.exists()
    assert "no output written" not in capsys.readouterr().err


# -- an output never replaces an input ------------------------------------------


def test_diff_refuses_to_write_over_an_input(tmp_path):
    a = write_png(tmp_path / "a.png", np.zeros((2, 3, 3)))
    b = write_png(tmp_path / "b.png", np.ones((2, 3, 3)))
    before = a.read_bytes()
    link = tmp_path / "link.png"
    link.symlink_to(a)
    for out in (a, link):
        line = one_error_line(run_cli("diff", str(a), str(b), "-o", str(out)))
        said = f"is an image being compared ({a}); writing it would replace it: choose another output name"
        assert line == f"error: {out}: {said}"
    assert a.read_bytes() == before


def test_render_refuses_to_write_over_its_scene_mesh_or_material(tmp_path):
    """A scene file named like an image, an OBJ's MTL named .png, a texture its MTL names."""
    from conftest import SCENES

    scene = tmp_path / "scene.png"
    scene.write_text((SCENES / "lecture.toml").read_text())
    line = one_error_line(run_cli("render", str(scene), "-o", str(scene)))
    assert (
        line == f"error: {scene}: is the scene file ({scene}); writing it would replace it: choose another output name"
    )
    (tmp_path / "odd.png").write_text("newmtl m\nKd 1 0 0\nmap_Kd tex.exr\n")
    (tmp_path / "tex.exr").write_bytes(b"texture")
    grid_obj(tmp_path / "m.obj", 2, usemtl=["m", "m"], header="mtllib odd.png")
    toml = tmp_path / "s.toml"
    toml.write_text('[[objects]]\nshape = "mesh"\nfile = "m.obj"\n')
    for out, name in (("odd.png", "odd.png"), ("tex.exr", "tex.exr")):
        before = (tmp_path / out).read_bytes()
        line = one_error_line(run_cli("render", str(toml), "-o", str(tmp_path / out)))
        assert line == (
            f"error: {tmp_path / out}: is an input of this render ({tmp_path / name}); "
            "writing it would replace it: choose another output name"
        )
        assert (tmp_path / out).read_bytes() == before


def test_a_replaced_output_keeps_its_mode_and_a_symlink_is_followed(tmp_path):
    import stat

    from conftest import SCENES

    args = ["--width", "20", "--height", "10", "-q"]
    private = tmp_path / "private.png"
    private.write_bytes(b"old")
    private.chmod(0o600)
    assert run_cli("render", str(SCENES / "lecture.toml"), "-o", str(private), *args).returncode == 0
    assert stat.S_IMODE(private.stat().st_mode) == 0o600 and private.read_bytes()[:4] == b"\x89PNG"
    target = tmp_path / "target.png"
    target.write_bytes(b"old")
    link = tmp_path / "link.png"
    link.symlink_to(target.name)
    assert run_cli("render", str(SCENES / "lecture.toml"), "-o", str(link), *args).returncode == 0
    assert link.is_symlink() and target.read_bytes()[:4] == b"\x89PNG"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link.png", "private.png", "target.png"]


def test_temporary_outputs_are_named_recognisably(tmp_path):
    import os

    from raycaster.film import TEMP_MARK, AtomicOutput, _host

    with AtomicOutput(tmp_path / "frame.exr") as tmp:
        assert tmp.parent == tmp_path
        assert tmp.name.startswith(f".frame{TEMP_MARK}{_host()}-{os.getpid()}-") and tmp.name.endswith(".tmp.exr")
        tmp.write_bytes(b"x")
    assert [p.name for p in tmp_path.iterdir()] == ["frame.exr"]


def test_a_killed_runs_temporary_file_is_removed_by_the_next_with_care(tmp_path):
    """A render killed by SIGKILL leaves its temporary file. The next write of the
    same output removes it only if its process (on this host) is gone and it has
    not been touched for an hour; anything else is left alone."""
    import os

    from raycaster.film import STALE_SECONDS, TEMP_MARK, AtomicOutput, _host

    dead = int(Path("/proc/sys/kernel/pid_max").read_text()) + 1  # no process can have it
    old = time.time() - STALE_SECONDS - 60
    files = {
        "stale": f".frame{TEMP_MARK}{_host()}-{dead}-abc.tmp.exr",
        "recent": f".frame{TEMP_MARK}{_host()}-{dead}-def.tmp.exr",
        "alive": f".frame{TEMP_MARK}{_host()}-{os.getppid()}-ghi.tmp.exr",
        "other host": f".frame{TEMP_MARK}elsewhere-{dead}-jkl.tmp.exr",
        "other output": f".other{TEMP_MARK}{_host()}-{dead}-mno.tmp.exr",
    }
    for what, name in files.items():
        (tmp_path / name).write_bytes(b"x")
        if what != "recent":
            os.utime(tmp_path / name, (old, old))
    with AtomicOutput(tmp_path / "frame.exr") as tmp:
        tmp.write_bytes(b"new")
    left = {p.name for p in tmp_path.iterdir()}
    assert left == {"frame.exr"} | {name for what, name in files.items() if what != "stale"}


# -- smaller items ---------------------------------------------------------------


def mesh_scene(tmp_path: Path, mesh: str) -> Path:
    scene = tmp_path / "s.toml"
    scene.write_text(f'[[objects]]\nshape = "mesh"\nfile = "{mesh}"\n')
    return scene


def test_a_too_long_mtllib_name_is_one_line_with_the_prefix(tmp_path):
    """A name over 255 bytes raised a raw OSError (File name too long); it is now a missing MTL, as any other."""
    grid_obj(tmp_path / "m.obj", 1, header="mtllib " + "x" * 300 + ".mtl")
    scene = mesh_scene(tmp_path, "m.obj")
    proc = run_cli("render", str(scene), "-o", str(tmp_path / "o.png"), "--width", "8", "--height", "6")
    assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr


def test_mtl_errors_name_the_object_and_file(tmp_path):
    (tmp_path / "bad.mtl").write_text("newmtl m\nKd red\n")
    grid_obj(tmp_path / "m.obj", 1, usemtl=["m"], header="mtllib bad.mtl")
    scene = mesh_scene(tmp_path, "m.obj")
    assert one_error_line(run_cli("render", str(scene), "-o", str(tmp_path / "o.png"))) == (
        f"error: {scene}: objects[0].file: {tmp_path / 'bad.mtl'}:2: Kd: expected numbers, got 'red'"
    )


def test_an_off_face_declaring_a_million_vertices_says_so(tmp_path):
    (tmp_path / "f.off").write_text("OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n1000000 0 1 2\n")
    scene = mesh_scene(tmp_path, "f.off")
    assert one_error_line(run_cli("render", str(scene), "-o", str(tmp_path / "o.png"))) == (
        f"error: {scene}: objects[0].file: {tmp_path / 'f.off'}: face 0 declares 1000000 vertices "
        "but lists 3 indices (truncated?)"
    )


@pytest.mark.parametrize(("name", "text"), [("big.obj", "v 1e308 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\n")])
def test_huge_coordinates_give_one_line_and_no_numpy_warning(tmp_path, name, text):
    (tmp_path / name).write_text(text)
    scene = mesh_scene(tmp_path, name)
    line = one_error_line(run_cli("render", str(scene), "-o", str(tmp_path / "o.png")))
    assert "a scene must lie within 1e12 of it" in line


def test_a_negative_gltf_aspect_ratio_says_positive(tmp_path):
    from _gltf_build import GltfBuilder, quad

    b = GltfBuilder()
    pos, faces, _ = quad()
    b.node(mesh=b.mesh(b.primitive(pos, faces)))
    b.camera(type="perspective", perspective={"yfov": 0.8, "aspectRatio": -1})
    b.node(camera=0, translation=[0, 0, 3])
    gltf = b.write(tmp_path / "a.gltf")
    assert one_error_line(run_cli("render", str(gltf), "-o", str(tmp_path / "o.png"))) == (
        f"error: {gltf}: cameras[0].perspective.aspectRatio: expected a positive number, got -1.0"
    )


@pytest.mark.parametrize("case", ["points", "empty scene", "cycle"])
def test_a_gltf_with_nothing_to_render_is_an_error_not_a_black_image(tmp_path, case):
    from _gltf_build import GltfBuilder, quad

    b = GltfBuilder()
    pos, _, _ = quad()
    if case == "points":
        b.node(mesh=b.mesh(b.primitive(pos, mode=0)))
        where, what = "meshes", "the default scene's meshes hold no triangles (only points or lines)"
    elif case == "empty scene":
        b.mesh(b.primitive(pos, [[0, 1, 2]]))
        where, what = "scenes[0].nodes", "the default scene has no nodes"
    else:
        b.node(root=False, children=[1], mesh=b.mesh(b.primitive(pos, [[0, 1, 2]])))
        b.node(root=False, children=[0])
        del b.doc["scenes"], b.doc["scene"]
        where, what = "nodes", "every node is another node's child (a cycle), so no node is a root"
    gltf = b.write(tmp_path / "g.gltf")
    assert one_error_line(run_cli("render", str(gltf), "-o", str(tmp_path / "o.png"))) == (
        f"error: {gltf}: {where}: {what}: nothing to render"
    )
    assert not (tmp_path / "o.png").exists()


def test_echoed_values_are_short_and_escaped(tmp_path):
    """A 1 MB key was echoed whole, and U+202E (which reverses what follows on a terminal) raw."""
    scene = tmp_path / "s.toml"
    scene.write_text('"' + "k" * 2**20 + '" = 1\n')
    line = one_error_line(run_cli("render", str(scene), "-o", str(tmp_path / "o.png")))
    assert len(line) < 250 and "\u202e" not in line
    scene.write_text('[camera]\ntype = "\\u202Eevil\\u007F"\n')  # TOML escapes: the value holds U+202E and DEL
    line = one_error_line(run_cli("render", str(scene), "-o", str(tmp_path / "o.png")))
    assert "\u202e" not in line and "\x7f" not in line
    assert line.endswith('got "\\u202eevil\\x7f"'), line
    # A missing material among 100,000 names: the list of those defined is cut, as is the name.
    scene.write_text(
        "".join(f"[materials.m{i}]\n" for i in range(100_000))
        + '[[objects]]\nshape = "sphere"\nradius = 1\nmaterial = "'
        + "q" * 500
        + '"\n'
    )
    line = one_error_line(run_cli("render", str(scene), "-o", str(tmp_path / "o.png")))
    assert len(line) < 300 and "(defined: m0, m1, m2," in line, line


@pytest.mark.parametrize("suffix", [".toml", ".gltf"])
def test_an_integer_of_thousands_of_digits_is_one_line(tmp_path, suffix):
    """Python converts at most 4300 digits; its ValueError escaped both parsers as a traceback."""
    path = tmp_path / f"big{suffix}"
    digits = "9" * 5000
    path.write_text(f"x = {digits}\n" if suffix == ".toml" else f'{{"asset": {{"version": "2.0"}}, "x": {digits}}}')
    kind = "TOML" if suffix == ".toml" else "glTF JSON"
    assert one_error_line(run_cli("render", str(path), "-o", str(tmp_path / "o.png"))) == (
        f"error: {path}: invalid {kind}: an integer of 5000 digits (at most {sys.get_int_max_str_digits()} are read)"
    )


def test_many_distinct_missing_mtllib_names_cost_linear_time(tmp_path):
    """Each missing MTL was looked for in a list of those missing so far: quadratic in their number."""
    from raycaster.meshes import load_mesh

    objs = {
        n: grid_obj(tmp_path / f"m{n}.obj", 1, header="\n".join(f"mtllib gone{i}.mtl" for i in range(n)))
        for n in (2000, 20000)
    }
    load_mesh(objs[2000])
    t_small, _ = cost(lambda: load_mesh(objs[2000]))
    t_large, _ = cost(lambda: load_mesh(objs[20000]))
    assert t_large <= 15 * max(t_small, 0.05), (t_small, t_large)


@pytest.mark.parametrize("case", ["NUL", "too long"])
def test_a_mesh_or_buffer_name_the_system_refuses_is_one_line(tmp_path, case):
    """A NUL in a name made Python raise ValueError; a name over 255 bytes an OSError without the key path."""
    import json

    name = "a\\u0000.obj" if case == "NUL" else "a" * 300 + ".obj"
    scene = tmp_path / "s.toml"
    scene.write_text(f'[[objects]]\nshape = "mesh"\nfile = "{name}"\n')
    line = one_error_line(run_cli("render", str(scene), "-o", str(tmp_path / "o.png")))
    if case == "NUL":
        assert (
            line == f'error: {scene}: objects[0].file: expected a path, got "a\\u0000.obj" (it holds a NUL character)'
        )
    else:
        assert line.startswith(f"error: {scene}: objects[0].file: {tmp_path}/aaa") and line.endswith(
            "...: cannot read mesh file: File name too long"
        )
    gltf = tmp_path / "g.gltf"
    uri = "a\x00b.bin" if case == "NUL" else "b" * 300 + ".bin"
    doc = {
        "asset": {"version": "2.0"},
        "buffers": [{"byteLength": 4, "uri": uri}],
        "bufferViews": [{"buffer": 0, "byteLength": 4}],
        "accessors": [{"bufferView": 0, "componentType": 5126, "count": 1, "type": "SCALAR"}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}}]}],
        "nodes": [{"mesh": 0}],
        "scenes": [{"nodes": [0]}],
    }
    gltf.write_text(json.dumps(doc))
    line = one_error_line(run_cli("render", str(gltf), "-o", str(tmp_path / "o.png")))
    assert line.startswith(f"error: {gltf}: buffers[0].uri: ")
    assert ("not a file name" in line) if case == "NUL" else line.endswith(": File name too long")


def test_a_truncated_png_is_one_line_without_libpngs_own(tmp_path):
    """libpng printed ``libpng error: ...`` to stderr itself, ahead of the one line."""
    a = write_png(tmp_path / "a.png", np.linspace(0, 1, 3 * 64 * 64).reshape(64, 64, 3))
    cut = tmp_path / "cut.png"
    cut.write_bytes(a.read_bytes()[:300])
    assert one_error_line(run_cli("diff", str(cut), str(a))) == (
        f"error: {cut}: cannot read image data: Read error: hit end of file in png reader"
    )


def test_many_ascii_stl_solids_of_one_name_cost_linear_time(tmp_path):
    """trimesh names each solid uniquely by trying name_1, name_2, ... in turn: quadratic in solids of one name."""
    from raycaster.meshes import load_mesh

    solid = (
        "solid a\nfacet normal 0 0 1\nouter loop\nvertex {i} 0 0\nvertex {j} 0 0\nvertex {i} 1 0\n"
        "endloop\nendfacet\nendsolid a\n"
    )
    files = {}
    for n in (1000, 4000):
        files[n] = tmp_path / f"s{n}.stl"
        files[n].write_text("".join(solid.format(i=i, j=i + 1) for i in range(n)))
    load_mesh(files[1000])
    t_small, _ = cost(lambda: load_mesh(files[1000]), repeat=3)
    t_large, _ = cost(lambda: load_mesh(files[4000]), repeat=3)
    # 4x the solids, at most 10x the time: a quadratic cost would be 16x. (By hand
    # the ratio is 2.1-2.2x per doubling; one CI run saw 7.3x at 6x's old bound.)
    assert t_large <= 10 * max(t_small, 0.05), (t_small, t_large)
    tris = load_mesh(files[4000])
    # Every solid's triangle, each once: x-corners 0 .. 3999.
    assert sorted(tris.vertices[tris.faces].min(axis=1)[:, 0].tolist()) == list(range(4000))


def test_many_real_mtl_materials_cost_linear_time_and_match_the_whole_file(tmp_path, monkeypatch):
    """trimesh scans all the file's vertices for each material group (groups x
    vertices: 20,000 one-face groups took 4.4 s in its reader). Above 64 groups
    the OBJ goes to trimesh in batches with only the vertices each uses: 4x the
    materials cost at most 6x the time, and the mesh is the one trimesh makes of
    the whole file, face for face (with texture coordinates and normals too)."""
    import raycaster.wavefront as wavefront
    from raycaster.meshes import load_mesh

    def obj(n: int) -> Path:
        mtl = tmp_path / f"lib{n}.mtl"
        mtl.write_text("".join(f"newmtl m{i}\nKd {i / n} 0.5 0.25\n" for i in range(n)))
        lines = [f"mtllib {mtl.name}", "vt 0 0", "vt 1 0", "vt 0 1", "vn 0 0 1"]
        for i in range(n + 1):
            lines += [f"v {i} 0 0", f"v {i} 1 0"]
        for i in range(n):  # a quad per material, sharing its edge with the next one
            a = 2 * i + 1
            lines += [f"usemtl m{i}", f"f {a}/1/1 {a + 2}/2/1 {a + 3}/3/1 {a + 1}/3/1"]
        path = tmp_path / f"q{n}.obj"
        path.write_text("\n".join(lines) + "\n")
        return path

    small, large = obj(1000), obj(4000)
    load_mesh(obj(70))
    t_small, _ = cost(lambda: load_mesh(small), repeat=3)
    t_large, _ = cost(lambda: load_mesh(large), repeat=2)
    assert t_large <= 6 * max(t_small, 0.05), (t_small, t_large)

    def triangles(tris) -> list:
        corners = np.round(tris.vertices[tris.faces], 12).tolist()
        kd = [tris.materials[m].diffuse.tolist() for m in tris.face_material]
        return sorted(zip(map(str, corners), map(str, kd), strict=True))

    batched = load_mesh(small)
    monkeypatch.setattr(wavefront, "GROUPS_PER_BATCH", 10**9)
    monkeypatch.setattr(wavefront.obj_batches, "__defaults__", (10**9,))
    whole = load_mesh(small)
    assert batched.faces.shape == whole.faces.shape == (2000, 3)
    assert triangles(batched) == triangles(whole)
    np.testing.assert_allclose(np.sort(batched.normals, axis=0), np.sort(whole.normals, axis=0), atol=1e-12)
