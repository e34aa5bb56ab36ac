"""Write the project's own mesh files used by scenes/mesh.toml.

Run from the repository root: ``python scenes/make_meshes.py``. The files are
committed; rerun only to change them.

- ``meshes/torus.obj``: a torus with no vertex normals, so ``normals = "auto"``
  computes smooth ones.
- ``meshes/gem.ply``: an icosahedron, shaded flat (its creases are all sharp).
"""

from pathlib import Path

import trimesh

HERE = Path(__file__).parent / "meshes"


def main() -> None:
    HERE.mkdir(exist_ok=True)
    torus = trimesh.creation.torus(major_radius=1.0, minor_radius=0.35, major_sections=96, minor_sections=32)
    (HERE / "torus.obj").write_text(torus.export(file_type="obj", include_normals=False, digits=6))
    gem = trimesh.creation.icosahedron()
    gem.export(HERE / "gem.ply", encoding="ascii", vertex_normal=False)


if __name__ == "__main__":
    main()
