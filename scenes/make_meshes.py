"""Write the project's own mesh files used by scenes/mesh.toml and scenes/textured.toml.

Run from the repository root: ``python scenes/make_meshes.py``. The files are
committed; rerun only to change them.

- ``meshes/torus.obj``: a torus with no vertex normals, so ``normals = "auto"``
  computes smooth ones.
- ``meshes/gem.ply``: an icosahedron, shaded flat (its creases are all sharp).
- ``meshes/globe.obj`` + ``globe.mtl`` + ``globe.png``: a latitude-longitude
  sphere with texture coordinates (``u`` round the equator, ``v`` from the south
  pole up, a seam at ``u = 0``), textured by ``map_Kd``; the texture is a
  checkerboard whose hue runs round the globe, a white cap in its top rows
  (the north pole, OBJ's ``v = 1`` being row 0) and a black meridian stripe at
  ``u`` in [0, 1/32), so that flips and turns show.
- ``meshes/floor.obj`` + ``floor.png``: a square whose UVs run from 0 to 4, so
  that the 2 x 2 checker repeats 4 times each way (``map_Kd``'s default wrap).
  ``floor.mtl`` names it twice, for two materials (one image, decoded once).
"""

from pathlib import Path

import numpy as np
import trimesh

HERE = Path(__file__).parent / "meshes"


def _write_png(path: Path, rgb: np.ndarray) -> None:
    """An 8-bit sRGB PNG of ``rgb`` (H, W, 3) in [0, 1] (the values are the file's, already sRGB-encoded)."""
    import OpenImageIO as oiio

    h, w, _ = rgb.shape
    out = oiio.ImageOutput.create(str(path))
    spec = oiio.ImageSpec(w, h, 3, oiio.UINT8)
    spec.attribute("oiio:ColorSpace", "srgb_rec709_scene")
    out.open(str(path), spec)
    out.write_image(np.round(np.clip(rgb, 0, 1) * 255).astype(np.uint8))
    out.close()


def globe_texture(width: int = 256, height: int = 128) -> np.ndarray:
    """(H, W, 3) sRGB values of ``globe.png`` (see the module docstring)."""
    rows, cols = np.mgrid[0:height, 0:width]
    hue = cols / width
    # A hue wheel round the equator: red at u = 0, through green and blue.
    wheel = np.stack([np.cos(2 * np.pi * (hue - k / 3)) * 0.5 + 0.5 for k in range(3)], axis=-1)
    checker = ((rows // (height // 8) + cols // (width // 16)) % 2).astype(float)[..., None]
    rgb = wheel * (0.45 + 0.5 * checker)
    rgb[rows < height // 8] = 1.0  # the north cap: row 0 is v = 1
    rgb[cols < width // 32] = 0.0  # the meridian at u = 0
    return rgb


def globe_obj(nu: int = 64, nv: int = 32) -> str:
    """A unit sphere, ``(nu + 1) x (nv + 1)`` vertices with ``vt`` and ``vn``, as OBJ text."""
    lines = ["# raycaster: scenes/make_meshes.py", "mtllib globe.mtl"]
    for i in range(nv + 1):
        theta = np.pi * i / nv  # from the south pole
        for j in range(nu + 1):
            phi = 2 * np.pi * j / nu
            x, y, z = np.sin(theta) * np.cos(phi), -np.cos(theta), -np.sin(theta) * np.sin(phi)
            lines.append(f"v {x:.6f} {y:.6f} {z:.6f}")
    for i in range(nv + 1):
        for j in range(nu + 1):
            lines.append(f"vt {j / nu:.6f} {i / nv:.6f}")
    for i in range(nv + 1):
        theta = np.pi * i / nv
        for j in range(nu + 1):
            phi = 2 * np.pi * j / nu
            nx, ny, nz = np.sin(theta) * np.cos(phi), -np.cos(theta), -np.sin(theta) * np.sin(phi)
            lines.append(f"vn {nx:.6f} {ny:.6f} {nz:.6f}")
    lines.append("usemtl globe")
    for i in range(nv):
        for j in range(nu):
            a, b = i * (nu + 1) + j + 1, i * (nu + 1) + j + 2
            c, d = a + nu + 1, b + nu + 1
            # Counter-clockwise seen from outside.
            for tri in ((a, b, d), (a, d, c)):
                if len({tri[0], tri[1], tri[2]}) == 3:
                    lines.append("f " + " ".join(f"{k}/{k}/{k}" for k in tri))
    return "\n".join(lines) + "\n"


def textured() -> None:
    _write_png(HERE / "globe.png", globe_texture())
    (HERE / "globe.obj").write_text(globe_obj())
    (HERE / "globe.mtl").write_text(
        "# raycaster: scenes/make_meshes.py\nnewmtl globe\nKd 1 1 1\nKs 0.3 0.3 0.3\nNs 30\nmap_Kd globe.png\n"
    )
    checker = np.kron(np.array([[0.85, 0.25], [0.25, 0.85]]), np.ones((8, 8)))[..., None] * np.array([1.0, 0.95, 0.85])
    _write_png(HERE / "floor.png", checker)
    (HERE / "floor.obj").write_text(
        "# raycaster: scenes/make_meshes.py\nmtllib floor.mtl\n"
        "v -1 0 1\nv 1 0 1\nv 1 0 -1\nv -1 0 -1\n"
        "vt 0 0\nvt 4 0\nvt 4 4\nvt 0 4\nvn 0 1 0\n"
        "usemtl left\nf 1/1/1 2/2/1 3/3/1\nusemtl right\nf 1/1/1 3/3/1 4/4/1\n"
    )
    (HERE / "floor.mtl").write_text(
        "# raycaster: scenes/make_meshes.py\n"
        "newmtl left\nKd 1 1 1\nmap_Kd floor.png\n"
        "newmtl right\nKd 0.8 0.9 1\nmap_Kd floor.png\n"
    )


def main() -> None:
    HERE.mkdir(exist_ok=True)
    torus = trimesh.creation.torus(major_radius=1.0, minor_radius=0.35, major_sections=96, minor_sections=32)
    (HERE / "torus.obj").write_text(torus.export(file_type="obj", include_normals=False, digits=6))
    gem = trimesh.creation.icosahedron()
    gem.export(HERE / "gem.ply", encoding="ascii", vertex_normal=False)
    textured()


if __name__ == "__main__":
    main()
