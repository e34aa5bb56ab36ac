"""Speed against accuracy: sweep the renderer's knobs and measure both.

Run from the repository root (matplotlib comes with ``pip install '.[bench]'``)::

    python benchmarks/speed_accuracy.py            # about 2 minutes on 2 cores; writes docs/
    python benchmarks/speed_accuracy.py --quick    # a smoke test at low resolution, to a temp dir

Knobs (each a curve): the tessellation tolerance, with exact and with interpolated
("smooth") normals; samples per pixel; Embree's robust mode; recentring the BVH at
a 1e7 offset. For every point: the time to an image (tessellation + BVH build +
render, median of several runs), rays per second of the render alone, and the
mean and 99.9th-percentile absolute error of the beauty against the analytic
reference (:mod:`raycaster.reference`) over *every* pixel, outlines included.
The samples curve is measured against a 64-sample reference, so that
anti-aliasing shows; the other curves against a reference through the very same
rays (one per pixel centre), so that only geometry and shading error remain.

Writes ``speed-vs-accuracy.png`` and ``speed-vs-accuracy.md`` (the table, with the
machine it ran on), and the before/after images of the 1e7 offset.
"""

from __future__ import annotations

import argparse
import copy
import os
import platform
import statistics
import sys
import tempfile
import time
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import raycaster  # noqa: E402
from raycaster.accel import Accelerator  # noqa: E402
from raycaster.reference import compare, render_reference  # noqa: E402

SCENE = ROOT / "scenes" / "primitives.toml"
OFFSET = 1e7 * np.array([1.0, -0.6, 0.3])


@dataclass
class Point:
    curve: str
    setting: str
    seconds: float  # tessellation + BVH + render, median
    render_seconds: float  # render alone, median
    rays: int
    triangles: int
    mae: float
    p999: float
    mismatch: float
    default: bool = False
    extra: dict = field(default_factory=dict)

    @property
    def rays_per_second(self) -> float:
        return self.rays / self.render_seconds


def machine() -> dict:
    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "cpu": cpu,
        "cores": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "embreex": metadata.version("embreex"),
        "os": platform.platform(),
    }


def timed(scene, width, height, samples, repeats, **prepare_options):
    """Median (total, render-only) seconds and the last (frame, prepared)."""
    totals, renders = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        prep = raycaster.prepare(scene, width, height, **prepare_options)
        t1 = time.perf_counter()
        frame = raycaster.render(scene, width, height, samples, prepared=prep)
        t2 = time.perf_counter()
        totals.append(t2 - t0)
        renders.append(t2 - t1)
    return statistics.median(totals), statistics.median(renders), frame, prep


def with_normals(scene, mode: str):
    s = copy.deepcopy(scene)
    for obj in s.objects:
        obj.normals = mode
    return s


def edge_crack_rate(robust: bool, trials: int) -> float:
    """Fraction of rays aimed at shared edges and vertices of an icosphere that miss its front."""
    import trimesh

    from raycaster.transform import rotate

    mesh = trimesh.creation.icosphere(subdivisions=3)
    wrong = total = 0
    for trial in range(trials):
        r = rotate(np.random.default_rng(trial).normal(size=3), 37.0 * (trial + 1))[:3, :3]
        verts = np.asarray(mesh.vertices @ r.T, dtype=np.float32).astype(np.float64)
        turned = trimesh.Trimesh(verts, mesh.faces, process=False)
        eye = np.array([0.3, -0.2, 3.7])
        to_eye = eye - turned.triangles_center
        facing = np.einsum("ij,ij->i", turned.face_normals, to_eye) > 0.2 * np.linalg.norm(to_eye, axis=1)
        adj = turned.face_adjacency
        edges = turned.face_adjacency_edges[facing[adj[:, 0]] & facing[adj[:, 1]]]
        s = np.linspace(0.05, 0.95, 19)[None, :, None]
        points = (verts[edges[:, 0]][:, None] * (1 - s) + verts[edges[:, 1]][:, None] * s).reshape(-1, 3)
        inner = np.array([facing[row[row >= 0]].all() for row in turned.vertex_faces])
        points = np.vstack([points, verts[inner]])
        accel = Accelerator([((verts - eye).astype(np.float32), mesh.faces.astype(np.int32))], robust=robust)
        d = points - eye
        dist = np.linalg.norm(d, axis=1)
        hits = accel.intersect(np.zeros_like(d), d / dist[:, None])
        wrong += int((~(hits.mask & (np.abs(hits.t - dist) < 1e-4 * dist))).sum())
        total += len(dist)
    return wrong / total


def pareto(points: list[Point]) -> list[Point]:
    """Points no other point beats on both time and mean error."""
    front = []
    for p in points:
        if not any(
            (q.seconds <= p.seconds and q.mae <= p.mae) and (q.seconds < p.seconds or q.mae < p.mae) for q in points
        ):
            front.append(p)
    return sorted(front, key=lambda p: p.seconds)


def run(args) -> tuple[list[Point], list[Point], dict]:
    width, height = (160, 120) if args.quick else (320, 240)
    repeats = 2 if args.quick else 7
    ref_samples = 16 if args.quick else 64
    base = raycaster.load_scene(SCENE)
    default_tol = base.image.tessellation_tolerance
    info = {"width": width, "height": height, "repeats": repeats, "ref_samples": ref_samples}

    # Warm up (first Embree scene, numpy caches) so the first point is not penalised.
    timed(base, width, height, 1, 3)
    timed(base, width, height, 4, 1)

    ref1, labels1 = render_reference(base, width, height, 1)
    t0 = time.perf_counter()
    ref_many, labels_many = render_reference(base, width, height, ref_samples)
    info["reference_seconds"] = time.perf_counter() - t0

    geometry: list[Point] = []
    tolerances = [4, 1, 0.25, 0.05] if args.quick else [8, 4, 2, 1, 0.5, 0.25, 0.1, 0.05, 0.02]
    for mode, label in (("auto", "tolerance, exact normals"), ("smooth", "tolerance, interpolated normals")):
        for tol in tolerances:
            scene = with_normals(base, mode)
            scene.image.tessellation_tolerance = tol
            total, render, frame, prep = timed(scene, width, height, 1, repeats)
            acc = compare(frame, ref1, labels1)
            geometry.append(
                Point(label, f"{tol:g} px", total, render, width * height, prep.triangle_count, acc.mae_all,
                      acc.p999_all, acc.mismatch, default=(mode == "auto" and tol == default_tol),
                      extra={"depth_rel": acc.depth_rel, "mae_inner": acc.mae})
            )  # fmt: skip
            print(f"{label:34s} {tol:6g} px  {prep.triangle_count:7d} tris  {1e3 * total:7.1f} ms  {acc}", flush=True)

    # Robust mode on *is* the default setting: reuse that measurement rather than
    # timing the same configuration twice, whose noise alone would let one copy
    # "dominate" the other on the Pareto front.
    default = next(p for p in geometry if p.default)
    for robust in (True, False):
        cracks = edge_crack_rate(robust, 2 if args.quick else 6)
        if robust:
            geometry.append(
                Point("Embree robust mode", "on", default.seconds, default.render_seconds, width * height,
                      default.triangles, default.mae, default.p999, default.mismatch, extra={"crack_rate": cracks})
            )  # fmt: skip
            print(f"robust=True: the default point above, edge/vertex rays wrong {100 * cracks:.3f}%", flush=True)
            continue
        total, render, frame, prep = timed(base, width, height, 1, repeats, robust=robust)
        acc = compare(frame, ref1, labels1)
        geometry.append(
            Point("Embree robust mode", "off", total, render, width * height,
                  prep.triangle_count, acc.mae_all, acc.p999_all, acc.mismatch, extra={"crack_rate": cracks})
        )  # fmt: skip
        print(f"robust={robust}: {1e3 * total:.1f} ms, edge/vertex rays wrong {100 * cracks:.3f}%  {acc}", flush=True)

    far = base.translated(OFFSET)
    ref_far, labels_far = render_reference(far, width, height, 1)
    for recenter in (True, False):
        total, render, frame, prep = timed(far, width, height, 1, repeats, recenter=recenter)
        acc = compare(frame, ref_far, labels_far)
        geometry.append(
            Point("recentring at 1e7 offset", "on" if recenter else "off", total, render, width * height,
                  prep.triangle_count, acc.mae_all, acc.p999_all, acc.mismatch)
        )  # fmt: skip
        print(f"recenter={recenter}: {1e3 * total:.1f} ms  {acc}", flush=True)
        if not args.quick:
            raycaster.write_image(frame, args.out / f"offset-1e7-recentring-{'on' if recenter else 'off'}.png")

    sampling: list[Point] = []
    spps = [1, 4, 16] if args.quick else [1, 2, 4, 9, 16, 32, 64]
    for spp in spps:
        total, render, frame, prep = timed(base, width, height, spp, max(2, repeats // (1 + spp // 16)))
        acc = compare(frame, ref_many, labels_many)
        sampling.append(
            Point("samples per pixel", f"{spp} spp", total, render, width * height * spp, prep.triangle_count,
                  acc.mae_all, acc.p999_all, acc.mismatch, default=(spp == 1))
        )  # fmt: skip
        print(f"samples {spp:3d}: {1e3 * total:7.1f} ms  {acc}", flush=True)
    return geometry, sampling, info


def plot(geometry, sampling, info, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(13, 5.2))
    panels = (
        (axes[0], geometry, "error against the analytic reference through the same rays"),
        (axes[1], sampling, f"error against a {info['ref_samples']}-sample analytic reference"),
    )
    markers = iter("osD^vP")
    for ax, points, title in panels:
        curves = dict.fromkeys(p.curve for p in points)
        for curve in curves:
            pts = [p for p in points if p.curve == curve]
            ax.plot([1e3 * p.seconds for p in pts], [max(p.mae, 1e-9) for p in pts], marker=next(markers), label=curve)
            for p in pts:
                ax.annotate(p.setting, (1e3 * p.seconds, max(p.mae, 1e-9)), fontsize=7, xytext=(3, 3),
                            textcoords="offset points")  # fmt: skip
        front = pareto(points)
        ax.step([1e3 * p.seconds for p in front], [max(p.mae, 1e-9) for p in front], where="post", color="k",
                lw=1, ls="--", label="Pareto front")  # fmt: skip
        ax.scatter([1e3 * p.seconds for p in front], [max(p.mae, 1e-9) for p in front], s=120, facecolors="none",
                   edgecolors="k")  # fmt: skip
        for p in points:
            if p.default:
                ax.scatter([1e3 * p.seconds], [max(p.mae, 1e-9)], marker="*", s=260, color="gold", edgecolors="k",
                           zorder=5, label="renderer default")  # fmt: skip
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("time to image, ms (tessellation + BVH + render; median)")
        ax.set_ylabel("mean absolute error of the beauty, all pixels")
        ax.set_title(title, fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"raycaster speed vs accuracy: scenes/primitives.toml at {info['width']}x{info['height']}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def table(geometry, sampling, info, mach, command: str) -> str:
    front = {id(p) for p in pareto(geometry)} | {id(p) for p in pareto(sampling)}
    lines = [
        "# Speed vs accuracy: the numbers",
        "",
        f"Written by `{command}` (see [accuracy.md](accuracy.md#the-speed-vs-accuracy-chart)).",
        "",
        f"- Machine: {mach['cpu']}, {mach['cores']} cores available; {mach['os']}",
        f"- Python {mach['python']}, numpy {mach['numpy']}, embreex {mach['embreex']}",
        f"- Scene: `scenes/primitives.toml` at {info['width']}x{info['height']}; times are medians of "
        f"{info['repeats']} runs (fewer at high sample counts), all threads; the {info['ref_samples']}-sample "
        f"reference took {info['reference_seconds']:.1f} s.",
        "- Errors are absolute, in linear beauty units, over **all** pixels (outlines included): mean, and the "
        "99.9th percentile of each pixel's largest channel error. *Mismatch*: coverage that differs from the "
        "reference, as a fraction of the pixels. **P**: on the Pareto front; **D**: the renderer's default.",
        "",
        "| knob | setting | triangles | time to image (ms) | render (ms) | Mrays/s | MAE | p99.9 | mismatch | notes |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    for p in geometry + sampling:
        notes = []
        if "crack_rate" in p.extra:
            notes.append(f"edge/vertex rays wrong: {100 * p.extra['crack_rate']:.3f} %")
        if "depth_rel" in p.extra:
            notes.append(f"Z rel. err (inner) {p.extra['depth_rel']:.1e}")
        flags = ("P" if id(p) in front else "") + (" D" if p.default else "")
        lines.append(
            f"| {p.curve} | {p.setting} {flags.strip()} | {p.triangles} | {1e3 * p.seconds:.1f} | "
            f"{1e3 * p.render_seconds:.1f} | {p.rays_per_second / 1e6:.2f} | {p.mae:.2e} | {p.p999:.2e} | "
            f"{100 * p.mismatch:.3f} % | {'; '.join(notes)} |"
        )
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="low resolution, few points: a smoke test")
    parser.add_argument("--out", type=Path, default=None, help="output folder (default: docs/, or a temp dir)")
    args = parser.parse_args(argv)
    if args.out is None:
        args.out = Path(tempfile.mkdtemp(prefix="speed-accuracy-")) if args.quick else ROOT / "docs"
    args.out.mkdir(parents=True, exist_ok=True)
    mach = machine()
    print("machine:", ", ".join(f"{k} {v}" for k, v in mach.items()), flush=True)
    geometry, sampling, info = run(args)
    command = "python benchmarks/speed_accuracy.py" + (" --quick" if args.quick else "")
    plot(geometry, sampling, info, args.out / "speed-vs-accuracy.png")
    (args.out / "speed-vs-accuracy.md").write_text(table(geometry, sampling, info, mach, command))
    print(f"wrote {args.out / 'speed-vs-accuracy.png'} and {args.out / 'speed-vs-accuracy.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
