"""Sequences (issue 14): frames per second of sweeps and turntables, and what a frame costs beyond rendering.

    python benchmarks/sequences.py            # the full tables, about 10 minutes on 2 cores
    python benchmarks/sequences.py --quick    # a smoke test: 6 small frames of a small mesh, 5M table skipped

Prints Markdown tables (docs/sequences.md is pasted from them):

1. Frames per second of a 64-frame shininess sweep and a 64-frame turntable
   of an 81,920-triangle icosphere at 640x480 (EXR, every pass): ``sync``
   (2 threads), ``local`` with 1 worker (2 threads) and 2 workers (1 thread
   each), and two hand-written loops over ``raycaster.render`` +
   ``write_image``: editing the scene in place (the best a loop can do), and
   loading the edited file afresh per frame (what issue 14 says users do; 8
   frames, rate given per frame). ``local`` is given whole (cluster start-up
   included) and steady (first frame to last).
2. The cost per frame beyond rendering: Dask's round trip of a no-op task,
   the round trip of a task returning a frame's bytes (transfer), the client's
   atomic write and manifest line, and the worker's own extra work, with the
   render times at 1 and 2 threads per frame size; from them the frame count
   at which ``local`` (2 workers) beats ``sync`` (2 threads), per frame size.
3. A turntable of a 5.2 M-triangle icosphere (``big_mesh.py``'s mesh),
   ``sync``: seconds to the first frame (load, BVH, render, write) and per
   frame after it, and the BVH builds counted by the scene cache.
4. The modelled frames per second at 10 and 100 workers for a 1,000-frame job,
   from the measured per-frame costs and Dask's documented overhead per task.

Timings are medians where repeated; the machine may be shared, so the load
average is printed with the tables.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import raycaster  # noqa: E402
from raycaster import sequence as seq  # noqa: E402

#: Dask's documented overhead per task: "Each task suffers about 1ms of overhead" (distributed.dask.org, Motivation).
DASK_TASK_OVERHEAD = 1e-3

SCENE = """
[image]
width = {width}
height = {height}

[camera]
eye = [0.6, 0.9, 3.2]
look_at = [0, 0, 0]
fov = 45

[materials.m]
ambient = [0.1, 0.1, 0.1]
diffuse = [0.7, 0.35, 0.2]
specular = [0.9, 0.9, 0.9]
shininess = 20

[[lights]]
type = "point"
position = [3, 4, 5]
ambient = [0.2, 0.2, 0.2]
diffuse = [1, 1, 1]
specular = [1, 1, 1]

[[objects]]
shape = "mesh"
file = "{mesh}"
material = "m"
"""


def make_scene(folder: Path, level: int, width: int, height: int) -> tuple[Path, int]:
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from big_mesh import make_ply

    ply = folder / f"icosphere{level}.ply"
    if not ply.exists():
        make_ply(ply, level)
    path = folder / f"scene{level}-{width}x{height}.toml"
    path.write_text(SCENE.format(width=width, height=height, mesh=ply.name))
    return path, 20 * 4**level  # an icosphere's triangles


def timed_sequence(scene: Path, out: Path, **kw) -> dict:
    """Run render_sequence; whole seconds, seconds to the first frame, steady seconds per frame after it."""
    out.mkdir(parents=True, exist_ok=True)
    marks: list[float] = []
    start = time.perf_counter()
    recs = seq.render_sequence(
        scene, out=str(out / "f{i:04d}.exr"), on_frame=lambda r: marks.append(time.perf_counter()), **kw
    )
    whole = time.perf_counter() - start
    n = len(recs)
    steady = (marks[-1] - marks[0]) / (n - 1) if n > 1 else float("nan")
    return {
        "frames": n, "whole": whole, "first": marks[0] - start, "steady": steady, "workers": recs.workers,
        "worker_seconds": statistics.median(r["seconds"] for r in recs), "recs": recs,
    }  # fmt: skip


def hand_loop_in_place(scene_path: Path, out: Path, values, turntable: bool) -> float:
    """The loop a user writes with today's library: edit the scene in place, render, write."""
    out.mkdir(parents=True, exist_ok=True)
    scene = raycaster.load_scene(scene_path)
    start = time.perf_counter()
    if turntable:
        turns = seq.turntable_edits(scene.camera, len(values))
    for k, v in enumerate(values):
        if turntable:
            scene.camera.eye, scene.camera.up = turns[k]["camera.eye"], turns[k]["camera.up"]
        else:
            scene.materials["m"].shininess = float(v)
        raycaster.write_image(raycaster.render(scene, threads=2), out / f"h{k:04d}.exr")
    return time.perf_counter() - start


def hand_loop_reload(scene_path: Path, out: Path, values) -> float:
    """The loop issue 14 describes: the scene file rewritten and loaded afresh for every frame (mesh, BVH and all)."""
    out.mkdir(parents=True, exist_ok=True)
    text = scene_path.read_text()
    start = time.perf_counter()
    for k, v in enumerate(values):
        path = scene_path.with_name(f"reload-{k}.toml")
        path.write_text(text.replace("shininess = 20", f"shininess = {float(v)!r}"))
        raycaster.write_image(raycaster.render(raycaster.load_scene(path), threads=2), out / f"r{k:04d}.exr")
    return time.perf_counter() - start


def render_time(scene_path: Path, threads: int, repeats: int, out: Path) -> float:
    """Least seconds of a frame rendered and written (render_to_file), the scene prepared already.

    The least of the repeats, not the median: other jobs on a shared machine only ever add time.
    """
    scene = raycaster.load_scene(scene_path)
    raycaster.render_to_file(scene, out, threads=threads)  # prepare and warm up
    times = []
    for k in range(repeats):
        scene.materials["m"].shininess = 10.0 + k
        t = time.perf_counter()
        raycaster.render_to_file(scene, out, threads=threads)
        times.append(time.perf_counter() - t)
    return min(times)


def worker_extra_time(scene_path: Path, repeats: int, out: Path) -> tuple[float, float]:
    """What a worker's frame function adds to render_to_file: payload look-up, edits, re-parse, temp file, read back.

    Both run in this process, interleaved, on 1 thread; the least of each (render_frame's, render_to_file's).
    """
    from raycaster.edits import SceneDocument

    doc = SceneDocument.from_file(scene_path)
    payload = seq.ScenePayload.build(doc, [doc.scene(keep=False)]).load()
    seq.install_payload(payload)
    scene = raycaster.load_scene(scene_path)
    settings = {"threads": 1}
    seq.render_frame(payload.digest, {"materials.m.shininess": 3.0}, ".exr", settings)  # build once
    raycaster.render_to_file(scene, out, threads=1)
    worker, plain = [], []
    for k in range(repeats):
        t = time.perf_counter()
        seq.render_frame(payload.digest, {"materials.m.shininess": 4.0 + k}, ".exr", settings)
        worker.append(time.perf_counter() - t)
        scene.materials["m"].shininess = 4.0 + k
        t = time.perf_counter()
        raycaster.render_to_file(scene, out, threads=1)
        plain.append(time.perf_counter() - t)
    seq.uninstall_payload(payload.digest)
    return min(worker), min(plain)


def _noop(_i: int) -> int:
    return 0


def _bytes_of(n: int, _i: int) -> bytes:
    return os.urandom(n)  # like a zip-compressed EXR: nothing for Dask's compression to find


def dask_costs(frame_bytes: int, tasks: int) -> dict:
    """Per-task costs on a local cluster of 1 process worker: medians of one task at a time, and pipelined."""
    from distributed import Client, LocalCluster

    def one_at_a_time(fn, *args, count):
        times = []
        for i in range(count):
            t = time.perf_counter()
            client.submit(fn, *args, i, pure=False).result()
            times.append(time.perf_counter() - t)
        return statistics.median(times)

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        with Client(cluster) as client:
            client.submit(_noop, -1).result()  # warm
            noop = one_at_a_time(_noop, count=tasks)
            t = time.perf_counter()
            for f in client.map(_noop, range(tasks), pure=False):
                f.result()
            piped = (time.perf_counter() - t) / tasks
            with_bytes = one_at_a_time(_bytes_of, frame_bytes, count=max(10, tasks // 4))
    make = []
    for i in range(10):
        t = time.perf_counter()
        _bytes_of(frame_bytes, i)
        make.append(time.perf_counter() - t)
    made = statistics.median(make)
    return {"noop": noop, "pipelined": piped, "with_bytes": with_bytes, "make": made,
            "transfer": with_bytes - made - noop}  # fmt: skip


def write_cost(folder: Path, data: bytes, repeats: int) -> float:
    """The client's atomic write of one frame's bytes plus its manifest line (median)."""
    log = seq._Manifest(folder / "bench-manifest.jsonl")
    times = []
    for k in range(repeats):
        t = time.perf_counter()
        sha = seq.write_frame(folder / f"w{k % 4}.exr", data)
        log.append({"frame": k, "sha256": sha})
        times.append(time.perf_counter() - t)
    log.close()
    return statistics.median(times)


def load() -> str:
    return ", ".join(f"{x:.2f}" for x in os.getloadavg())


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="6 frames at 160x120 of a small icosphere; no 5M table")
    ap.add_argument("--frames", type=int, help="frames per sequence (default 64, quick 6)")
    args = ap.parse_args(argv)
    quick = args.quick
    frames = args.frames or (6 if quick else 64)
    level = 4 if quick else 6
    width, height = (160, 120) if quick else (640, 480)
    print(f"load average before: {load()} (2 cores; other jobs may share them)\n")
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        scene, tris = make_scene(folder, level, width, height)
        values = [float(v) for v in raycaster.edits.parse_values(f"1:100:{frames}")]
        sweep = {"materials.m.shininess": values}
        # numba's compiled kernels load from its cache on a process's first render (seconds): not a sequence's cost.
        raycaster.render_to_file(raycaster.load_scene(scene), folder / "warm.exr", threads=2)

        # 1. Frames per second.
        print(f"## {frames} frames of a {tris:,}-triangle icosphere at {width}x{height}, EXR (every pass)\n")
        print("| job | how | workers x threads | whole s | frames/s whole | s to first frame | frames/s steady |")
        print("| --- | --- | --- | --- | --- | --- | --- |")
        results = {}
        for job, kw in (("sweep", {"sweeps": sweep}), ("turntable", {"turntable": frames})):
            runs = [
                ("sync", dict(scheduler="sync", threads=2), "1 x 2"),
                ("local, 1 worker", dict(scheduler="local", workers=1), "1 x 2"),
                ("local, 2 workers", dict(scheduler="local", workers=2), "2 x 1"),
            ]
            for name, opts, shape in runs:
                r = timed_sequence(scene, folder / f"{job}-{name.replace(' ', '').replace(',', '')}", **kw, **opts)
                results[(job, name)] = r
                print(
                    f"| {job} | {name} | {shape} | {r['whole']:.2f} | {r['frames'] / r['whole']:.2f} | "
                    f"{r['first']:.2f} | {1 / r['steady']:.2f} |"
                )
            t = hand_loop_in_place(scene, folder / f"{job}-hand", values, job == "turntable")
            print(f"| {job} | loop: edit in place, render, write_image | 1 x 2 | {t:.2f} | {frames / t:.2f} | | |")
            if job == "sweep":
                few = values[: min(8, frames)]
                t = hand_loop_reload(scene, folder / "reload", few)
                print(
                    f"| {job} | loop: load the edited file afresh ({len(few)} frames) | 1 x 2 | "
                    f"{t * frames / len(few):.2f} (scaled) | {len(few) / t:.2f} | | |"
                )
        rec = results[("sweep", "sync")]["recs"]
        builds = {(j, n): (r["recs"][-1].get("builds") or {}).get("bvh") for (j, n), r in results.items()}
        print(f"\nBVH builds by the last frame's worker (cumulative): {builds}")
        frame_bytes = int(statistics.median(os.path.getsize(folder / "sweep-sync" / r["file"]) for r in rec))
        print(f"load average after table 1: {load()}\n")

        # 2. Cost per frame beyond rendering, and where local beats sync.
        costs = dask_costs(frame_bytes, 40 if quick else 200)
        sample = (folder / "sweep-sync" / rec[0]["file"]).read_bytes()
        write = write_cost(folder, sample, 10 if quick else 40)
        r1 = render_time(scene, 1, 3 if quick else 5, folder / "rt1.exr")
        r2 = render_time(scene, 2, 3 if quick else 5, folder / "rt2.exr")
        w2 = results[("sweep", "local, 2 workers")]
        w_frame, w_plain = worker_extra_time(scene, 3 if quick else 7, folder / "we.exr")
        worker_extra = w_frame - w_plain  # may come out below 0: within the noise
        print(f"## Cost per frame beyond rendering ({width}x{height} EXR, {frame_bytes / 1e6:.2f} MB a frame)\n")
        print("| cost | seconds per frame | how measured |")
        print("| --- | --- | --- |")
        print(f"| Dask round trip, no-op task | {costs['noop']:.4f} | 1 local process worker, one task at a time |")
        print(f"| Dask, no-op tasks pipelined | {costs['pipelined']:.4f} | the same, {40 if quick else 200} at once |")
        print(
            f"| transfer of the frame's bytes | {costs['transfer']:.4f} | the round trip of a task returning "
            f"{frame_bytes:,} random bytes ({costs['with_bytes']:.4f}), less a no-op's and making them "
            f"({costs['make']:.4f}) |"
        )
        print(
            f"| worker: edits, re-parse, temp file, read back | {worker_extra:.4f} | render_frame "
            f"({w_frame:.4f}) less render_to_file ({w_plain:.4f}), 1 thread, in this process, least of runs |"
        )
        print(f"| render and encode, 1 thread | {r1:.4f} | render_to_file, scene prepared, least of runs |")
        print(f"| render and encode, 2 threads | {r2:.4f} | the same |")
        startup = w2["first"] - w2["worker_seconds"]
        print(
            f"| local cluster start-up, 2 workers (once) | {startup:.2f} | "
            "seconds to the first frame less its worker seconds |"
        )
        print()
        print("Where `local` (2 workers x 1 thread) beats `sync` (2 threads): per frame sync costs r2, local")
        print("(r1 + overhead) / 2 while the client's writes overlap the workers; local pays the start-up once.\n")
        print("| frame size | r1 s | r2 s | local s/frame (modelled) | local beats sync from |")
        print("| --- | --- | --- | --- | --- |")
        sizes = [(160, 120), (320, 240), (640, 480)] if not quick else [(80, 60), (160, 120)]
        if not quick:
            sizes.append((1280, 960))
        for w, h in sizes:
            sp, _ = make_scene(folder, level, w, h)
            a1 = render_time(sp, 1, 3, folder / f"s1-{w}.exr")
            a2 = render_time(sp, 2, 3, folder / f"s2-{w}.exr")
            px = (w * h) / (width * height)
            loc = (a1 + costs["pipelined"] + max(0.0, costs["transfer"]) * px + max(0.0, worker_extra)) / 2
            gain = a2 - loc
            crossover = f"{startup / gain:.0f} frames" if gain > 0 else "never (sync's threads do as well)"
            print(f"| {w}x{h} | {a1:.4f} | {a2:.4f} | {loc:.4f} | {crossover} |")
        print(f"\nload average after table 2: {load()}\n")

        # 3. The 5 M-triangle turntable.
        if not quick:
            big, big_tris = make_scene(folder, 9, 640, 480)
            n = 8
            r = timed_sequence(big, folder / "big", turntable=n, scheduler="sync", threads=2)
            b = [x.get("builds", {}) for x in r["recs"]]
            print(f"## Turntable of a {big_tris:,}-triangle icosphere, {n} frames at 640x480 EXR, sync, 2 threads\n")
            print("| seconds to the first frame | seconds per frame after it | BVH builds after frame 0 / last |")
            print("| --- | --- | --- |")
            print(f"| {r['first']:.2f} | {r['steady']:.3f} | {b[0].get('bvh')} / {b[-1].get('bvh')} |")
            print(f"\nload average after table 3: {load()}\n")

        # 4. Scaling on paper.
        n_frames = 1000
        per_frame_worker = r2 + max(0.0, worker_extra)  # remote workers of 2 threads each, like this machine
        print(f"## Modelled: a {n_frames:,}-frame job of these {width}x{height} frames on more workers\n")
        print("Each worker is taken as this machine (2 threads per frame). The client receives every frame over")
        print("its network link and writes it itself (the write measured here), and the scheduler spends Dask's")
        print("documented ~1 ms per task. Frames per second = min(W / worker s per frame, 1 / client s per frame,")
        print("1 / scheduler s per task); the job adds the measured start-up.\n")
        print("| workers | client link | limited by | frames/s | job seconds |")
        print("| --- | --- | --- | --- | --- |")
        for wk in (1, 2, 10, 100):
            for link, bytes_per_s in (("1 Gbit/s", 125e6), ("10 Gbit/s", 1250e6)):
                client_cost = write + frame_bytes / bytes_per_s
                rates = {
                    "workers": wk / per_frame_worker,
                    "client": 1 / client_cost,
                    "scheduler": 1 / DASK_TASK_OVERHEAD,
                }
                limit = min(rates, key=rates.get)
                fps = rates[limit]
                print(f"| {wk} | {link} | {limit} | {fps:.1f} | {startup + n_frames / fps:.1f} |")
        print(
            f"\nMeasured: worker s per frame {per_frame_worker:.4f} (render {r2:.4f} + worker extra "
            f"{max(0.0, worker_extra):.4f}), the client's write {write:.4f} s per frame, {frame_bytes / 1e6:.2f} MB a "
            f"frame, start-up {startup:.2f} s. Modelled: the link's transfer time ({frame_bytes / 1e6:.2f} MB at its "
            f"rate), Dask's scheduler at {DASK_TASK_OVERHEAD * 1e3:.0f} ms per task (documented)."
        )
        print(f"\nload average at the end: {load()}")


if __name__ == "__main__":
    main()
