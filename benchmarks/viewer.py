"""The viewer's round trip (issue 16): an edit posted, then the frame's PNG fetched, over loopback.

    python benchmarks/viewer.py            # about a minute on 2 cores
    python benchmarks/viewer.py --quick    # smoke test (tests/test_viewer.py runs it)

Starts ``raycaster view SCENE --no-browser --port 0`` as its own process (the
server a user runs) and, from this process over 127.0.0.1 with one kept-alive
connection, times 50 rounds of ``POST /api/edit`` then ``GET /api/render`` at
640 x 480 (PNG, the beauty): once editing a material's shininess, once moving
the light (50 positions along a circle, as a drag gives them). On the lecture
scene, and on the Stanford bunny (``../shared/data/stanford-bunny.obj``, in a
TOML scene written to a temporary folder with a camera framed on its bounds;
skipped when the file is absent).

Where the time goes, per round: the edit request (parse and check the edit),
the render and the PNG encoding as the server measures them (its
``Server-Timing`` header), and the rest of the render request (transfer and
HTTP, both ends). Then, in this process, the PNG encoding split into its steps
on one frame of each scene: the display transform by OpenImageIO's float path
(``film.pass_image``: exposure, clamp, its sRGB conversion) and by the table
(``film.png_pixels``, :mod:`raycaster.srgb8`, the same bytes), whether that
frame needed the writer's own rounding, the viewer's PNG (``ViewerState.encode``,
on loopback and for other machines), the CLI's (``write_image``), their sizes,
and the table's one-off cost per process.

Also the fastest round, and the server process's CPU time per round (a mean,
from /proc): on 2 cores a round cannot take less wall time than half its CPU
time, and other jobs inflate CPU time far less than wall time.

Prints Markdown tables (docs/viewer.md pastes them) and the load average, since
timings on a shared machine move with it.
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import httpx  # noqa: E402

LECTURE = ROOT / "scenes" / "lecture.toml"
BUNNY = Path(os.environ.get("RAYCASTER_SHARED_DATA", ROOT.parent / "shared" / "data")) / "stanford-bunny.obj"


def bunny_scene(folder: Path) -> Path | None:
    """A TOML scene of the bunny under one point light, the camera framed on its box; None without the file."""
    if not BUNNY.is_file():
        return None
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    with open(BUNNY) as f:
        for line in f:
            if line.startswith("v "):
                p = np.array(line.split()[1:4], float)
                lo, hi = np.minimum(lo, p), np.maximum(hi, p)
    centre, size = (lo + hi) / 2, float(np.max(hi - lo))
    eye = centre + np.array([0.0, 0.15, 1.0]) * 2.2 * size
    light = centre + np.array([-1.0, 1.5, 1.5]) * size
    import tomli_w

    scene = {
        "image": {"width": 640, "height": 480},
        "camera": {"eye": eye.tolist(), "look_at": centre.tolist(), "fov": 30},
        "materials": {
            "clay": {"ambient": [0.1, 0.08, 0.06], "diffuse": [0.7, 0.55, 0.4], "specular": [0.5] * 3, "shininess": 30}
        },
        "lights": [
            {"type": "point", "position": light.tolist(), "ambient": [0.3] * 3, "diffuse": [1] * 3, "specular": [1] * 3}
        ],
        "objects": [{"shape": "mesh", "file": str(BUNNY), "material": "clay"}],
    }
    path = folder / "bunny.toml"
    path.write_text(tomli_w.dumps(scene))
    return path


class Viewer:
    """``raycaster view`` in a subprocess, and a kept-alive client of it."""

    def __init__(self, scene: Path) -> None:
        env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "raycaster.cli", "view", str(scene), "--no-browser", "--port", "0"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        line = self.proc.stdout.readline()
        if not line.startswith("raycaster view: "):
            self.proc.kill()
            raise SystemExit(f"raycaster view did not start: {line}{self.proc.stderr.read()}")
        self.url = line.split()[2]
        self.http = httpx.Client(base_url=self.url, timeout=120)

    def close(self) -> None:
        self.http.close()
        self.proc.terminate()
        try:
            self.proc.wait(30)
        except subprocess.TimeoutExpired:
            self.proc.kill()

    def cpu_seconds(self) -> float:
        """User + system CPU time of the server process so far (Linux; 0 elsewhere)."""
        try:
            fields = Path(f"/proc/{self.proc.pid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            return 0.0
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")

    def round_trip(self, edit: dict, width: int, height: int) -> dict:
        cpu = self.cpu_seconds()
        start = time.perf_counter()
        r = self.http.post("/api/edit", json=edit)
        r.raise_for_status()
        edited = time.perf_counter()
        png = self.http.get(f"/api/render?width={width}&height={height}&pass=beauty&format=png")
        png.raise_for_status()
        done = time.perf_counter()
        assert png.content[:8] == b"\x89PNG\r\n\x1a\n"
        assert png.headers["x-raycaster-version"] == r.headers["x-raycaster-version"]
        server = dict(part.strip().split(";dur=") for part in png.headers["server-timing"].split(","))
        render, encode = float(server["render"]) / 1e3, float(server["encode"]) / 1e3
        return {
            "total": done - start,
            "edit": edited - start,
            "render": render,
            "encode": encode,
            "transfer": (done - edited) - render - encode,
            "bytes": len(png.content),
            "cpu": self.cpu_seconds() - cpu,
        }


def summarise(rows: list[dict]) -> dict:
    out = {}
    for key in ("total", "edit", "render", "encode", "transfer"):
        values = np.array([r[key] for r in rows]) * 1e3
        out[key] = (float(np.median(values)), float(np.percentile(values, 95)))
    out["kib"] = float(np.median([r["bytes"] for r in rows])) / 1024
    # The fastest round: what a round costs when no neighbour's job lands on it.
    out["fastest"] = float(min(r["total"] for r in rows)) * 1e3
    # The server's CPU time per round (its clock ticks are 10 ms: a mean over the rounds):
    # what the load of other jobs does not inflate, or much less than the wall time.
    out["cpu"] = float(np.mean([r["cpu"] for r in rows])) * 1e3
    return out


def run_scene(name: str, scene: Path, edits: int, width: int, height: int) -> list[tuple[str, str, dict]]:
    import tomllib

    data = tomllib.loads(scene.read_text())
    material = next(iter(data["materials"]))
    if "shiny_50" in data["materials"]:
        material = "shiny_50"
    light = np.array(data["lights"][0]["position"], float)
    centre = np.array(data["camera"]["look_at"], float)
    viewer = Viewer(scene)
    results = []
    try:
        for _ in range(3):  # warm: numba's cache loaded, the BVH built, the connection open
            viewer.round_trip({f"materials.{material}.shininess": 10}, width, height)
        shininess = [
            viewer.round_trip({f"materials.{material}.shininess": float(5 + (i * 37) % 200)}, width, height)
            for i in range(edits)
        ]
        radius = float(np.linalg.norm((light - centre)[[0, 2]]))
        positions = []
        for i in range(edits):
            angle = math.atan2(light[2] - centre[2], light[0] - centre[0]) + 2 * math.pi * (i + 1) / edits
            pos = [centre[0] + radius * math.cos(angle), light[1], centre[2] + radius * math.sin(angle)]
            positions.append(viewer.round_trip({"lights[0].position": pos}, width, height))
    finally:
        viewer.close()
    results.append((name, f"shininess ({material})", summarise(shininess)))
    results.append((name, "light position (a drag)", summarise(positions)))
    return results


def encode_split(scene: Path, width: int, height: int, repeats: int) -> dict:
    """The PNG encoding's steps on one frame of ``scene``, in this process (median ms)."""
    import raycaster
    from raycaster import srgb8
    from raycaster.film import pass_image, png_pixels, write_image

    frame = raycaster.render(raycaster.load_scene(scene), width, height)
    folder = Path(tempfile.mkdtemp(prefix="viewer-bench-", dir="/dev/shm" if os.path.isdir("/dev/shm") else None))
    srgb8.table()  # built once per process (timed apart below)

    def median(fn) -> float:
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            fn()
            times.append(time.perf_counter() - start)
        return float(np.median(times)) * 1e3

    try:
        from raycaster.viewer.state import PNG_LOOPBACK, PNG_NETWORK, ViewerState

        state = ViewerState.from_file(scene)
        pixels = png_pixels(frame, "beauty")
        out = {
            "display transform, OpenImageIO's float path (film.pass_image)": median(
                lambda: pass_image(frame, "beauty")
            ),
            "display transform, the table (film.png_pixels)": median(lambda: png_pixels(frame, "beauty")),
            "... of which the writer rounds (1: a value in the buffer rounds by its place)": float(
                pixels.dtype == np.float32
            ),
            "the viewer's PNG on loopback (ViewerState.encode: zlib 0, no filter, read back)": median(
                lambda: state.encode(frame, "png")
            ),
        }
        state.png_settings = PNG_NETWORK
        out["the viewer's PNG for other machines (zlib 1, up filter)"] = median(lambda: state.encode(frame, "png"))
        state.png_settings = PNG_LOOPBACK
        out["the CLI's PNG (write_image: the table, zlib 6, OpenImageIO's filters)"] = median(
            lambda: write_image(frame, folder / "b.png")
        )
        out["size, the viewer's on loopback (KiB)"] = len(state.encode(frame, "png")) / 1024
        state.png_settings = PNG_NETWORK
        out["size, the viewer's for other machines (KiB)"] = len(state.encode(frame, "png")) / 1024
        out["size, the CLI's (KiB)"] = (folder / "b.png").stat().st_size / 1024
        state.cleanup()
        # The table's one-off cost per process, built again from nothing.
        srgb8._built = False
        start = time.perf_counter()
        srgb8.table()
        out["building the table (once per process)"] = (time.perf_counter() - start) * 1e3
    finally:
        for p in folder.iterdir():
            p.unlink()
        folder.rmdir()
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="5 edits at 160 x 120: a smoke test")
    args = parser.parse_args()
    edits, width, height = (5, 160, 120) if args.quick else (50, 640, 480)
    load = os.getloadavg()
    print(f"# Viewer round trip: {edits} edits, {width} x {height} PNG, over 127.0.0.1\n")
    print(f"load average before: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} ({os.cpu_count()} cores)\n")
    with tempfile.TemporaryDirectory() as tmp:
        scenes = [("lecture", LECTURE)]
        bunny = bunny_scene(Path(tmp))
        if bunny is None:
            print(f"(bunny skipped: {BUNNY} is absent)\n")
        else:
            scenes.append(("bunny", bunny))
        results = []
        for name, path in scenes:
            results += run_scene(name, path, edits, width, height)
        print("## Round trip, ms: median / p95\n")
        print(
            "| scene | edit | total | edit request | render | PNG encode | transfer and HTTP | PNG KiB "
            "| fastest total | server CPU per round |"
        )
        print("|---|---|---|---|---|---|---|---|---|---|")
        for name, what, s in results:
            cells = " | ".join(
                f"{s[k][0]:.1f} / {s[k][1]:.1f}" for k in ("total", "edit", "render", "encode", "transfer")
            )
            print(f"| {name} | {what} | {cells} | {s['kib']:.0f} | {s['fastest']:.1f} | {s['cpu']:.0f} |")
        print("\n## The PNG encoding split, one frame, in-process (median ms)\n")
        splits = [(name, encode_split(path, width, height, 5 if args.quick else 20)) for name, path in scenes]
        print("| step | " + " | ".join(name for name, _ in splits) + " |")
        print("|---|" + "---|" * len(splits))
        for step in splits[0][1]:
            print(f"| {step} | " + " | ".join(f"{split[step]:.1f}" for _, split in splits) + " |")
    load = os.getloadavg()
    print(f"\nload average after: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")


if __name__ == "__main__":
    main()
