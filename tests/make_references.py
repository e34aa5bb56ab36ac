"""Regenerate the reference EXRs that tests/test_images.py compares renders against.

This is the only way references change, and it is never run by a test::

    python tests/make_references.py            # every scene in scenes/
    python tests/make_references.py lecture    # just one

Review every regenerated image before committing it (open the PNG previews
written beside them under tests/artifacts/references/), and say in the commit
message why the picture changed. tests/references/MANIFEST.md records, per
image, the scene, size and the commit it was rendered at.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
REFS = ROOT / "tests" / "references"
PREVIEWS = ROOT / "tests" / "artifacts" / "references"

#: Reference renders are small: the point is to catch change, quickly.
SCALE = 4


def reference_size(scene) -> tuple[int, int]:
    return max(1, scene.image.width // SCALE), max(1, scene.image.height // SCALE)


def main(names: list[str]) -> None:
    sys.path.insert(0, str(ROOT))
    import raycaster

    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=ROOT).stdout
    # A render from uncommitted code is credited to no commit: say so in the manifest.
    dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", "raycaster"],
                           capture_output=True, text=True, cwd=ROOT).stdout.strip()  # fmt: skip
    commit = commit.strip() + ("-dirty" if dirty else "")
    REFS.mkdir(parents=True, exist_ok=True)
    PREVIEWS.mkdir(parents=True, exist_ok=True)
    rows = []
    for path in sorted((ROOT / "scenes").glob("*.toml")):
        if names and path.stem not in names:
            continue
        scene = raycaster.load_scene(path)
        w, h = reference_size(scene)
        frame = raycaster.render(scene, w, h, threads=1)
        raycaster.write_image(frame, REFS / f"{path.stem}.exr")
        raycaster.write_image(frame, PREVIEWS / f"{path.stem}.png")
        rows.append(f"| `{path.stem}.exr` | `scenes/{path.name}` | {w}x{h} | {scene.image.samples} | {commit} |")
        print(f"wrote {REFS / (path.stem + '.exr')} ({w}x{h}); preview {PREVIEWS / (path.stem + '.png')}")
    manifest = REFS / "MANIFEST.md"
    old = manifest.read_text().splitlines() if manifest.exists() else []
    keep = [r for r in old if r.startswith("| `") and not any(r.startswith(n.split(" |")[0]) for n in rows)]
    lines = [
        "# Reference images",
        "",
        "Rendered by `python tests/make_references.py` and reviewed by eye before commit.",
        "Each row: the image, its scene, size, samples, and the commit the renderer was at.",
        "",
        "| image | scene | size | spp | rendered at |",
        "|---|---|---|---|---|",
        *sorted(keep + rows),
        "",
    ]
    manifest.write_text("\n".join(lines))


if __name__ == "__main__":
    main(sys.argv[1:])
