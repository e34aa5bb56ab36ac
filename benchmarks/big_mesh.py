"""A big mesh from file to image, as whole processes: raycaster against Mitsuba 3.

    python benchmarks/big_mesh.py              # 5,242,880 triangles, 3 rounds, about 2 minutes on 2 cores
    python benchmarks/big_mesh.py --quick      # a smoke test: a 20,480-triangle icosphere, 1 round
    python benchmarks/big_mesh.py --no-numba   # raycaster's numpy path (RAYCASTER_NUMBA=0)

The mesh is the icosphere of ``throughput.py``'s load table at level 9, a binary
PLY without normals, as a scan usually comes (``--ply`` takes another file).
Both renderers read it, build their BVH, render a 1024 x 1024 image at 1 sample
per pixel from the same camera and write an EXR, each as a whole process started
afresh, alternately, ``--rounds`` times each after one untimed warm-up run each
(numba's on-disk cache, the file in the page cache), each run's wall clock and
CPU seconds (user + system over all its threads: what it needed, whatever else
the shared machine was running):

- ``raycaster render scene.toml -o out.exr``: a TOML scene with ``shape = "mesh"``
  pointing at the file (the command takes scene files, not meshes); it computes
  crease-preserving smooth normals, since the file has none.
- Mitsuba 3 ``scalar_rgb``: the file as a ``ply`` shape (Mitsuba computes smooth
  vertex normals for a file without them), a ``perspective`` sensor at the same
  eye and vertical field of view, the ``direct`` integrator, 1 spp, box filter,
  written with ``mi.util.write_bitmap``. Skipped, saying so, if not installed
  (``pip install -e '.[bench]'``).

Then raycaster's time split, in one process, by ``time.perf_counter`` around the
functions the command calls: the file check, the read (numpy's, for a plain
binary PLY; trimesh's otherwise), the checks, the smooth normals and assembling
the triangle set each timed alone, then the whole load as the command does it
(``load_scene``, which returns while a worker thread computes the normals),
``prepare`` (the BVH, built meanwhile, then our arrays, which wait for the
normals), the render (into memory) and the EXR write, and the streamed
render-and-write the command does. Prints Markdown tables
(``docs/performance.md``, "Big meshes").
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

EYE, FOV, LIGHT = (0.0, 0.0, 3.2), 45.0, (3.0, 4.0, 5.0)  # throughput.py's view
SIZE = 1024

SCENE = """\
[image]
width = {size}
height = {size}

[camera]
eye = [{eye[0]}, {eye[1]}, {eye[2]}]
look_at = [0, 0, 0]
fov = {fov}

[materials.m]
ambient = [0.1, 0.1, 0.1]
diffuse = [0.7, 0.5, 0.3]
specular = [0.5, 0.5, 0.5]
shininess = 30

[[lights]]
type = "point"
position = [{light[0]}, {light[1]}, {light[2]}]
ambient = [0.2, 0.2, 0.2]
diffuse = [1, 1, 1]
specular = [1, 1, 1]

[[objects]]
shape = "mesh"
file = {ply!r}
material = "m"
"""

MITSUBA = """
import sys
import mitsuba as mi

mi.set_variant("scalar_rgb")
ply, out, size = sys.argv[1], sys.argv[2], int(sys.argv[3])
eye, fov, light = {eye!r}, {fov!r}, {light!r}
scene = mi.load_dict({{
    "type": "scene",
    "integrator": {{"type": "direct"}},
    "sensor": {{
        "type": "perspective", "fov": fov, "fov_axis": "y",
        "to_world": mi.ScalarTransform4f().look_at(origin=eye, target=(0, 0, 0), up=(0, 1, 0)),
        "film": {{"type": "hdrfilm", "width": size, "height": size, "rfilter": {{"type": "box"}}}},
        "sampler": {{"type": "independent", "sample_count": 1}},
    }},
    "light": {{"type": "point", "position": light, "intensity": {{"type": "rgb", "value": 10.0}}}},
    "mesh": {{"type": "ply", "filename": ply, "bsdf": {{"type": "diffuse"}}}},
}})
mi.util.write_bitmap(out, mi.render(scene, spp=1))
"""


def make_ply(path: Path, level: int) -> int:
    """Write trimesh's icosphere of ``level`` as a binary PLY without normals; returns its triangle count."""
    import trimesh

    mesh = trimesh.creation.icosphere(subdivisions=level)
    path.write_bytes(trimesh.exchange.ply.export_ply(mesh, encoding="binary", vertex_normal=False))
    return len(mesh.faces)


def mitsuba_available() -> str:
    """'' if Mitsuba 3's ``scalar_rgb`` variant can be set, else why not."""
    done = subprocess.run(
        [sys.executable, "-c", "import mitsuba as mi; mi.set_variant('scalar_rgb')"], capture_output=True, text=True
    )
    if done.returncode:
        last = (done.stderr.strip().splitlines() or ["failed"])[-1]
        return f"Mitsuba 3 scalar_rgb not available ({last})"
    return ""


def timed(command: list[str], env: dict, *, cpu: bool = False) -> float | tuple[float, dict]:
    """Wall-clock seconds of one whole process, from start to exit (and what it used, if ``cpu``); raises if it fails.

    The CPU seconds (user + system, all threads) say what the process needed
    whatever else the machine was running; the wall clock is what it took. Its
    own resource use comes from ``os.wait4`` on it alone: ``cpu`` (s), ``peak``
    (its largest resident set, MB) and ``faults`` (minor page faults: first
    touches of fresh memory, which this kind of VM makes slow).
    """
    with tempfile.TemporaryFile() as err:
        start = time.perf_counter()
        proc = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=err, env=env)
        _, status, usage = os.wait4(proc.pid, 0)
        seconds = time.perf_counter() - start
        proc.returncode = os.waitstatus_to_exitcode(status)  # reaped here: Popen must not wait again
        if proc.returncode:
            err.seek(0)
            text = err.read().decode(errors="replace")
            raise RuntimeError(f"{' '.join(command)} failed ({proc.returncode}):\n{text[-3000:]}")
    used = {"cpu": usage.ru_utime + usage.ru_stime, "peak": usage.ru_maxrss / 1024, "faults": usage.ru_minflt}
    return (seconds, used) if cpu else seconds


def whole_processes(folder: Path, ply: Path, rounds: int, numba: bool) -> dict:
    scene = folder / "big_mesh.toml"
    scene.write_text(SCENE.format(size=SIZE, eye=EYE, fov=FOV, light=LIGHT, ply=str(ply)))
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep))
    if not numba:
        env["RAYCASTER_NUMBA"] = "0"
    commands = {
        "raycaster": [sys.executable, "-m", "raycaster.cli", "render", str(scene), "-o", str(folder / "rc.exr"), "-q"]
    }
    skipped = mitsuba_available()
    if not skipped:
        child = folder / "mitsuba_child.py"
        child.write_text(MITSUBA.format(eye=EYE, fov=FOV, light=LIGHT))
        commands["mitsuba"] = [sys.executable, str(child), str(ply), str(folder / "mi.exr"), str(SIZE)]
    for command in commands.values():
        timed(command, env)  # warm-up, untimed
    runs: dict[str, list[float]] = {name: [] for name in commands}
    used: dict[str, list[dict]] = {name: [] for name in commands}
    for r in range(rounds):
        for name, command in commands.items():
            wall, use = timed(command, env, cpu=True)
            runs[name].append(wall)
            used[name].append(use)
            print(
                f"round {r + 1}: {name} {wall:.2f} s ({use['cpu']:.2f} CPU s, "
                f"peak {use['peak']:.0f} MB, {use['faults']:,} minor faults)",
                flush=True,
            )
    return {"runs": runs, "used": used, "skipped": skipped}


def split(ply: Path, scene_path: Path, threads: int) -> list[tuple[str, float]]:
    """raycaster's time, step by step, in this process, through the functions ``raycaster render`` calls."""
    import numpy as np

    from raycaster import film, geometry, kernels, meshcheck, meshes, parser, schedule, triangles
    from raycaster.accel import embree

    steps = []

    def step(name, fn, *args, **kwargs):
        start = time.perf_counter()
        out = fn(*args, **kwargs)
        steps.append((name, time.perf_counter() - start))
        return out

    def warm():
        # Once per process, whatever the mesh: numba's import and its first calls
        # (the cached kernels' loading), here on a tetrahedron.
        kernels.get()
        v, f = np.eye(4, 3), np.array([[0, 1, 2], [0, 2, 3], [0, 3, 1], [1, 3, 2]])
        triangles.smooth_normals_of_parts([(v, f[triangles._checked_triangles(v, f, "m")[0]])])

    # The imports, in this process already made: timed as a process of their own. (The
    # command imports trimesh only for a mesh that is not a plain binary PLY, meshcheck.read_plain_ply.)
    imports = "import raycaster.cli, raycaster.parser, OpenImageIO; raycaster.kernels.get()"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    seconds = statistics.median(timed([sys.executable, "-c", imports], env) for _ in range(3))
    steps.append(("start-up: a process importing raycaster, OpenImageIO, numba (median of 3)", seconds))
    step("numba: first calls of the mesh kernels (a tetrahedron)", warm)

    data = step("file check (`meshcheck.check_mesh_file`)", meshcheck.check_mesh_file, ply, "mesh")
    plain = meshcheck.read_plain_ply(data)
    if plain is None:
        step("read (trimesh, `process=False`)", lambda: list(meshes._geometry_parts(ply, "m")))
        (vertices, faces, *_), *_ = meshes._geometry_parts(ply, "m")
    else:
        vertices, faces = step("read (`meshcheck.read_plain_ply`: numpy, no trimesh)", meshcheck.read_plain_ply, data)
    del data, plain
    keep, ids = step("checks (`validate_triangles`)", triangles._checked_triangles, vertices, faces, "m")
    faces = faces[keep]
    ((v, f, n),) = step(
        "smooth normals, alone (the command's worker thread computes them during prepare)",
        triangles.smooth_normals_of_parts, [(vertices, faces)], positions=[ids],
    )  # fmt: skip
    step("assemble (`assemble_triangles`)", triangles.assemble_triangles, [(v, f, n, None)], flat=False)
    del vertices, faces, v, f, n
    scene = step("whole load (`load_scene`: returns while the worker computes the normals)", parser.load_scene,
                 scene_path)  # fmt: skip
    # The BVH, timed inside prepare around the class that builds it, and the wait for the normals.
    real, built = embree.ShapeBVH, []
    real_wait, waited = triangles.LoadingTriangleSet._wait, []

    def timed_bvh(*args, **kwargs):
        start = time.perf_counter()
        bvh = real(*args, **kwargs)
        built.append(time.perf_counter() - start)
        return bvh

    def timed_wait(self):
        start = time.perf_counter()
        real_wait(self)
        waited.append(time.perf_counter() - start)

    embree.ShapeBVH, triangles.LoadingTriangleSet._wait = timed_bvh, timed_wait
    try:
        step("prepare (the BVH, then our arrays)", geometry.prepare, scene, SIZE, SIZE)
    finally:
        embree.ShapeBVH, triangles.LoadingTriangleSet._wait = real, real_wait
    steps.append(("of which the BVH (`embree.ShapeBVH`; none: the embreex backend)", sum(built)))
    steps.append(("of which waiting for the normals after the BVH (`LoadingTriangleSet`)", max(waited, default=0.0)))
    frame = step("render, into memory", schedule.render, scene, SIZE, SIZE, 1, threads)
    with tempfile.TemporaryDirectory() as tmp:
        step("EXR write (`write_image`)", film.write_image, frame, Path(tmp) / "a.exr")
        del frame
        step("render and write, streamed (`render_to_file`)", schedule.render_to_file, scene, Path(tmp) / "b.exr",
             SIZE, SIZE, 1, threads)  # fmt: skip
    return steps


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a 20,480-triangle icosphere, 1 round")
    ap.add_argument("--ply", type=Path, help="use this PLY instead of making the icosphere")
    ap.add_argument("--rounds", type=int, help="timed runs of each (default 3; 1 with --quick)")
    ap.add_argument("--no-numba", action="store_true", help="raycaster without its compiled kernels")
    args = ap.parse_args(argv)
    rounds = args.rounds or (1 if args.quick else 3)
    if args.no_numba:
        os.environ["RAYCASTER_NUMBA"] = "0"  # the split, in this process
    import raycaster
    from raycaster import kernels
    from raycaster.schedule import default_threads

    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        if args.ply is not None:
            ply = args.ply.resolve()
            what = ply.name
        else:
            ply = folder / "icosphere.ply"
            level = 5 if args.quick else 9
            what = f"icosphere {level}, {make_ply(ply, level):,} triangles"
        print(
            f"raycaster {raycaster.__version__}, kernels: {'numba' if kernels.get() else 'numpy'}, "
            f"{os.cpu_count()} CPUs, {'quick' if args.quick else 'full'} run; {what}, binary PLY without normals\n"
        )
        got = whole_processes(folder, ply, rounds, numba=not args.no_numba)
        each = f"{rounds} round{'s' if rounds != 1 else ''} each"
        print(f"\n## Whole processes: {what} to a {SIZE}x{SIZE} EXR, 1 spp, alternating, {each}\n")
        print("| process | runs s | median s | CPU s (user + system) | median CPU s | peak MB | minor faults |")
        print("| --- | --- | ---: | --- | ---: | ---: | ---: |")
        names = {"raycaster": "`raycaster render scene.toml -o out.exr`",
                 "mitsuba": "Mitsuba 3 `scalar_rgb`, `direct`, 1 spp"}  # fmt: skip
        medians = {}
        for name, runs in got["runs"].items():
            medians[name] = statistics.median(runs)
            cpu = [u["cpu"] for u in got["used"][name]]
            peak = statistics.median(u["peak"] for u in got["used"][name])
            faults = statistics.median(u["faults"] for u in got["used"][name])
            print(
                f"| {names[name]} | {', '.join(f'{t:.2f}' for t in runs)} | {medians[name]:.2f} "
                f"| {', '.join(f'{t:.2f}' for t in cpu)} | {statistics.median(cpu):.2f} | {peak:.0f} | {faults:,.0f} |"
            )
        if got["skipped"]:
            print(f"| {names['mitsuba']} | skipped: {got['skipped']} | | | | | |")
        print("\n(Peak MB and minor faults: medians over the runs, each process's own, from `os.wait4`.)")
        if not got["skipped"]:
            print(f"\nMitsuba / raycaster, medians: {medians['mitsuba'] / medians['raycaster']:.2f}x")
        threads = default_threads()
        steps = split(ply, folder / "big_mesh.toml", threads)
        print(f"\n## raycaster's time, step by step, in one process ({threads} threads)\n")
        print("| step | s |")
        print("| --- | ---: |")
        for name, seconds in steps:
            print(f"| {name} | {seconds:.3f} |")


if __name__ == "__main__":
    main()
