"""Regenerate docs/gallery.md and docs/gallery/*.png: every scene in scenes/, the lecture's panels, texture maps.

Run from anywhere::

    python docs/make_gallery.py                  # the whole page
    python docs/make_gallery.py --alpha-series   # only the alpha series (a sequence), its section replaced

Each image is made by running the ``raycaster render`` command printed under it
(in this process, through :func:`raycaster.cli.main`), and the time given is that
command's wall-clock time: loading, rendering and writing the PNG. A small render
first warms up anything compiled on first use, so it is not billed to the first
scene. Images are at most :data:`MAX_WIDTH` pixels wide so the whole run stays
well under a minute.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import platform
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
OUT = DOCS / "gallery"
SCENES = ROOT / "scenes"
SCENE_SUFFIXES = (".toml", ".gltf", ".glb")
MAX_WIDTH = 480

sys.path.insert(0, str(ROOT))

from raycaster import cli  # noqa: E402
from raycaster.parser import load_scene  # noqa: E402


def size_args(scene_path: Path) -> list[str]:
    """``--width/--height`` that shrink a scene wider than MAX_WIDTH, keeping its shape."""
    scene = load_scene(scene_path)
    w, h = scene.image.width, scene.image.height
    if w <= MAX_WIDTH:
        return []
    return ["--width", str(MAX_WIDTH), "--height", str(max(1, round(h * MAX_WIDTH / w)))]


def describe(scene_path: Path) -> str:
    """The scene's leading comment (TOML), or what the glTF says about itself."""
    if scene_path.suffix == ".toml":
        lines = []
        for line in scene_path.read_text().splitlines():
            if not line.startswith("#"):
                break
            lines.append(line.lstrip("# ").rstrip())
        return " ".join(x for x in lines if x)
    doc = json.loads(scene_path.read_text())
    gen = doc.get("asset", {}).get("generator", "")
    return f"A glTF 2.0 scene with its own camera and lights{f' (written by {gen})' if gen else ''}."


def render(args: list[str]) -> float:
    """Run ``raycaster render ARGS``; its wall-clock seconds."""
    start = time.perf_counter()
    with contextlib.redirect_stderr(io.StringIO()) as err:
        status = cli.main(["render", *args, "-q"])
    seconds = time.perf_counter() - start
    if status != 0:
        raise SystemExit(f"raycaster render {' '.join(args)} failed ({status}): {err.getvalue().strip()}")
    return seconds


def entry(title: str, scene: Path, png: str, extra: list[str], note: str = "") -> str:
    rel_scene = Path(os.path.relpath(scene, ROOT)).as_posix()
    args = [rel_scene, "-o", f"docs/gallery/{png}", *extra]
    cwd = os.getcwd()
    os.chdir(ROOT)  # the command, as printed, runs from the repository root
    try:
        seconds = render(args)
    finally:
        os.chdir(cwd)
    print(f"{png}: {seconds:.2f} s", file=sys.stderr)
    command = " ".join(["raycaster", "render", *args])
    text = f"### {title}\n\n"
    if note:
        text += f"{note}\n\n"
    text += f"![{title}](gallery/{png})\n\n`{command}`  \n{seconds:.2f} s\n"
    return text


#: Third-party meshes (not in the repository): rendered directly when the folder is there.
SHARED = ROOT.parent / "shared" / "data"
#: (title, file under SHARED, png, extra arguments, note) of the row of real meshes.
MESHES = [
    ("Stanford bunny (OBJ)", "stanford-bunny.obj", "mesh-bunny.png", [], "No materials: the neutral grey."),
    ("Stanford dragon (PLY)", "dragon_vrip_res3.ply", "mesh-dragon.png", [], ""),
    (
        "Cornell box (OBJ with MTL), from the front",
        "cornell-box/CornellBox-Original.obj",
        "mesh-cornell-box.png",
        ["--view", "front"],
        "Its MTL's colours, lit by the default rig, not by its ceiling light (no emission in this model).",
    ),
    (
        "Spot (OBJ), untextured",
        "spot.obj",
        "mesh-spot.png",
        ["--view", "back"],
        "Its texture is not in the data folder, so it is the neutral grey; it faces -z, hence `--view back`.",
    ),
]


def mesh_row() -> str:
    """The row of real meshes, each rendered by ``raycaster render MESH`` with nothing else to say."""
    text = (
        "## Meshes rendered directly\n\n"
        "`raycaster render FILE.obj|ply|stl|off` frames the whole mesh (from `--view`, default `iso`), "
        "lights it with a key, a fill and an ambient light and shades it with the file's materials or a "
        "neutral grey ([scene-format.md](scene-format.md#rendering-a-mesh-file-directly)). "
        "The meshes are third-party files kept beside the repository in `../shared/data`.\n"
    )
    # The project's own textured mesh: Spot's texture is not in the data folder.
    globe = entry(
        "Globe (OBJ with `map_Kd`), the project's textured test mesh",
        SCENES / "meshes" / "globe.obj",
        "mesh-globe.png",
        [],
        "Made by `scenes/make_meshes.py`; its MTL's `map_Kd`, as any mesh file's "
        "([formats.md](formats.md#texture-maps)).",
    )
    if not SHARED.is_dir():
        return text + f"\n({SHARED} was absent when this page was made.)\n\n" + globe
    rows = []
    for title, name, png, extra, note in MESHES:
        path = SHARED / name
        if path.is_file():
            rows.append(entry(title, path, png, extra, note))
    return text + "\n" + "\n".join([*rows, globe])


def sequence_entry(title: str, args: list[str], sheet: str, note: str) -> str:
    """A sequence's one command (``--sweep``, ``--contact-sheet``), its contact sheet and its time."""
    cwd = os.getcwd()
    os.chdir(ROOT)
    try:
        seconds = render([*args, "--contact-sheet", f"docs/gallery/{sheet}"])
    finally:
        os.chdir(cwd)
    print(f"{sheet}: {seconds:.2f} s", file=sys.stderr)
    shown = " ".join(a if " " not in a and "{" not in a else f"'{a}'" for a in args)
    command = f"raycaster render {shown} --contact-sheet docs/gallery/{sheet}"
    load = os.getloadavg()[0]
    when = f"{seconds:.2f} s (the load average at {load:.1f} on {os.cpu_count()} CPUs as it ran)"
    return f"### {title}\n\n{note}\n\n![{title}](gallery/{sheet})\n\n`{command}`  \n{when}\n"


def alpha_series() -> str:
    """The lecture's alpha series as one sequence command: its frames, contact sheet and time."""
    for old in (OUT / "alpha").glob("*"):
        old.unlink()
    (OUT / "alpha").mkdir(parents=True, exist_ok=True)
    return sequence_entry(
        "The alpha series: shininess 1, 5, 20, 50, 100",
        [
            "scenes/lecture-passes.toml",
            "--sweep",
            "materials.clay.shininess=[1, 5, 20, 50, 100]",
            "-o",
            "docs/gallery/alpha/alpha_{i}_{shininess}.png",
            "--scheduler",
            "sync",
        ],
        "alpha-series.png",
        "The lecture's specular exponent swept over one object as one sequence "
        "([sequences.md](sequences.md)): five frames in `docs/gallery/alpha/` with their `manifest.jsonl`, "
        "and the contact sheet below, each tile labelled with its value. `--scheduler sync` renders them "
        "in this process; the default for several frames, `local`, would first start a Dask cluster "
        "(a few seconds), which five small frames do not repay.",
    )


def only_alpha_series() -> None:
    """``--alpha-series``: render that entry alone and replace its section of gallery.md, leaving the rest."""
    render([str(SCENES / "lecture.toml"), "-o", str(OUT / "warmup.png"), "--width", "32", "--height", "12"])
    (OUT / "warmup.png").unlink()
    page = (DOCS / "gallery.md").read_text()
    text = alpha_series()
    head = "### The alpha series"
    if head in page:
        a = page.index(head)
        b = min(i for i in (page.find("\n## ", a), page.find("\n### ", a + 1), len(page)) if i >= 0)
        page = page[:a] + text + page[b:]
    else:
        at = page.index("## Every scene in `scenes/`")
        page = page[:at] + text + "\n" + page[at:]
    (DOCS / "gallery.md").write_text(page)


def main() -> None:
    if "--alpha-series" in sys.argv[1:]:
        only_alpha_series()
        return
    OUT.mkdir(exist_ok=True)
    for old in OUT.glob("*.png"):
        old.unlink()
    # Untextured scenes and textured ones take different compiled loops: warm up both.
    for warm in ("lecture.toml", "textured.toml"):
        render([str(SCENES / warm), "-o", str(OUT / "warmup.png"), "--width", "32", "--height", "12"])
        (OUT / "warmup.png").unlink()

    lecture, passes = SCENES / "lecture.toml", SCENES / "lecture-passes.toml"
    sections = [
        "## The lecture's examples\n",
        entry(
            "Diffuse; diffuse + specular, alpha = 5; diffuse + specular, alpha = 50",
            lecture,
            "lecture-figure1.png",
            [],
            "The lecture's first *Example of the Local Illumination Model*: left, "
            "`rho_s = 0`; middle and right, `rho_s = 0.6` with `alpha = 5` and `alpha = 50`.",
        ),
        entry("The same, diffuse term alone", lecture, "lecture-figure1-diffuse.png", ["--pass", "diffuse"]),
        entry("The same, specular term alone", lecture, "lecture-figure1-specular.png", ["--pass", "specular"]),
        "The lecture's second example, one object and each term of "
        "`I = I_a rho_a + I_d rho_d lambert + I_s rho_s phong^alpha` alone:\n",
    ]
    for name, label in [
        ("diffuse", "Diffuse: `I_d rho_d max(0, s.n)`"),
        ("specular", "Specular: `I_s rho_s max(0, r.v)^alpha`"),
        ("ambient", "Ambient: `I_a rho_a`"),
        ("beauty", "Combination of the three"),
    ]:
        extra = [] if name == "beauty" else ["--pass", name]
        sections.append(entry(label, passes, f"lecture-figure2-{name}.png", extra))
    for name, label in [("normal", "Normals, as 0.5 n + 0.5"), ("depth", "Depth, near white to far grey")]:
        sections.append(entry(label, passes, f"lecture-figure2-{name}.png", ["--pass", name]))
    sections.append(alpha_series())

    textured = SCENES / "textured.toml"
    sections.append("## Texture maps\n")
    sections.append(
        entry(
            "Diffuse pass: `rho_d = Kd x texel`",
            textured,
            "textured-diffuse.png",
            ["--pass", "diffuse"],
            "`scenes/textured.toml`: OBJ `map_Kd` on a globe and a floor whose UVs run to 4 (the texture "
            "repeats); see [formats.md](formats.md#texture-maps).",
        )
    )
    sections.append(entry("UV pass: `u` as red, `v` as green, each wrapped into [0, 1)", textured, "textured-uv.png",
                          ["--pass", "uv"]))  # fmt: skip
    sections.append("## Every scene in `scenes/`\n")
    for scene in sorted(p for p in SCENES.iterdir() if p.suffix in SCENE_SUFFIXES):
        sections.append(entry(scene.name, scene, f"{scene.stem}.png", size_args(scene), describe(scene)))

    sections.append(mesh_row())

    machine = f"{platform.system()} {platform.machine()}, {os.cpu_count()} CPUs, Python {platform.python_version()}"
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    header = (
        "# Gallery\n\n"
        "Every scene in `scenes/`, and the panels of the lecture's two examples, rendered\n"
        "by `python docs/make_gallery.py`, which rewrites this page and `docs/gallery/`.\n"
        "Under each image: the command that made it (run from the repository root) and its\n"
        f"wall-clock time (load, render, write; default threads) on {machine}, measured\n"
        "inside one warm Python process: from a shell, each command also pays Python's\n"
        "start-up and the imports, 0.74-0.94 s ([performance.md](performance.md#start-up-whole-processes)).\n"
        "Scenes wider than 480 pixels are rendered at 480 wide.\n"
        f"Load average (1, 5, 15 min) when the run ended: {load}, on a machine shared with other jobs,\n"
        "so the times are upper bounds.\n"
    )
    (DOCS / "gallery.md").write_text(header + "\n" + "\n".join(sections))
    print(f"wrote {DOCS / 'gallery.md'} and {len(list(OUT.glob('*.png')))} images", file=sys.stderr)


if __name__ == "__main__":
    main()
