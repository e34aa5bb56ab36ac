"""Write docs/lecture-notebook.ipynb, the example notebook, with its outputs cleared.

    python docs/make_notebook.py

The notebook is kept without outputs (its pictures are made when it runs);
``tests/test_notebook.py`` runs it in a Jupyter kernel and fails on any error.
"""

from __future__ import annotations

from pathlib import Path

import nbformat
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

CELLS = [
    new_markdown_cell(
        "# The lecture's figures in a notebook\n\n"
        "raycaster in Jupyter: a cell that ends in a `Frame` shows its picture (the PNG `write_image` writes), "
        "`frame.show()` tiles its passes, and `RaycasterWarning`s say why an image is black. "
        "Run it from the repository's root or from `docs/`."
    ),
    new_code_cell(
        "from pathlib import Path\n\n"
        "import raycaster\n\n"
        'ROOT = Path.cwd() if (Path.cwd() / "scenes").is_dir() else Path.cwd().parent\n'
        'scene = raycaster.load_scene(ROOT / "scenes" / "lecture.toml")\n'
        "frame = raycaster.render(scene, width=480)  # the height follows the scene's aspect\n"
        "frame"
    ),
    new_markdown_cell(
        "The three spheres: diffuse only, then diffuse + specular at alpha = 5 and alpha = 50. "
        "The lecture's three terms are passes of the frame:"
    ),
    new_code_cell('frame.show(["beauty", "ambient", "diffuse", "specular"], columns=2);'),
    new_markdown_cell("One pixel's ray, term by term (what `raycaster probe` prints):"),
    new_code_cell(
        "row, col = frame.height // 2, frame.width // 2  # the middle sphere\n"
        "hit = raycaster.shade_ray(scene, *scene.camera.pixel_ray(row, col, frame.width, frame.height))\n"
        "light = hit.lights[0]\n"
        '{"object": hit.object_name, "n.s": round(light["n_dot_s"], 4), "r.v": round(light["r_dot_v"], 4),\n'
        ' "color": hit.color.round(4).tolist()}'
    ),
    new_markdown_cell("Edit and render again: only what changed is rebuilt (here no BVH is)."),
    new_code_cell('scene.materials["shiny_50"].shininess = 400\nraycaster.render(scene, width=480)'),
    new_markdown_cell("A mesh file is a scene of its own: framed, lit by a key, a fill and an ambient light."),
    new_code_cell(
        'torus = raycaster.load_scene(ROOT / "scenes" / "meshes" / "torus.obj")\nraycaster.render(torus, width=320)'
    ),
    new_markdown_cell(
        "A light given only a position has zero intensity by the documented defaults; the render says so:"
    ),
    new_code_cell(
        "import warnings\n\n"
        'dark = raycaster.load_scene(ROOT / "scenes" / "lecture.toml")\n'
        "for light in dark.lights:\n"
        "    light.ambient, light.diffuse, light.specular = (0, 0, 0), (0, 0, 0), (0, 0, 0)\n"
        "with warnings.catch_warnings(record=True) as caught:\n"
        '    warnings.simplefilter("always", raycaster.RaycasterWarning)\n'
        "    raycaster.render(dark, width=160)\n"
        "[str(w.message) for w in caught]"
    ),
]


def main() -> None:
    nb = new_notebook(cells=CELLS, metadata={"kernelspec": {"name": "python3", "display_name": "Python 3"}})
    path = Path(__file__).with_name("lecture-notebook.ipynb")
    nbformat.write(nb, path)
    print(path)


if __name__ == "__main__":
    main()
