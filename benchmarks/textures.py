"""What texture maps cost (issue 15), and that an untextured render costs what it did.

    python benchmarks/textures.py                      # the textured scene against itself untextured
    python benchmarks/textures.py --against ../main    # untextured renders, this tree against another, alternating
    python benchmarks/textures.py --quick              # smoke test (small sizes, one repeat)

1. ``scenes/textured.toml`` at 1024 x 768, 1 thread, CPU seconds (``process_time``,
   less disturbed by other jobs than wall time), median of repeats: as it is;
   with its texture maps removed (the same geometry, UVs and all, rendered by
   the fused loops); and untextured on the staged path (``fuse=False``), the
   path a textured scene takes, so that the texture's own share shows.
2. ``--against TREE``: the engine benchmark's view (a 1024 x 1024 view of an
   81,920-triangle icosphere, ``benchmarks/throughput.py``'s scene) rendered by
   each tree's own ``raycaster`` in its own process, the trees alternating for
   ``--rounds`` rounds, so that a neighbour's load falls on both alike.

Prints Markdown tables (docs/performance.md pastes them).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def cpu_median(fn, repeats: int) -> float:
    runs = []
    for _ in range(repeats):
        start = time.process_time()
        fn()
        runs.append(time.process_time() - start)
    return float(np.median(runs))


def textured_cost(width: int, height: int, repeats: int) -> None:
    sys.path.insert(0, str(ROOT))
    import raycaster
    from raycaster import RenderOptions

    path = ROOT / "scenes" / "textured.toml"
    scene, plain = raycaster.load_scene(path), raycaster.load_scene(path)
    for obj in plain.objects:
        mats = obj.shape.triangles.materials
        mats[:] = [dataclasses.replace(m, ambient_map=None, diffuse_map=None, specular_map=None) for m in mats]
    staged = RenderOptions(fuse=False)
    cases = {
        "textured (staged path, texel lookups)": (scene, None),
        "maps removed (fused loops)": (plain, None),
        "maps removed, staged path (`fuse=False`)": (plain, staged),
    }
    for s, options in cases.values():
        for spp in (1, 4):
            raycaster.render(s, 64, 48, spp, 1, options=options)  # load the compiled loops
    print(f"## `scenes/textured.toml`, {width}x{height}, 1 thread, CPU seconds (median of {repeats})\n")
    print("| render | 1 spp | 4 spp | 1 spp / maps removed | 4 spp / maps removed |")
    print("| --- | ---: | ---: | ---: | ---: |")
    times = {
        label: [
            cpu_median(lambda s=s, o=o, n=n: raycaster.render(s, width, height, n, 1, options=o), repeats)
            for n in (1, 4)
        ]
        for label, (s, o) in cases.items()
    }
    base = times["maps removed (fused loops)"]
    for label, (one, four) in times.items():
        print(f"| {label} | {one:.3f} | {four:.3f} | {one / base[0]:.2f} | {four / base[1]:.2f} |")
    print()


def untextured_one(tree: Path, size: int, repeats: int) -> None:
    """In a process of its own: the engine view rendered by ``tree``'s raycaster; JSON on stdout."""
    sys.path.insert(0, str(tree / "benchmarks"))
    from throughput import icosphere, mesh_scene  # puts tree's root first on the path

    import raycaster

    scene = mesh_scene(icosphere(6), size, size)
    for spp in (1, 4):  # load both paths' compiled loops before timing
        raycaster.render(scene, size, size, spp, 1)
    out = {
        f"{spp} spp": cpu_median(lambda spp=spp: raycaster.render(scene, size, size, spp, 1), repeats) for spp in (1, 4)
    }
    walls = []
    for _ in range(3 * repeats):  # the natural call on both cores, by the clock
        start = time.perf_counter()
        raycaster.render(scene, size, size, 1, 2)
        walls.append(time.perf_counter() - start)
    out["wall"] = float(np.median(walls))
    out["raycaster"] = str(Path(raycaster.__file__).resolve().parent.parent)
    print(json.dumps(out))


def against(other: Path, size: int, repeats: int, rounds: int) -> None:
    trees = {"other": other.resolve(), "this": ROOT}
    runs: dict[str, dict[str, list[float]]] = {k: {"1 spp": [], "4 spp": [], "wall": []} for k in trees}
    for _ in range(rounds):
        for key, tree in trees.items():
            done = subprocess.run(
                [sys.executable, __file__, "--one", str(tree), "--size", str(size), "--repeats", str(repeats)],
                capture_output=True, text=True, check=True,
            )  # fmt: skip
            result = json.loads(done.stdout.strip().splitlines()[-1])
            assert Path(result["raycaster"]) == tree, (result["raycaster"], tree)  # each tree's own code
            for column in ("1 spp", "4 spp", "wall"):
                runs[key][column].append(result[column])
    print(f"## Untextured: {size}x{size} icosphere (81,920 triangles)")
    print(f"1 thread, CPU seconds (median of {repeats} renders a process), and 1 spp on 2 threads by the clock")
    print(f"(median of {3 * repeats}); {rounds} processes a tree, alternating\n")
    print("| tree | column | each round | median |")
    print("| --- | --- | --- | ---: |")
    columns = {"1 spp": "1 spp, 1 thread, CPU", "4 spp": "4 spp, 1 thread, CPU", "wall": "1 spp, 2 threads, wall"}
    for key, tree in trees.items():
        for column, label in columns.items():
            times = runs[key][column]
            print(f"| {tree} | {label} | {', '.join(f'{t:.3f}' for t in times)} | {np.median(times):.3f} |")
    ratio = {c: np.median(runs["this"][c]) / np.median(runs["other"][c]) for c in columns}
    print("\nthis / other: " + ", ".join(f"{columns[c]} {r:.3f}" for c, r in ratio.items()) + "\n")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="small sizes, one repeat, for a smoke test")
    parser.add_argument("--against", type=Path, help="another checkout to compare untextured renders with")
    parser.add_argument("--rounds", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=None)
    parser.add_argument("--size", type=int, default=1024)
    parser.add_argument("--one", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    repeats = args.repeats or (1 if args.quick else 5)
    if args.one is not None:
        untextured_one(args.one, args.size, repeats)
        return
    if args.against is not None:
        against(args.against, 128 if args.quick else args.size, repeats, 1 if args.quick else args.rounds)
        return
    textured_cost(*((128, 96) if args.quick else (1024, 768)), repeats)


if __name__ == "__main__":
    main()
