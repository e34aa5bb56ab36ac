"""glTF 2.0 files: meshes, cameras, ``KHR_lights_punctual`` lights and PBR materials.

A ``.gltf`` (JSON with external or embedded buffers) or ``.glb`` (binary) file
becomes a :class:`raycaster.scene.Scene` (:func:`load_gltf_scene`), or, for
``shape = "mesh"`` in a TOML scene, one triangle set with per-face materials
(:func:`load_gltf_mesh`). The file is read here rather than through trimesh,
which reads only the first perspective camera and only from its node's local
matrix, does not interpret lights, and rounds material colours to uint8.

Every node of the default scene is walked with its world transform
(``parent @ local``, column vectors). What each glTF quantity becomes, and what is
lost, is in ``docs/formats.md``; in short:

- camera: ``eye`` at the node's origin, looking along its local -Z with +Y up;
  ``yfov`` -> ``fov``; ``xmag``/``ymag`` -> ``window = (-xmag, xmag, -ymag, ymag)``;
  the image is 480 pixels high and as wide as ``aspectRatio`` (or ``xmag/ymag``) says.
- lights: ``I_d = I_s = color * intensity / pi`` (so ``I_d rho_d max(0, s.n)`` is
  glTF's Lambertian ``baseColor / pi * E`` for a dielectric); point and spot lights
  fall off as ``1 / d^2`` (``attenuation = (0, 0, 1)``); a spot's outer cone is
  ``cutoff`` and the band between the inner and the outer cone is ``penumbra``.
- materials: ``rho_d = rho_a = baseColor``, ``rho_s = mix(0.04, baseColor, metallic)``,
  ``alpha = (2 / roughness^4 - 2) / 4`` (the Blinn-Phong exponent of GGX's
  ``roughness^2``, over 4 for ``r.v`` instead of ``n.h``) clamped to [1, 1000].
  ``baseColor`` is ``baseColorFactor`` times the ``baseColorTexture`` (sRGB
  decoded to linear, :mod:`raycaster.textures`) at the hit's ``TEXCOORD_n``,
  ``n`` its ``texCoord``, wrapped as its sampler says.
"""

from __future__ import annotations

import base64
import binascii
import json
import math
import struct
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import unquote

import numpy as np

from .camera import Camera
from .errors import SceneError
from .lights import Light
from .materials import Material
from .scene import DEFAULT_MATERIAL, ImageSettings, Scene, SceneObject
from .shapes import FLAT, Mesh, TriangleSet
from .transform import transform_normals, transform_points
from .untrusted import JSON_SKIP, MAX_NESTING, PATH_LIMIT, deepest_nesting, echo, nesting

GLTF_SUFFIXES = (".gltf", ".glb")

#: Image height when neither the file nor the caller gives one; the width follows
#: the camera's aspect ratio (4:3 when it has none).
DEFAULT_HEIGHT = 480
DEFAULT_ASPECT = 4.0 / 3.0
#: ``I = color * intensity * LIGHT_SCALE``: glTF's Lambertian BRDF is ``baseColor / pi``.
LIGHT_SCALE = 1.0 / math.pi
#: Shininess range for the roughness mapping (MTL's ``Ns`` range, above 1).
MIN_SHININESS = 1.0
MAX_SHININESS = 1000.0
#: A dielectric's reflectance at normal incidence, glTF's ``F0``.
DIELECTRIC_F0 = 0.04
#: When the file has no camera: vertical field of view of the framed one (raycaster.framing).
DEFAULT_FOV_DEG = 45.0
#: When the file has no lights: a white directional headlight along the view,
#: with a little ambient light.
HEADLIGHT_INTENSITY = 1.0
HEADLIGHT_AMBIENT = 0.1

#: The most elements an accessor without a ``bufferView`` may have beyond its
#: sparse values. Such an accessor is all zeros by the spec, so its ``count``
#: is backed by no bytes of the file: a 500-byte file could claim 67 million
#: zero indices (17 s and 3.8 GB to find that every triangle is degenerate).
#: Its sparse values are in the file, so they may add any number more.
MAX_ZERO_FILLED = 2**20

#: Extensions that change geometry in a way this reader cannot follow.
UNSUPPORTED_REQUIRED = ("KHR_draco_mesh_compression", "EXT_meshopt_compression", "EXT_mesh_gpu_instancing")

_COMPONENT_TYPES = {
    5120: np.dtype("<i1"),
    5121: np.dtype("<u1"),
    5122: np.dtype("<i2"),
    5123: np.dtype("<u2"),
    5125: np.dtype("<u4"),
    5126: np.dtype("<f4"),
}
_COMPONENTS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_TRIANGLES, _STRIP, _FAN = 4, 5, 6
_GLB_MAGIC = b"glTF"
_CHUNK_JSON, _CHUNK_BIN = 0x4E4F534A, 0x004E4942


def _is_finite_number(value) -> bool:
    """A JSON number that is a finite float (not a boolean, not an integer too big for a float)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    try:
        return math.isfinite(value)
    except OverflowError:
        return False


def _show(value, limit: int = 60) -> str:
    """A JSON value for a message, shortened."""
    text = json.dumps(value) if isinstance(value, (dict, list, str, int, float, bool, type(None))) else repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


@dataclass
class GltfFile:
    """A parsed glTF document and its binary buffers.

    Attributes
    ----------
    path : Path
    doc : dict
        The JSON.
    glb_bin : bytes or None
        The BIN chunk of a ``.glb``.
    label : str
        Prefix of messages (the file, and for ``shape = "mesh"`` the key path).
    """

    path: Path
    doc: dict
    glb_bin: bytes | None = None
    label: str = ""
    _buffers: dict[int, bytes] = field(default_factory=dict)
    _materials: dict[int | None, Material] = field(default_factory=dict)
    _textures: object = None  # raycaster.textures.TextureCache, made on first use

    # -- small checked readers -------------------------------------------------

    def error(self, where: str, what: str) -> SceneError:
        return SceneError(f"{self.label}: {where}: {what}" if where else f"{self.label}: {what}")

    def items(self, key: str) -> list:
        value = self.doc.get(key, [])
        if not isinstance(value, list):
            raise self.error(key, f"expected an array, got {type(value).__name__}")
        return value

    def index(self, key: str, index, where: str) -> int:
        """``index`` checked to be a valid position in the top-level array ``key``."""
        items = self.items(key)
        if not (isinstance(index, int) and not isinstance(index, bool) and 0 <= index < len(items)):
            raise self.error(where, f"{key} {_show(index)} does not exist (the file has {len(items)})")
        return index

    def item(self, key: str, index, where: str) -> dict:
        items = self.items(key)
        index = self.index(key, index, where)
        value = items[index]
        if not isinstance(value, dict):
            raise self.error(f"{key}[{index}]", "expected an object")
        return value

    def number(self, obj: dict, key: str, default, where: str, *, lo=None, hi=None) -> float:
        value = obj.get(key, default)
        if not _is_finite_number(value):
            raise self.error(f"{where}.{key}", f"expected a finite number, got {_show(value)}")
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            bounds = (
                f"in [{lo:g}, {hi:g}]"
                if lo is not None and hi is not None
                else (f">= {lo:g}" if lo is not None else f"<= {hi:g}")
            )
            raise self.error(f"{where}.{key}", f"expected a number {bounds}, got {_show(value)}")
        return float(value)

    def integer(self, obj: dict, key: str, default, where: str) -> int:
        value = obj.get(key, default)
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise self.error(f"{where}.{key}", f"expected a whole number >= 0, got {_show(value)}")
        return value

    def vector(self, obj: dict, key: str, default, n: int, where: str) -> np.ndarray:
        value = obj.get(key, default)
        if not (isinstance(value, list) and len(value) == n and all(map(_is_finite_number, value))):
            raise self.error(f"{where}.{key}", f"expected an array of {n} finite numbers, got {_show(value)}")
        return np.array(value, dtype=np.float64)

    # -- buffers and accessors -----------------------------------------------------

    def buffer(self, index: int, where: str) -> bytes:
        index = self.index("buffers", index, where)
        if index in self._buffers:
            return self._buffers[index]
        buf = self.item("buffers", index, where)
        bwhere = f"buffers[{index}]"
        length = self.integer(buf, "byteLength", None, bwhere)
        uri = buf.get("uri")
        if uri is None:
            if self.glb_bin is None:
                raise self.error(bwhere, "has no uri, and the file has no GLB binary chunk")
            data = self.glb_bin
        elif not isinstance(uri, str):
            raise self.error(f"{bwhere}.uri", f"expected a string, got {_show(uri)}")
        elif uri.startswith("data:"):
            head, _, payload = uri.partition(",")
            if not head.endswith(";base64"):
                raise self.error(f"{bwhere}.uri", "a data URI must be base64-encoded")
            try:
                data = base64.b64decode(payload, validate=True)
            except (binascii.Error, ValueError):
                raise self.error(f"{bwhere}.uri", "invalid base64 data") from None
        elif "://" in uri:
            raise self.error(
                f"{bwhere}.uri", f"expected a local file, got the URL {_show(uri)} (URLs are not followed)"
            )
        else:
            file = self.path.parent / unquote(uri)
            try:
                special = file.exists() and not file.is_file()
                data = b"" if special else file.read_bytes()
            except OSError as exc:
                shown = echo(file, PATH_LIMIT)
                raise self.error(f"{bwhere}.uri", f"cannot read {shown}: {exc.strerror or exc}") from None
            except ValueError:  # a NUL in the name
                raise self.error(f"{bwhere}.uri", f"not a file name: {_show(uri)}") from None
            if special:  # a device or a FIFO: reading /dev/zero would never end
                raise self.error(f"{bwhere}.uri", f"{echo(file, PATH_LIMIT)} is not a regular file")
        if len(data) < length:
            raise self.error(bwhere, f"holds {len(data)} bytes, but byteLength is {length}")
        self._buffers[index] = data
        return data

    def _view(self, view_index, offset: int, count: int, dtype: np.dtype, ncomp: int, where: str) -> np.ndarray:
        """``count`` elements of ``ncomp`` components from a buffer view, honouring its stride."""
        view = self.item("bufferViews", view_index, where)
        vwhere = f"bufferViews[{view_index}]"
        data = self.buffer(self.integer(view, "buffer", None, vwhere), vwhere)
        v_offset = self.integer(view, "byteOffset", 0, vwhere)
        v_length = self.integer(view, "byteLength", None, vwhere)
        element = dtype.itemsize * ncomp
        stride = self.integer(view, "byteStride", 0, vwhere) or element
        if stride < element:
            raise self.error(f"{vwhere}.byteStride", f"{stride} is smaller than an element ({element} bytes)")
        end = offset + (stride * (count - 1) + element if count else 0)
        if end > v_length or v_offset + v_length > len(data):
            raise self.error(where, f"reads past the end of {vwhere} ({end} > {v_length} bytes)")
        if count == 0:
            return np.zeros((0, ncomp), dtype)
        strided = np.ndarray(
            (count, ncomp), dtype=dtype, buffer=data, offset=v_offset + offset, strides=(stride, dtype.itemsize)
        )
        return strided.copy()

    def check_zero_filled(self, acc: dict, count: int, awhere: str) -> None:
        """Refuse a zero-filled accessor (no bufferView) whose count is more than :data:`MAX_ZERO_FILLED`.

        Nothing in the file backs such a count, so it is capped rather than let
        a few bytes of JSON allocate gigabytes.
        """
        if "bufferView" in acc:
            return
        sparse = acc.get("sparse")
        n_sparse = sparse.get("count", 0) if isinstance(sparse, dict) else 0
        n_sparse = n_sparse if isinstance(n_sparse, int) and not isinstance(n_sparse, bool) else 0
        if count > MAX_ZERO_FILLED + max(n_sparse, 0):
            raise self.error(
                f"{awhere}.count",
                f"{count} elements without a bufferView (all zeros) is more than the {MAX_ZERO_FILLED} "
                "this reader allows beyond the sparse values",
            )

    def accessor(self, index, where: str, *, indices: bool = False) -> np.ndarray:
        """Accessor ``index`` as a (count, components) array: float64, or int64 with ``indices``."""
        acc = self.item("accessors", index, where)
        awhere = f"accessors[{index}]"
        ctype = acc.get("componentType")
        if not (isinstance(ctype, int) and ctype in _COMPONENT_TYPES):
            raise self.error(f"{awhere}.componentType", f"unknown component type {_show(ctype)}")
        kind = acc.get("type")
        if not (isinstance(kind, str) and kind in _COMPONENTS):
            raise self.error(f"{awhere}.type", f"unknown type {_show(kind)}")
        dtype, ncomp = _COMPONENT_TYPES[ctype], _COMPONENTS[kind]
        count = self.integer(acc, "count", None, awhere)
        sparse = acc.get("sparse")
        if "bufferView" in acc:
            values = self._view(
                acc["bufferView"], self.integer(acc, "byteOffset", 0, awhere), count, dtype, ncomp, awhere
            )
        else:
            self.check_zero_filled(acc, count, awhere)
            values = np.zeros((count, ncomp), dtype)
        if isinstance(sparse, dict):
            values = values.copy()
            swhere = f"{awhere}.sparse"
            n = self.integer(sparse, "count", None, swhere)
            idx, val = sparse.get("indices"), sparse.get("values")
            if not (isinstance(idx, dict) and isinstance(val, dict)):
                raise self.error(swhere, "needs indices and values objects")
            icode = idx.get("componentType")
            itype = _COMPONENT_TYPES.get(icode) if isinstance(icode, int) else None
            if itype is None or itype.kind != "u":
                raise self.error(f"{swhere}.indices.componentType", "expected an unsigned integer type")
            at = self._view(idx.get("bufferView"), self.integer(idx, "byteOffset", 0, swhere), n, itype, 1, swhere)
            at = at[:, 0].astype(np.int64)
            if n and (at.max() >= count):
                raise self.error(f"{swhere}.indices", f"index {int(at.max())} is past the accessor's {count} elements")
            values[at] = self._view(
                val.get("bufferView"), self.integer(val, "byteOffset", 0, swhere), n, dtype, ncomp, swhere
            )
        if indices:
            if dtype.kind not in "u":
                raise self.error(awhere, "indices must be unsigned integers")
            return values.astype(np.int64)
        out = values.astype(np.float64)
        if acc.get("normalized") and dtype.kind in "iu":
            top = float(np.iinfo(dtype).max)
            out = np.maximum(out / top, -1.0)
        if not np.isfinite(out).all():
            raise self.error(awhere, "holds NaN or infinite values")
        return out

    # -- materials -------------------------------------------------------------------

    def material(self, index: int | None, where: str) -> Material:
        """The :class:`Material` of glTF material ``index`` (None: raycaster's default grey)."""
        if index is not None:
            index = self.index("materials", index, where)
        if index not in self._materials:
            if index is None:
                self._materials[None] = DEFAULT_MATERIAL
            else:
                self._materials[index] = pbr_material(self, self.item("materials", index, where), index)
        return self._materials[index]


#: glTF sampler wrap codes, and ``magFilter`` NEAREST.
_WRAP_CODES = {10497: "repeat", 33071: "clamp", 33648: "mirror"}
_NEAREST = 9728
_IMAGE_SUFFIXES = {"image/png": ".png", "image/jpeg": ".jpg", "image/webp": ".webp", "image/ktx2": ".ktx2"}


def _image_bytes(gltf: GltfFile, image: dict, iwhere: str, warn_where: str):
    """The bytes of an image held inside the file (data URI or buffer view) and its suffix; None after a warning."""
    import warnings

    from .errors import RaycasterWarning

    uri = image.get("uri")
    if isinstance(uri, str) and uri.startswith("data:"):
        head, _, payload = uri.partition(",")
        mime = head[5:].split(";")[0]
        try:
            data = base64.b64decode(payload, validate=True) if head.endswith(";base64") else None
        except (binascii.Error, ValueError):
            data = None
        if data is None:
            warnings.warn(
                f"{warn_where}: {iwhere}.uri is not valid base64 image data; the material uses its colour alone",
                RaycasterWarning,
                stacklevel=4,
            )
            return None, ""
        return data, _IMAGE_SUFFIXES.get(mime, ".png")
    view_index = image.get("bufferView")
    view = gltf.item("bufferViews", view_index, f"{iwhere}.bufferView")
    vwhere = f"bufferViews[{view_index}]"
    data = gltf.buffer(gltf.integer(view, "buffer", None, vwhere), vwhere)
    offset = gltf.integer(view, "byteOffset", 0, vwhere)
    length = gltf.integer(view, "byteLength", None, vwhere)
    if offset + length > len(data):
        raise gltf.error(vwhere, f"reads past the end of its buffer ({offset + length} > {len(data)} bytes)")
    mime = image.get("mimeType")
    return bytes(data[offset : offset + length]), _IMAGE_SUFFIXES.get(mime if isinstance(mime, str) else "", ".png")


def texture_map(gltf: GltfFile, info, where: str):
    """The :class:`~raycaster.textures.TextureMap` of a ``textureInfo`` (``baseColorTexture``), or None.

    None, after a :class:`~raycaster.errors.RaycasterWarning`, when its image
    cannot be used (missing, not an image, truncated, empty: the material then
    has its factor alone); malformed JSON is an error, as elsewhere in the file.
    Each image is decoded once per file, however many materials use it.
    """
    import warnings

    from .errors import RaycasterWarning
    from .textures import TextureCache, TextureMap

    if not isinstance(info, dict):
        raise gltf.error(where, "expected an object")
    index = gltf.index("textures", info.get("index"), f"{where}.index")
    texcoord = gltf.integer(info, "texCoord", 0, where)
    tex = gltf.item("textures", index, f"{where}.index")
    twhere = f"textures[{index}]"
    label = f"{gltf.label}: {where}"
    if "source" not in tex:
        warnings.warn(
            f"{label}: {twhere} has no source image raycaster can read (only extensions such as "
            f"{', '.join(sorted(tex.get('extensions', {}) or {})) or 'none'}); the material uses its colour alone",
            RaycasterWarning,
            stacklevel=3,
        )
        return None
    source = gltf.index("images", tex.get("source"), f"{twhere}.source")
    image = gltf.item("images", source, f"{twhere}.source")
    iwhere = f"images[{source}]"
    if gltf._textures is None:
        gltf._textures = TextureCache()
    cache = gltf._textures
    uri = image.get("uri")
    if isinstance(uri, str) and not uri.startswith("data:"):
        if "://" in uri:
            raise gltf.error(
                f"{iwhere}.uri", f"expected a local file, got the URL {_show(uri)} (URLs are not followed)"
            )
        decoded = cache.get(gltf.path.parent / unquote(uri), f"{label}: {iwhere}")
    elif uri is not None and not isinstance(uri, str):
        raise gltf.error(f"{iwhere}.uri", f"expected a string, got {_show(uri)}")
    else:
        if uri is None and "bufferView" not in image:
            raise gltf.error(iwhere, "has neither a uri nor a bufferView")
        shown = f"{gltf.path} {iwhere}"

        decoded = cache.get_bytes(
            ("image", source), lambda: _image_bytes(gltf, image, iwhere, label), shown, f"{label}: {iwhere}"
        )
    if decoded is None:
        return None
    sampler = {}
    if "sampler" in tex:
        sampler = gltf.item("samplers", tex.get("sampler"), f"{twhere}.sampler")
    swhere = f"samplers[{tex.get('sampler')}]"
    wraps = []
    for key in ("wrapS", "wrapT"):
        code = sampler.get(key, 10497)
        if code not in _WRAP_CODES or isinstance(code, bool):
            raise gltf.error(f"{swhere}.{key}", f"expected 10497, 33071 or 33648, got {_show(code)}")
        wraps.append(_WRAP_CODES[code])
    nearest = sampler.get("magFilter") == _NEAREST
    return TextureMap(
        decoded, wrap_s=wraps[0], wrap_t=wraps[1], filter="nearest" if nearest else "bilinear",
        flip_v=False, texcoord=texcoord, factor="baseColorFactor",
    )  # fmt: skip


def pbr_material(gltf: GltfFile, m: dict, index: int) -> Material:
    """Map a glTF metallic-roughness material onto the lecture's coefficients (module docstring)."""
    where = f"materials[{index}]"
    pbr = m.get("pbrMetallicRoughness", {})
    if not isinstance(pbr, dict):
        raise gltf.error(f"{where}.pbrMetallicRoughness", "expected an object")
    pwhere = f"{where}.pbrMetallicRoughness"
    base = np.clip(gltf.vector(pbr, "baseColorFactor", [1.0, 1.0, 1.0, 1.0], 4, pwhere)[:3], 0.0, 1.0)
    metallic = gltf.number(pbr, "metallicFactor", 1.0, pwhere, lo=0.0, hi=1.0)
    roughness = gltf.number(pbr, "roughnessFactor", 1.0, pwhere, lo=0.0, hi=1.0)
    name = m.get("name") if isinstance(m.get("name"), str) and m.get("name") else where
    extensions = m.get("extensions") if isinstance(m.get("extensions"), dict) else {}
    tex = None
    if "baseColorTexture" in pbr:
        tex = texture_map(gltf, pbr["baseColorTexture"], f"{pwhere}.baseColorTexture")
    if "KHR_materials_unlit" in extensions:
        # Unlit: the flat base colour, as MTL's illum 0.
        return Material(
            ambient=base, diffuse=np.zeros(3), specular=np.zeros(3), shininess=1.0, name=name, ambient_map=tex
        )
    # rho_s = mix(0.04, baseColor, metallic) takes the texture in its metallic
    # part only; with metallic 0 (most textured models) it is untextured.
    return Material(
        ambient=base,
        diffuse=base,
        specular=DIELECTRIC_F0 * (1.0 - metallic) + base * metallic,
        shininess=roughness_to_shininess(roughness),
        name=name,
        ambient_map=tex,
        diffuse_map=tex,
    )


def roughness_to_shininess(roughness: float) -> float:
    """Phong ``alpha`` for a glTF ``roughness``: ``(2 / roughness^4 - 2) / 4``, clamped to [1, 1000].

    GGX with ``a = roughness^2`` is close to Blinn-Phong with exponent ``2 / a^2 - 2``;
    ``(n.h)^e`` is close to ``(r.v)^(e / 4)`` near the highlight, since the angle
    between ``n`` and ``h`` is half that between ``r`` and ``v``.

    Examples
    --------
    >>> roughness_to_shininess(0.5), roughness_to_shininess(1.0), roughness_to_shininess(0.0)
    (7.5, 1.0, 1000.0)
    """
    a2 = float(roughness) ** 4
    if a2 <= 0.0:
        return MAX_SHININESS
    return float(min(max((2.0 / a2 - 2.0) / 4.0, MIN_SHININESS), MAX_SHININESS))


# -- reading the file ------------------------------------------------------------


def read_gltf(path: str | Path, label: str | None = None) -> GltfFile:
    """Read a ``.gltf`` or ``.glb`` file (JSON, and the GLB binary chunk).

    Raises
    ------
    SceneError
        Unreadable file, invalid JSON or GLB, not glTF 2.0, or a required
        extension this reader cannot follow.
    """
    path = Path(path)
    label = str(path) if label is None else label
    if path.exists() and not path.is_file():
        raise SceneError(f"{label}: cannot read glTF file: not a regular file")
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise SceneError(f"{label}: cannot read glTF file: {exc.strerror or exc}") from None
    glb_bin = None
    if raw[:4] == _GLB_MAGIC:
        raw, glb_bin = _split_glb(raw, label)
    elif path.suffix.lower() == ".glb":
        raise SceneError(f"{label}: not a GLB file (it does not start with 'glTF')")
    try:
        doc = json.loads(raw.decode("utf-8-sig"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise SceneError(f"{label}: invalid glTF JSON: {exc}") from None
    except ValueError as exc:  # Python refuses to convert integers of more than 4300 digits
        from .parser import _too_many_digits

        raise SceneError(f"{label}: invalid glTF JSON: {_too_many_digits(exc)}") from None
    except RecursionError:
        # json recurses once per level, and gives up at about 990.
        depth, line, key, _ = deepest_nesting(raw, JSON_SKIP, base=1)
        raise _too_deep(label, key or f"line {line}", depth) from None
    depth, key = nesting(doc)
    if depth > MAX_NESTING:
        raise _too_deep(label, key, depth)
    if not isinstance(doc, dict):
        raise SceneError(f"{label}: invalid glTF: the top level is not a JSON object")
    version = doc.get("asset", {}).get("version") if isinstance(doc.get("asset"), dict) else None
    if not (isinstance(version, str) and version.startswith("2")):
        raise SceneError(f"{label}: asset.version: expected glTF 2.x, got {version!r}")
    required = doc.get("extensionsRequired", [])
    blocked = [e for e in required if e in UNSUPPORTED_REQUIRED] if isinstance(required, list) else []
    if blocked:
        raise SceneError(f"{label}: extensionsRequired: {', '.join(blocked)} is not supported (export without it)")
    return GltfFile(path=path, doc=doc, glb_bin=glb_bin, label=label)


def _too_deep(label: str, key: str | None, depth: int) -> SceneError:
    """JSON nested beyond :data:`raycaster.untrusted.MAX_NESTING` (the top-level object is one level)."""
    where = echo(key) if key else "the top level"
    return SceneError(
        f"{label}: {where}: arrays and objects nested {depth} deep; at most {MAX_NESTING} levels are allowed"
    )


def _split_glb(raw: bytes, label: str) -> tuple[bytes, bytes | None]:
    if len(raw) < 20:
        raise SceneError(f"{label}: truncated GLB file ({len(raw)} bytes)")
    _, version, length = struct.unpack_from("<4sII", raw, 0)
    if version != 2:
        raise SceneError(f"{label}: GLB version {version}; only glTF 2 is supported")
    if length > len(raw):
        raise SceneError(f"{label}: truncated GLB file ({len(raw)} of {length} bytes)")
    chunks = []
    offset = 12
    while offset + 8 <= length:
        size, kind = struct.unpack_from("<II", raw, offset)
        if offset + 8 + size > length:
            raise SceneError(f"{label}: GLB chunk at byte {offset} runs past the end of the file")
        chunks.append((kind, raw[offset + 8 : offset + 8 + size]))
        offset += 8 + size + (-size % 4)
    if not chunks or chunks[0][0] != _CHUNK_JSON:
        raise SceneError(f"{label}: the first GLB chunk is not JSON")
    binary = next((data for kind, data in chunks[1:] if kind == _CHUNK_BIN), None)
    return chunks[0][1], binary


# -- the node tree -----------------------------------------------------------------


def _quaternion_matrix(q: np.ndarray) -> np.ndarray:
    """(3, 3) rotation of the unit quaternion ``(x, y, z, w)``."""
    norm = np.linalg.norm(q)
    x, y, z, w = q / norm if norm > 0 else (0.0, 0.0, 0.0, 1.0)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def local_matrix(gltf: GltfFile, node: dict, where: str) -> np.ndarray:
    """A node's (4, 4) local transform: its ``matrix`` (column-major) or ``T @ R @ S``."""
    if "matrix" in node:
        m = gltf.vector(node, "matrix", None, 16, where).reshape(4, 4).T
        if not np.array_equal(m[3], [0.0, 0.0, 0.0, 1.0]):
            raise gltf.error(
                f"{where}.matrix", "is not affine (its last row, elements 3, 7, 11, 15, must be 0, 0, 0, 1)"
            )
        return m
    m = np.eye(4)
    t = gltf.vector(node, "translation", [0.0, 0.0, 0.0], 3, where)
    r = gltf.vector(node, "rotation", [0.0, 0.0, 0.0, 1.0], 4, where)
    s = gltf.vector(node, "scale", [1.0, 1.0, 1.0], 3, where)
    m[:3, :3] = _quaternion_matrix(r) * s[None, :]
    m[:3, 3] = t
    return m


@dataclass
class NodeInstance:
    """A node of the default scene with its world transform (world from node)."""

    index: int
    node: dict
    world: np.ndarray
    name: str


def scene_nodes(gltf: GltfFile) -> list[NodeInstance]:
    """Every node of the default scene, depth first in file order, with its world matrix.

    The default scene is ``scene``, else ``scenes[0]``; a file without scenes
    shows every root node (those no node lists as a child).
    """
    nodes = gltf.items("nodes")
    scenes = gltf.items("scenes")
    if scenes:
        index = gltf.doc.get("scene", 0)
        roots = gltf.item("scenes", index, "scene").get("nodes", [])
    else:
        children = {c for n in nodes if isinstance(n, dict) for c in n.get("children", []) if isinstance(c, int)}
        roots = [i for i in range(len(nodes)) if i not in children]
    if not isinstance(roots, list):
        raise gltf.error("scenes", "nodes: expected an array")
    out: list[NodeInstance] = []
    seen: set[int] = set()
    # Depth first, children in file order, without recursion (a deep hierarchy
    # must not exhaust the stack). glTF gives every node at most one parent, so
    # meeting a node twice means a cycle or a shared child, either invalid.
    stack = [(r, np.eye(4), "scenes") for r in reversed(roots)]
    while stack:
        i, parent, where = stack.pop()
        node = gltf.item("nodes", i, where)
        nwhere = f"nodes[{i}]"
        if i in seen:
            raise gltf.error(nwhere, "is reached twice (the node hierarchy has a cycle, or a node has two parents)")
        seen.add(i)
        with np.errstate(over="ignore", invalid="ignore"):
            world = parent @ local_matrix(gltf, node, nwhere)
        if not np.isfinite(world).all():
            raise gltf.error(nwhere, "its world transform overflows")
        name = node.get("name") if isinstance(node.get("name"), str) and node.get("name") else nwhere
        out.append(NodeInstance(i, node, world, name))
        children = node.get("children", [])
        if not isinstance(children, list):
            raise gltf.error(f"{nwhere}.children", "expected an array")
        stack.extend((c, world, f"{nwhere}.children") for c in reversed(children))
    return out


# -- meshes ---------------------------------------------------------------------------


def _primitive_faces(gltf: GltfFile, prim: dict, n_vertices: int, where: str) -> np.ndarray | None:
    """(F, 3) triangle indices of a primitive; None for points and lines."""
    mode = prim.get("mode", _TRIANGLES)
    if mode not in (_TRIANGLES, _STRIP, _FAN):
        return None
    from .resources import check_geometry_memory

    if "indices" in prim:
        acc = gltf.item("accessors", prim["indices"], f"{where}.indices")
        count = acc.get("count")
        if isinstance(count, int) and not isinstance(count, bool):
            # A count the file cannot back is refused as such before it is
            # priced: it is the file that is wrong, whatever memory this
            # machine has free (priced first, the message depended on it).
            gltf.check_zero_filled(acc, count, f"accessors[{prim['indices']}]")
            # Before the indices are expanded: a count costs a few bytes to claim.
            triangles = count // 3 if mode == _TRIANGLES else count
            check_geometry_memory(triangles, f"{gltf.label}: accessors[{prim['indices']}]")
        flat = gltf.accessor(prim["indices"], f"{where}.indices", indices=True)[:, 0]
    else:
        flat = np.arange(n_vertices, dtype=np.int64)
    if mode == _TRIANGLES:
        return flat[: flat.size - flat.size % 3].reshape(-1, 3)
    k = np.arange(max(flat.size - 2, 0))
    if mode == _STRIP:
        # Every other triangle of a strip is flipped back to counter-clockwise.
        odd = k % 2 == 1
        a = np.where(odd, flat[k + 1], flat[k])
        b = np.where(odd, flat[k], flat[k + 1])
        return np.stack([a, b, flat[k + 2]], axis=1)
    return np.stack([flat[k + 1], flat[k + 2], np.full(k.size, flat[0] if flat.size else 0)], axis=1)


def _flat_normals(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each triangle with its own three vertices, all carrying its face normal.

    glTF: "When normals are not specified, client implementations MUST calculate
    flat normals."
    """
    tri = vertices[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.divide(n, length, out=np.zeros_like(n), where=length > 0)
    count = faces.shape[0]
    return tri.reshape(-1, 3), np.arange(3 * count, dtype=np.int64).reshape(count, 3), np.repeat(n, 3, axis=0)


def mesh_triangles(gltf: GltfFile, mesh_index: int, *, normals: str = "auto", where: str = "") -> TriangleSet | None:
    """All triangle primitives of glTF mesh ``mesh_index`` as one :class:`TriangleSet` in mesh space.

    Parameters
    ----------
    normals : {"auto", "smooth", "flat"}
        ``auto``: the file's ``NORMAL`` where a primitive has it, flat normals where
        not (as glTF requires). ``smooth``: computed crease-preserving normals.
        ``flat``: the triangle normal.

    Returns
    -------
    TriangleSet or None
        None when the mesh has no triangles (only points or lines).
    """
    from .triangles import assemble_triangles, smooth_normals_of_parts, validate_triangles

    mesh = gltf.item("meshes", mesh_index, where)
    mwhere = f"meshes[{mesh_index}]"
    primitives = mesh.get("primitives", [])
    if not isinstance(primitives, list):
        raise gltf.error(f"{mwhere}.primitives", "expected an array")
    parts = []
    for p, prim in enumerate(primitives):
        pwhere = f"{mwhere}.primitives[{p}]"
        if not isinstance(prim, dict) or not isinstance(prim.get("attributes"), dict):
            raise gltf.error(pwhere, "expected an object with attributes")
        attributes = prim["attributes"]
        if "POSITION" not in attributes:
            continue  # nothing to place (the spec allows it, for extensions)
        vertices = gltf.accessor(attributes["POSITION"], f"{pwhere}.attributes.POSITION")
        if vertices.shape[1] != 3:
            raise gltf.error(f"{pwhere}.attributes.POSITION", "expected VEC3")
        faces = _primitive_faces(gltf, prim, vertices.shape[0], pwhere)
        if faces is None or faces.shape[0] == 0:
            continue
        keep = validate_triangles(vertices, faces, f"{gltf.label}: {pwhere}")
        faces = faces[keep]
        if faces.shape[0] == 0:
            continue
        file_normals = None
        if "NORMAL" in attributes:
            file_normals = gltf.accessor(attributes["NORMAL"], f"{pwhere}.attributes.NORMAL")
            if file_normals.shape != vertices.shape:
                raise gltf.error(f"{pwhere}.attributes.NORMAL", "expected one VEC3 per position")
        material = gltf.material(prim.get("material"), f"{pwhere}.material")
        corner_uv, material = _corner_uv(gltf, attributes, material, vertices.shape[0], faces, pwhere)
        if normals == "flat":
            n = np.zeros_like(vertices)
        elif normals == "smooth":
            n = None  # computed below, over all the mesh's primitives at once
        elif file_normals is not None:
            n = file_normals
        else:
            vertices, faces, n = _flat_normals(vertices, faces)
        parts.append((vertices, faces, n, material, corner_uv))
    if not parts:
        return None
    if normals == "smooth":
        smoothed = smooth_normals_of_parts([part[:2] for part in parts])
        parts = [(v, f, n, part[3], part[4]) for (v, f, n), part in zip(smoothed, parts, strict=True)]
    return assemble_triangles(parts, flat=normals == "flat")


def _corner_uv(gltf: GltfFile, attributes: dict, material: Material, count: int, faces: np.ndarray, pwhere: str):
    """The (F, 3, 2) UVs at ``faces``' corners from the ``TEXCOORD_n`` the material's texture names.

    Read only for a textured material. A primitive without that set cannot be
    textured: it gets an untextured copy of the material, after a warning.
    Returns ``(corner_uv or None, material)``.
    """
    import dataclasses
    import warnings

    from .errors import RaycasterWarning

    tex = material.diffuse_map or material.ambient_map
    if tex is None:
        return None, material
    key = f"TEXCOORD_{tex.texcoord}"
    if key not in attributes:
        warnings.warn(
            f"{gltf.label}: {pwhere}.attributes: no {key}, which its material's texture uses; "
            "the primitive is drawn with the material's colour alone",
            RaycasterWarning,
            stacklevel=3,
        )
        return None, dataclasses.replace(material, ambient_map=None, diffuse_map=None, specular_map=None)
    uv = gltf.accessor(attributes[key], f"{pwhere}.attributes.{key}")
    if uv.shape != (count, 2):
        raise gltf.error(f"{pwhere}.attributes.{key}", "expected one VEC2 per position")
    return uv[faces], material


#: Largest world coordinate accepted: Embree traces float32 (max 3.4e38).
MAX_COORDINATE = 1e30


def _extreme_points(vertices: np.ndarray) -> np.ndarray:
    """The vertices that can be extreme in some direction: those of the convex hull.

    An affine map takes the hull's vertices to the hull of the image, so the
    bounds of an instance, and the check that it fits float32, need only these:
    a few hundred points for a mesh of a million, instead of all of them for
    every node that instances it. All the vertices when qhull cannot make a hull
    (a flat or tiny mesh).
    """
    if vertices.shape[0] <= 64:
        return vertices
    from scipy.spatial import ConvexHull, QhullError

    try:
        return vertices[ConvexHull(vertices).vertices]
    except (QhullError, ValueError):
        return vertices


def _world_vertices(gltf: GltfFile, inst: NodeInstance, vertices: np.ndarray) -> np.ndarray:
    """``vertices`` of the instance's mesh in world space, checked to fit Embree's float32."""
    with np.errstate(over="ignore", invalid="ignore"):
        world = transform_points(inst.world, vertices)
        ok = bool(np.all(np.abs(world) < MAX_COORDINATE))
    if not ok:
        raise gltf.error(f"nodes[{inst.index}]", f"places vertices beyond {MAX_COORDINATE:g}, too far for float32")
    return world


def _invertible(m: np.ndarray) -> bool:
    with np.errstate(all="ignore"):
        return bool(np.linalg.cond(m[:3, :3]) < 1e12)


def load_gltf_mesh(path: str | Path, *, normals: str = "auto", where: str = "mesh") -> TriangleSet:
    """Every mesh instance of a glTF file's default scene, in the file's world space, as one triangle set.

    What ``shape = "mesh"`` uses: geometry and materials; cameras and lights are
    not read. Instances whose transform is singular (scaled to zero) are left out.

    Examples
    --------
    >>> tris = load_gltf_mesh("../shared/data/gltf/Box.gltf")  # doctest: +SKIP
    >>> tris.triangle_count, tris.materials[0].diffuse  # doctest: +SKIP
    (12, array([0.8, 0. , 0. ]))
    """
    from .resources import check_geometry_memory

    gltf = read_gltf(path, label=f"{where}: {path}")
    cache: dict[int, TriangleSet | None] = {}
    instances = []
    for inst in scene_nodes(gltf):
        if "mesh" not in inst.node or not _invertible(inst.world):
            continue
        index = gltf.index("meshes", inst.node["mesh"], f"nodes[{inst.index}].mesh")
        if index not in cache:
            cache[index] = mesh_triangles(gltf, index, normals=normals, where=f"nodes[{inst.index}].mesh")
        if cache[index] is not None:
            instances.append((inst, cache[index]))
    # One shape holds every instance baked in: refuse before copying, as a
    # few nodes can instance a large mesh many times over.
    check_geometry_memory(sum(tris.faces.shape[0] for _, tris in instances), f"{gltf.label}: nodes")
    all_v, all_f, all_n, all_m, all_uv = [], [], [], [], []
    shared: list[Material] = []  # every instance's materials, on one list
    position: dict[int, int] = {}  # id(material) -> its index in shared
    offset = 0
    for inst, tris in instances:
        all_v.append(_world_vertices(gltf, inst, tris.vertices))
        all_n.append(transform_normals(inst.world, tris.normals))
        # A mirroring node reverses the winding, and with it the geometric normal
        # the two-sided flip trusts: restore it (as raycaster.geometry does for objects).
        mirrored = np.linalg.det(inst.world[:3, :3]) < 0
        all_f.append((tris.faces[:, [0, 2, 1]] if mirrored else tris.faces) + offset)
        all_uv.append(None if tris.uv is None else (tris.uv[:, [0, 2, 1]] if mirrored else tris.uv))
        for material in tris.materials:
            if id(material) not in position:
                position[id(material)] = len(shared)
                shared.append(material)
        remap = np.asarray([position[id(m)] for m in tris.materials], np.int32)
        all_m.append(remap[tris.face_material])
        offset += tris.vertices.shape[0]
    if not all_f:
        raise SceneError(f"{where}: glTF file {path} has no triangles in its default scene")
    faces = np.vstack(all_f).astype(np.int32)
    from .triangles import _corner_uv as stack_uv

    return TriangleSet(
        vertices=np.vstack(all_v),
        faces=faces,
        normals=np.vstack(all_n),
        part=np.full(faces.shape[0], FLAT, dtype=np.int8),
        flat=normals == "flat",
        face_material=np.concatenate(all_m),
        materials=shared,
        uv=stack_uv(all_uv, [f.shape[0] for f in all_f]),
    )


# -- whole scenes ------------------------------------------------------------------


def _axes(gltf: GltfFile, inst: NodeInstance) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A node's world origin, and its local -Z and +Y as unit world directions."""
    linear = inst.world[:3, :3]
    forward = linear @ np.array([0.0, 0.0, -1.0])
    up = linear @ np.array([0.0, 1.0, 0.0])
    f_len, u_len = np.linalg.norm(forward), np.linalg.norm(up)
    if not (f_len > 1e-12 and u_len > 1e-12 and np.isfinite(f_len) and np.isfinite(u_len)):
        raise gltf.error(f"nodes[{inst.index}]", "its world transform collapses the local axes (scale 0?)")
    return inst.world[:3, 3].copy(), forward / f_len, up / u_len


def image_size(aspect: float | None, width: int | None, height: int | None) -> tuple[int, int]:
    """The image size: as given, else the missing side from ``aspect`` (width / height).

    Examples
    --------
    >>> image_size(None, None, None), image_size(1.0, None, None), image_size(2.0, 300, None)
    ((640, 480), (480, 480), (300, 150))
    """
    aspect = aspect or DEFAULT_ASPECT
    if width and height:
        return int(width), int(height)
    if width:
        return int(width), max(1, round(width / aspect))
    height = int(height or DEFAULT_HEIGHT)
    return max(1, round(height * aspect)), height


def _camera(gltf: GltfFile, inst: NodeInstance, index: int) -> tuple[Camera, float | None]:
    """Our camera for glTF camera ``index`` on node ``inst``, and its aspect ratio (or None)."""
    cam = gltf.item("cameras", index, f"nodes[{inst.index}].camera")
    where = f"cameras[{index}]"
    eye, forward, up = _axes(gltf, inst)
    if not np.all(np.abs(eye) < MAX_COORDINATE):
        raise gltf.error(f"nodes[{inst.index}]", f"places the camera beyond {MAX_COORDINATE:g}, too far for float32")
    kind = cam.get("type")
    if kind == "perspective":
        p = cam.get("perspective")
        if not isinstance(p, dict):
            raise gltf.error(f"{where}.perspective", "missing (a perspective camera needs it)")
        yfov = gltf.number(p, "yfov", None, f"{where}.perspective", lo=0.0, hi=math.pi)
        if not 0.0 < yfov < math.pi:
            raise gltf.error(f"{where}.perspective.yfov", f"expected radians in (0, pi), got {yfov!r}")
        aspect = None
        if "aspectRatio" in p:
            aspect = gltf.number(p, "aspectRatio", None, f"{where}.perspective")
            if aspect <= 0:
                raise gltf.error(f"{where}.perspective.aspectRatio", f"expected a positive number, got {aspect!r}")
        camera = Camera(type="perspective", eye=eye, look_at=eye + forward, up=up, fov_deg=math.degrees(yfov))
        return camera, aspect
    if kind == "orthographic":
        o = cam.get("orthographic")
        if not isinstance(o, dict):
            raise gltf.error(f"{where}.orthographic", "missing (an orthographic camera needs it)")
        owhere = f"{where}.orthographic"
        xmag, ymag = gltf.number(o, "xmag", None, owhere), gltf.number(o, "ymag", None, owhere)
        if xmag == 0 or ymag == 0:
            raise gltf.error(owhere, f"xmag and ymag must not be zero, got {xmag!r}, {ymag!r}")
        znear = gltf.number(o, "znear", 1.0, owhere, lo=0.0)
        camera = Camera(
            type="orthographic",
            eye=eye,
            look_at=eye + forward,
            up=up,
            fov_deg=None,
            window=(-xmag, xmag, -ymag, ymag),
            near=znear if znear > 0 else 1.0,
        )
        return camera, abs(xmag / ymag)
    raise gltf.error(f"{where}.type", f"expected 'perspective' or 'orthographic', got {_show(kind)}")


def camera_nodes(gltf: GltfFile, nodes: list[NodeInstance]) -> list[tuple[NodeInstance, int]]:
    """``(node, camera index)`` for every node of the default scene that carries a camera."""
    return [(inst, inst.node["camera"]) for inst in nodes if "camera" in inst.node]


def _pick_camera(gltf: GltfFile, nodes: list[NodeInstance], camera: int | str | None):
    found = camera_nodes(gltf, nodes)
    if camera is None:
        return found[0] if found else None
    for inst, index in found:
        cam = gltf.item("cameras", index, f"nodes[{inst.index}].camera")
        if camera in (index, str(index), cam.get("name"), inst.node.get("name")):
            return inst, index
    names = [f"{i} ({gltf.item('cameras', i, 'cameras').get('name') or inst.name})" for inst, i in found[:20]]
    listed = echo(", ".join(names)) or "none"  # the file's names, bounded: it may hold thousands
    raise gltf.error("cameras", f"no camera {echo(repr(camera))} in the default scene (it has: {listed})")


def default_camera(points: np.ndarray | None, aspect: float, *, view: str = "iso", up: str = "y") -> Camera:
    """A perspective camera that frames the points (:func:`raycaster.framing.frame_points`), by default
    from the ``iso`` view: in front, above and to the right."""
    if points is None:
        return Camera(fov_deg=DEFAULT_FOV_DEG)
    from .framing import fit_points, frame_points

    return frame_points(fit_points(points), aspect, view=view, up=up, fov_deg=DEFAULT_FOV_DEG)


def punctual_lights(gltf: GltfFile, nodes: list[NodeInstance]) -> list[Light]:
    """``KHR_lights_punctual`` lights placed by the nodes of the default scene."""
    ext = gltf.doc.get("extensions", {})
    table = ext.get("KHR_lights_punctual", {}) if isinstance(ext, dict) else {}
    defs = table.get("lights", []) if isinstance(table, dict) else []
    if not isinstance(defs, list):
        raise gltf.error("extensions.KHR_lights_punctual.lights", "expected an array")
    lights = []
    for inst in nodes:
        node_ext = inst.node.get("extensions", {})
        ref = node_ext.get("KHR_lights_punctual") if isinstance(node_ext, dict) else None
        if not isinstance(ref, dict) or "light" not in ref:
            continue
        where = f"nodes[{inst.index}].extensions.KHR_lights_punctual.light"
        index = ref["light"]
        if not (isinstance(index, int) and 0 <= index < len(defs) and isinstance(defs[index], dict)):
            raise gltf.error(where, f"light {_show(index)} does not exist (the file defines {len(defs)})")
        lights.append(punctual_light(gltf, defs[index], index, inst))
    return lights


def punctual_light(gltf: GltfFile, d: dict, index: int, inst: NodeInstance) -> Light:
    """Our :class:`Light` for one ``KHR_lights_punctual`` light on a node (module docstring)."""
    where = f"extensions.KHR_lights_punctual.lights[{index}]"
    color = np.clip(gltf.vector(d, "color", [1.0, 1.0, 1.0], 3, where), 0.0, None)
    intensity = gltf.number(d, "intensity", 1.0, where, lo=0.0)
    with np.errstate(over="ignore"):
        rgb = color * intensity * LIGHT_SCALE
    if not np.isfinite(rgb).all():
        raise gltf.error(where, "color * intensity overflows")
    name = d.get("name") if isinstance(d.get("name"), str) and d.get("name") else inst.name
    position = inst.world[:3, 3].copy()
    if not np.all(np.abs(position) < MAX_COORDINATE):
        raise gltf.error(f"nodes[{inst.index}]", f"places a light beyond {MAX_COORDINATE:g}, too far for float32")
    kind = d.get("type")
    if kind == "point":  # needs no direction, so a node scaled to zero still places it
        return Light("point", position=position, diffuse=rgb, specular=rgb, attenuation=(0.0, 0.0, 1.0), name=name)
    if kind not in ("spot", "directional"):
        raise gltf.error(f"{where}.type", f"expected 'point', 'spot' or 'directional', got {_show(kind)}")
    _, forward, _ = _axes(gltf, inst)
    if kind == "directional":
        return Light("directional", direction=forward, diffuse=rgb, specular=rgb, name=name)
    spot = d.get("spot", {})
    if not isinstance(spot, dict):
        raise gltf.error(f"{where}.spot", "expected an object")
    outer = gltf.number(spot, "outerConeAngle", math.pi / 4, f"{where}.spot", lo=0.0, hi=math.pi / 2)
    inner = gltf.number(spot, "innerConeAngle", 0.0, f"{where}.spot", lo=0.0, hi=math.pi / 2)
    if outer <= 0:
        raise gltf.error(f"{where}.spot.outerConeAngle", "must be greater than 0")
    cutoff = math.degrees(outer)
    return Light(
        "spot",
        position=position,
        direction=forward,
        diffuse=rgb,
        specular=rgb,
        attenuation=(0.0, 0.0, 1.0),
        cutoff_deg=cutoff,
        penumbra_deg=min(max(cutoff - math.degrees(inner), 0.0), cutoff),
        name=name,
    )


def _why_nothing_to_render(gltf: GltfFile, nodes: list[NodeInstance]) -> tuple[str, str]:
    """Where and what, for a default scene without a single triangle."""
    if not nodes:
        if gltf.items("scenes"):
            index = gltf.doc.get("scene", 0)
            return f"scenes[{index}].nodes", "the default scene has no nodes: nothing to render"
        if gltf.items("nodes"):
            return "nodes", "every node is another node's child (a cycle), so no node is a root: nothing to render"
        return "", "the file has no nodes: nothing to render"
    if not any("mesh" in inst.node for inst in nodes):
        return "scenes", "no node of the default scene has a mesh: nothing to render"
    return "meshes", "the default scene's meshes hold no triangles (only points or lines): nothing to render"


def load_gltf_scene(
    path: str | Path,
    *,
    width: int | None = None,
    height: int | None = None,
    camera: int | str | None = None,
    require_triangles: bool = False,
    view: str | None = None,
    up: str = "y",
) -> Scene:
    """A whole scene from a glTF file: its meshes, camera and lights.

    Parameters
    ----------
    path : str or Path
        ``.gltf`` or ``.glb``.
    width, height : int, optional
        Image size; a missing side follows the camera's aspect ratio (default
        height :data:`DEFAULT_HEIGHT`).
    camera : int or str, optional
        Which camera: an index into the file's ``cameras``, or a camera's or
        node's name. Default: the first camera node of the default scene; a file
        without one gets :func:`default_camera`.
    require_triangles : bool
        Raise :class:`SceneError`, saying why, when the default scene has no
        triangles (only points or lines, no nodes, or nodes that are each
        other's children): what the ``raycaster`` command asks, where the
        render would be the background alone. A program may want the lights
        and camera of such a file, so the default is False.

    Returns
    -------
    Scene
        One object per node with a mesh (world transform of the node, the
        mesh's own per-primitive materials); no named materials. A file without
        lights gets a directional headlight along the view.

    Examples
    --------
    >>> scene = load_gltf_scene("../shared/data/gltf/cameras/Cameras.gltf", camera=1)  # doctest: +SKIP
    >>> scene.camera.type, scene.camera.window, (scene.image.width, scene.image.height)  # doctest: +SKIP
    ('orthographic', (-1.0, 1.0, -1.0, 1.0), (480, 480))
    """
    path = Path(path)
    gltf = read_gltf(path)
    nodes = scene_nodes(gltf)
    # One Mesh per glTF mesh, the same object for every node that instances it
    # (each node's placement is its SceneObject's transform): it is read and
    # validated once, and the renderer builds one BVH per shape object.
    cache: dict[int, tuple[Mesh, np.ndarray] | None] = {}
    objects = []
    extents = []  # each instance's extreme points in world space, for the framing
    for inst in nodes:
        if "mesh" not in inst.node or not _invertible(inst.world):
            continue
        index = gltf.index("meshes", inst.node["mesh"], f"nodes[{inst.index}].mesh")
        if index not in cache:
            tris = mesh_triangles(gltf, index, where=f"nodes[{inst.index}].mesh")
            cache[index] = None if tris is None else (Mesh(path=path, triangles=tris), _extreme_points(tris.vertices))
        if cache[index] is None:
            continue
        mesh, extremes = cache[index]
        extents.append(_world_vertices(gltf, inst, extremes))
        objects.append(SceneObject(mesh, material=None, transform=inst.world, name=inst.name))
    if require_triangles and not objects:
        # Rendering would give the background alone, with exit 0: as shape = "mesh" does, say why instead.
        raise gltf.error(*_why_nothing_to_render(gltf, nodes))
    if view is not None and camera is not None:
        raise SceneError(f"{gltf.label}: --view frames the meshes itself; give --camera or --view, not both")
    picked = None if view is not None else _pick_camera(gltf, nodes, camera)
    if picked is None:
        w, h = image_size(None, width, height)
        cam = default_camera(np.vstack(extents) if objects else None, w / h, view=view or "iso", up=up)
    else:
        cam, aspect = _camera(gltf, *picked)
        w, h = image_size(aspect, width, height)
    try:
        cam.basis()
    except SceneError as exc:
        raise gltf.error("cameras", str(exc)) from None
    lights = punctual_lights(gltf, nodes)
    if not lights:
        _, _, view = cam.basis()
        white = np.full(3, HEADLIGHT_INTENSITY)
        lights = [
            Light(
                "directional",
                direction=-view,
                ambient=np.full(3, HEADLIGHT_AMBIENT),
                diffuse=white,
                specular=white,
                name="headlight",
            )
        ]
    return Scene(image=ImageSettings(width=w, height=h), camera=cam, lights=lights, objects=objects, path=path)
