"""What the warnings of raycaster.diagnostics cost a render: the same renders with them and without.

    python benchmarks/diagnostics_cost.py [--quick]

For each scene, the least of several ``raycaster.render`` calls (a warm scene:
the BVH is built once, before timing) with the per-band statistics and the
end-of-render checks (26 rays from the eye, the lights, the bounds), then with
both replaced by no-ops. The difference is their cost. Timings on a shared
machine are noisy: the least of the runs is the honest one.
"""

from __future__ import annotations

import sys
import time
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import raycaster  # noqa: E402
from raycaster import diagnostics, schedule  # noqa: E402

SHARED = ROOT.parent / "shared" / "data"


def least(scene, width: int, height: int, runs: int) -> float:
    best = float("inf")
    for _ in range(runs):
        start = time.perf_counter()
        raycaster.render(scene, width, height)
        best = min(best, time.perf_counter() - start)
    return best


def main() -> None:
    quick = "--quick" in sys.argv
    runs = 3 if quick else 15
    cases = [("lecture.toml", SCENES_DIR / "lecture.toml", 640, 240), ("mesh.toml", SCENES_DIR / "mesh.toml", 480, 360)]
    bunny = SHARED / "stanford-bunny.obj"
    if bunny.is_file() and not quick:
        cases.append(("stanford-bunny.obj (direct)", bunny, 1280, 960))
    print(f"{'scene':<30} {'pixels':>10} {'with (ms)':>10} {'without (ms)':>13} {'cost (ms)':>10} {'cost':>7}")
    warnings.simplefilter("ignore", raycaster.RaycasterWarning)
    real_add, real_warnings = diagnostics.ImageStats.add, schedule.render_warnings
    for name, path, w, h in cases:
        scene = raycaster.load_scene(path)
        raycaster.render(scene, w, h)  # builds the BVH, compiles what it must
        with_ = least(scene, w, h, runs)
        diagnostics.ImageStats.add = lambda self, band: None
        schedule.render_warnings = lambda prep, stats: []
        try:
            without = least(scene, w, h, runs)
        finally:
            diagnostics.ImageStats.add, schedule.render_warnings = real_add, real_warnings
        cost = with_ - without
        print(f"{name:<30} {w * h:>10,} {with_ * 1e3:>10.2f} {without * 1e3:>13.2f} {cost * 1e3:>10.2f} "
              f"{100 * cost / without:>6.1f}%")  # fmt: skip


SCENES_DIR = ROOT / "scenes"

if __name__ == "__main__":
    main()
