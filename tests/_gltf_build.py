"""Build small glTF 2.0 files in tests, so the glTF tests run without ../shared/data.

The JSON is written by hand and the binary buffer packed with numpy, so every
number a test checks is one it chose.
"""

from __future__ import annotations

import base64
import json
import struct
from pathlib import Path

import numpy as np

FLOAT, UBYTE, USHORT, UINT = 5126, 5121, 5123, 5125
_TYPES = {1: "SCALAR", 2: "VEC2", 3: "VEC3", 4: "VEC4"}
_DTYPES = {FLOAT: "<f4", UBYTE: "<u1", USHORT: "<u2", UINT: "<u4"}


class GltfBuilder:
    """Accumulate buffers, accessors, meshes, nodes, cameras, lights and materials."""

    def __init__(self) -> None:
        self.doc: dict = {"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": []}], "nodes": []}
        self.bin = bytearray()

    def _append(self, key: str, value: dict) -> int:
        self.doc.setdefault(key, []).append(value)
        return len(self.doc[key]) - 1

    def accessor(self, values, component_type: int = FLOAT, *, normalized: bool = False, stride: int = 0) -> int:
        a = np.asarray(values)
        a = a.reshape(a.shape[0], -1)
        data = a.astype(_DTYPES[component_type]).tobytes()
        if stride:  # interleave padding so the view needs its byteStride
            row = a.shape[1] * np.dtype(_DTYPES[component_type]).itemsize
            data = b"".join(data[i * row : (i + 1) * row] + b"\0" * (stride - row) for i in range(a.shape[0]))
        while len(self.bin) % 4:
            self.bin.append(0)
        view = {"buffer": 0, "byteOffset": len(self.bin), "byteLength": len(data)}
        if stride:
            view["byteStride"] = stride
        self.bin.extend(data)
        acc = {
            "bufferView": self._append("bufferViews", view),
            "componentType": component_type,
            "count": int(a.shape[0]),
            "type": _TYPES[a.shape[1]],
        }
        if normalized:
            acc["normalized"] = True
        if component_type == FLOAT and a.shape[1] == 3:
            acc["min"], acc["max"] = a.min(axis=0).tolist(), a.max(axis=0).tolist()
        return self._append("accessors", acc)

    def primitive(self, positions, indices=None, *, normals=None, material=None, mode=None) -> dict:
        prim: dict = {"attributes": {"POSITION": self.accessor(positions)}}
        if normals is not None:
            prim["attributes"]["NORMAL"] = self.accessor(normals)
        if indices is not None:
            prim["indices"] = self.accessor(np.asarray(indices).reshape(-1, 1), USHORT)
        if material is not None:
            prim["material"] = material
        if mode is not None:
            prim["mode"] = mode
        return prim

    def mesh(self, *primitives: dict, name: str | None = None) -> int:
        mesh: dict = {"primitives": list(primitives)}
        if name:
            mesh["name"] = name
        return self._append("meshes", mesh)

    def material(self, base=(1.0, 1.0, 1.0, 1.0), *, metallic=None, roughness=None, name=None, **extra) -> int:
        pbr: dict = {"baseColorFactor": list(base)}
        if metallic is not None:
            pbr["metallicFactor"] = metallic
        if roughness is not None:
            pbr["roughnessFactor"] = roughness
        m: dict = {"pbrMetallicRoughness": pbr, **extra}
        if name:
            m["name"] = name
        return self._append("materials", m)

    def camera(self, **camera) -> int:
        return self._append("cameras", camera)

    def light(self, **light) -> int:
        ext = self.doc.setdefault("extensions", {}).setdefault("KHR_lights_punctual", {"lights": []})
        ext["lights"].append(light)
        used = self.doc.setdefault("extensionsUsed", [])
        if "KHR_lights_punctual" not in used:
            used.append("KHR_lights_punctual")
        return len(ext["lights"]) - 1

    def node(self, *, root: bool = True, light: int | None = None, **fields) -> int:
        node = dict(fields)
        if light is not None:
            node["extensions"] = {"KHR_lights_punctual": {"light": light}}
        index = self._append("nodes", node)
        if root:
            self.doc["scenes"][0]["nodes"].append(index)
        return index

    def write(self, path: Path, *, external_bin: bool = False) -> Path:
        """Write ``.gltf`` (buffer embedded as base64, or beside it) or ``.glb``."""
        path = Path(path)
        doc = json.loads(json.dumps(self.doc))
        data = bytes(self.bin)
        if path.suffix == ".glb":
            doc["buffers"] = [{"byteLength": len(data)}]
            text = json.dumps(doc).encode()
            text += b" " * (-len(text) % 4)
            data += b"\0" * (-len(data) % 4)
            chunks = struct.pack("<II", len(text), 0x4E4F534A) + text + struct.pack("<II", len(data), 0x004E4942) + data
            path.write_bytes(struct.pack("<4sII", b"glTF", 2, 12 + len(chunks)) + chunks)
            return path
        if external_bin:
            (path.parent / (path.stem + ".bin")).write_bytes(data)
            uri = path.stem + ".bin"
        else:
            uri = "data:application/octet-stream;base64," + base64.b64encode(data).decode()
        doc["buffers"] = [{"byteLength": len(data), "uri": uri}]
        path.write_text(json.dumps(doc, indent=1))
        return path


def quad(size: float = 1.0, z: float = 0.0):
    """A square in the z = ``z`` plane facing +Z: (4, 3) positions, (2, 3) faces, (4, 3) normals."""
    h = size / 2
    positions = np.array([[-h, -h, z], [h, -h, z], [h, h, z], [-h, h, z]], dtype=np.float32)
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    normals = np.tile(np.array([0.0, 0.0, 1.0], np.float32), (4, 1))
    return positions, faces, normals


def quaternion(axis, degrees: float) -> list[float]:
    """``[x, y, z, w]`` of a right-handed rotation by ``degrees`` about ``axis``."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    half = np.radians(degrees) / 2
    return [*(a * np.sin(half)).tolist(), float(np.cos(half))]
