"""Write the project's own OBJ/MTL and glTF files used by scenes/room.toml and scenes/gltf-lights.gltf.

Run from the repository root: ``python scenes/make_formats.py``. The files are
committed; rerun only to change them.

- ``meshes/room.obj`` + ``meshes/room.mtl``: a Cornell-style room (red and green
  walls, a matte box, a shiny sphere with vertex normals) whose MTL has the
  traps real exports have: colour lines with trailing comments, a missing
  ``Ka``, ``illum 1`` with a ``Ks`` that must be ignored, tab indentation.
- ``gltf-lights.gltf``: a glTF 2.0 scene with its own perspective camera (under
  a parent node), a spot, a point and a directional ``KHR_lights_punctual``
  light, and metallic-roughness materials from rough plastic to gold.
"""

from __future__ import annotations

import base64
import json
from pathlib import Path

import numpy as np
import trimesh

HERE = Path(__file__).parent

MTL = """\
# Materials for room.obj, written by scenes/make_formats.py.
newmtl red_wall
\tKa 0.63 0.065 0.05 # red: trimesh alone would read 0.4 grey here
\tKd 0.63 0.065 0.05
\tKs 0 0 0
\tNs 10
\tillum 2

newmtl green_wall
\tKd 0.14 0.45 0.091 # no Ka: it follows Kd
\tillum 1

newmtl white
\tKa 0.725 0.71 0.68
\tKd 0.725 0.71 0.68
\tillum 1

newmtl matte_box
\tKa 0.5 0.5 0.6
\tKd 0.5 0.5 0.6
\tKs 0.9 0.9 0.9 # illum 1: no highlight, so this is ignored
\tNs 40
\tillum 1

newmtl shiny_sphere
\tKa 0.05 0.1 0.3
\tKd 0.1 0.25 0.7
\tKs 0.8 0.8 0.8
\tNs 80
\tillum 2
"""


def _quad(corners) -> tuple[np.ndarray, np.ndarray]:
    return np.asarray(corners, dtype=np.float64), np.array([[0, 1, 2], [0, 2, 3]])


def write_room() -> None:
    parts: list[tuple[str, np.ndarray, np.ndarray, np.ndarray | None]] = []
    walls = {
        "white": [
            [[-1, 0, 1], [1, 0, 1], [1, 0, -1], [-1, 0, -1]],  # floor
            [[-1, 2, 1], [-1, 2, -1], [1, 2, -1], [1, 2, 1]],  # ceiling
            [[-1, 0, -1], [1, 0, -1], [1, 2, -1], [-1, 2, -1]],  # back
        ],
        "red_wall": [[[-1, 0, 1], [-1, 0, -1], [-1, 2, -1], [-1, 2, 1]]],
        "green_wall": [[[1, 0, -1], [1, 0, 1], [1, 2, 1], [1, 2, -1]]],
    }
    for material, quads in walls.items():
        for corners in quads:
            v, f = _quad(corners)
            parts.append((material, v, f, None))
    box = trimesh.creation.box(extents=[0.6, 1.2, 0.6])
    box.apply_transform(trimesh.transformations.rotation_matrix(np.radians(20), [0, 1, 0]))
    box.apply_translation([-0.4, 0.6, -0.35])
    parts.append(("matte_box", box.vertices, box.faces, None))
    ball = trimesh.creation.icosphere(subdivisions=3, radius=0.35)
    ball.apply_translation([0.45, 0.35, 0.3])
    parts.append(("shiny_sphere", ball.vertices, ball.faces, np.asarray(ball.vertex_normals)))

    lines = ["# A Cornell-style room, written by scenes/make_formats.py.", "mtllib room.mtl"]
    count = 0
    normal_count = 0
    for material, v, f, n in parts:
        lines.append(f"usemtl {material}")
        lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in v]
        if n is not None:
            lines += [f"vn {x:.6f} {y:.6f} {z:.6f}" for x, y, z in n]
            # Relative indices, as many exporters write them.
            for face in f:
                k = len(v) - face
                lines.append("f " + " ".join(f"-{a}//-{b}" for a, b in zip(k, len(n) - face, strict=True)))
            normal_count += len(n)
        else:
            lines += ["f " + " ".join(str(count + 1 + i) for i in face) for face in f]
        count += len(v)
    (HERE / "meshes" / "room.obj").write_text("\n".join(lines) + "\n")
    (HERE / "meshes" / "room.mtl").write_text(MTL)


class _Buffer:
    def __init__(self) -> None:
        self.data = bytearray()
        self.views: list[dict] = []
        self.accessors: list[dict] = []

    def add(self, array: np.ndarray, component_type: int, kind: str) -> int:
        raw = np.ascontiguousarray(array).tobytes()
        while len(self.data) % 4:
            self.data.append(0)
        self.views.append({"buffer": 0, "byteOffset": len(self.data), "byteLength": len(raw)})
        self.data.extend(raw)
        acc = {"bufferView": len(self.views) - 1, "componentType": component_type, "count": len(array), "type": kind}
        if kind == "VEC3":
            acc["min"], acc["max"] = array.min(axis=0).tolist(), array.max(axis=0).tolist()
        self.accessors.append(acc)
        return len(self.accessors) - 1


def write_gltf() -> None:
    buf = _Buffer()
    meshes = []

    def mesh(m: trimesh.Trimesh, material: int, name: str) -> int:
        prim = {
            "attributes": {
                "POSITION": buf.add(m.vertices.astype(np.float32), 5126, "VEC3"),
                "NORMAL": buf.add(np.asarray(m.vertex_normals, np.float32), 5126, "VEC3"),
            },
            "indices": buf.add(m.faces.astype(np.uint32).ravel(), 5125, "SCALAR"),
            "material": material,
        }
        meshes.append({"name": name, "primitives": [prim]})
        return len(meshes) - 1

    def pbr(name: str, base, metallic: float, roughness: float = 1.0) -> dict:
        factors = {"baseColorFactor": [*base, 1.0], "metallicFactor": metallic, "roughnessFactor": roughness}
        return {"name": name, "pbrMetallicRoughness": factors}

    materials = [
        pbr("floor", [0.6, 0.6, 0.6], 0.0),
        pbr("rough_plastic", [0.8, 0.1, 0.1], 0.0, 0.8),
        pbr("glossy_plastic", [0.1, 0.5, 0.1], 0.0, 0.3),
        pbr("gold", [1.0, 0.77, 0.34], 1.0, 0.4),
    ]
    # A single quad: a box's shared corner vertices would average its normals.
    corners = [[-12, 0, -12], [12, 0, -12], [12, 0, 12], [-12, 0, 12]]
    floor = trimesh.Trimesh(corners, [[0, 3, 2], [0, 2, 1]], process=False)
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.7)
    nodes = [
        {"name": "Floor", "mesh": mesh(floor, 0, "floor")},
        {"name": "RoughBall", "mesh": mesh(sphere, 1, "ball_rough"), "translation": [-1.7, 0.7, 0]},
        {"name": "GlossyBall", "mesh": mesh(sphere, 2, "ball_glossy"), "translation": [0, 0.7, 0]},
        {"name": "GoldBall", "mesh": mesh(sphere, 3, "ball_gold"), "translation": [1.7, 0.7, 0]},
    ]
    lights = [
        # ~0.9 at the floor 6 units below: I_d = intensity / pi / d^2.
        {"name": "Spot", "type": "spot", "color": [1, 0.95, 0.9], "intensity": 110.0,
         "spot": {"innerConeAngle": 0.35, "outerConeAngle": 0.55}},
        {"name": "WarmPoint", "type": "point", "color": [1.0, 0.6, 0.3], "intensity": 20.0, "range": 30.0},
        {"name": "SkyFill", "type": "directional", "color": [0.6, 0.7, 1.0], "intensity": 0.6},
    ]  # fmt: skip

    def look_rotation(direction) -> list[float]:
        # Quaternion turning local -z onto ``direction`` with no roll (x stays horizontal).
        d = np.asarray(direction, float) / np.linalg.norm(direction)
        z = -d
        x = np.cross([0.0, 1.0, 0.0], z)
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        q = trimesh.transformations.quaternion_from_matrix(np.vstack([np.c_[x, y, z, [0, 0, 0]], [0, 0, 0, 1]]))
        return [float(q[1]), float(q[2]), float(q[3]), float(q[0])]  # trimesh: w first; glTF: w last

    def light(index: int) -> dict:
        return {"extensions": {"KHR_lights_punctual": {"light": index}}}

    nodes += [
        {"name": "SpotLight", "translation": [-0.6, 6.0, 0.8], "rotation": look_rotation([0.1, -1, -0.13]), **light(0)},
        {"name": "PointLight", "translation": [2.8, 1.6, 2.2], **light(1)},
        {"name": "Sun", "rotation": look_rotation([-0.4, -1, -0.6]), **light(2)},
        # The camera sits under a rig node: its world transform is rig @ local.
        {"name": "Camera", "camera": 0, "translation": [0, 0, 6.5], "rotation": look_rotation([0, -0.22, -1])},
        {"name": "CameraRig", "translation": [0, 1.9, 0.3], "children": [7]},
    ]  # fmt: skip
    doc = {
        "asset": {"version": "2.0", "generator": "raycaster scenes/make_formats.py"},
        "extensionsUsed": ["KHR_lights_punctual"],
        "extensions": {"KHR_lights_punctual": {"lights": lights}},
        "scene": 0,
        "scenes": [{"name": "gltf-lights", "nodes": [0, 1, 2, 3, 4, 5, 6, 8]}],
        "nodes": nodes,
        "cameras": [
            {"name": "Main", "type": "perspective", "perspective": {"yfov": 0.6, "aspectRatio": 1.6, "znear": 0.1}}
        ],
        "meshes": meshes,
        "materials": materials,
        "buffers": [
            {
                "byteLength": len(buf.data),
                "uri": "data:application/octet-stream;base64," + base64.b64encode(bytes(buf.data)).decode(),
            }
        ],
        "bufferViews": buf.views,
        "accessors": buf.accessors,
    }
    (HERE / "gltf-lights.gltf").write_text(json.dumps(doc, indent=1) + "\n")


def main() -> None:
    (HERE / "meshes").mkdir(exist_ok=True)
    write_room()
    write_gltf()


if __name__ == "__main__":
    main()
