"""Key paths into a scene file, and the scene re-made with values written in.

A key path names one value of a TOML scene file in the file's own terms, the
same paths that error messages use::

    materials.m.shininess      lights[0].position      camera.eye
    objects[2].transform       image.tessellation_tolerance
    materials."my red".diffuse objects[0].transform.rotate.degrees

:class:`SceneDocument` holds a scene file's tables. ``doc.scene({key: value,
...})`` writes the values into a copy of the tables and parses that, with the
very parser that reads files, so an edited scene is *by construction* the scene
of the file with those values written in (a sweep frame, a viewer edit), and a
bad value is refused with the parser's own ``file: key: what is wrong``.

Re-parsing is cheap; loading meshes and building BVHs is not, so neither is
done again:

- the document keeps the meshes it has loaded, and each parse reuses them (the
  same :class:`~raycaster.shapes.Mesh` object, hence the same cache key);
- the render cache of the last scene it made (:mod:`raycaster.geometry`) is
  handed on to the next, whose keys then find the tessellations and BVHs that
  still hold. An edit of a material, a light or the camera rebuilds no BVH.

The handover means the previous scene starts again from nothing if rendered
after the next one is made; a document is for one sequence of edits at a time.
"""

from __future__ import annotations

import copy
import math
import os
import re
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from .errors import SceneError
from .parser import _BARE_KEY, parse_scene, read_document
from .scene import Scene

__all__ = ["SceneDocument", "format_key", "parse_key", "parse_values", "plain"]

# A segment: a bare key or a "quoted" one, then any number of [index].
_SEGMENT = re.compile(r'\s*(?:([A-Za-z0-9_-]+)|"((?:[^"\\]|\\.)*)")((?:\s*\[\s*\d+\s*\])*)\s*')
_INDEX = re.compile(r"\[\s*(\d+)\s*\]")
_RANGE = re.compile(r"^\s*([^:\s]+)\s*:\s*([^:\s]+)\s*:\s*([^:\s]+)\s*$")

#: Tables whose keys all have defaults, so that a file may leave them out: an
#: edit of ``image.width`` in a file without ``[image]`` makes the table. Any
#: other missing table (a material that is not defined, say) is an error, never
#: made up.
_OPTIONAL_TABLES = frozenset({"image", "camera", "transform", "rotate"})


def parse_key(key: str) -> tuple[str | int, ...]:
    """Split a key path into table keys (str) and array indices (int).

    Parameters
    ----------
    key : str
        As ``lights[0].position`` or ``materials."my red".diffuse``.

    Returns
    -------
    tuple of str and int

    Raises
    ------
    SceneError
        If ``key`` is not a key path.

    Examples
    --------
    >>> parse_key('lights[1].position')
    ('lights', 1, 'position')
    >>> parse_key('materials."my red".shininess')
    ('materials', 'my red', 'shininess')
    """
    parts: list[str | int] = []
    pos = 0
    text = str(key)
    while True:
        m = _SEGMENT.match(text, pos)
        if m is None or m.end() == pos:
            raise SceneError(f"{text}: not a key path (expected keys joined by dots, as lights[0].position)")
        bare, quoted, indices = m.groups()
        parts.append(bare if bare is not None else _unquote(quoted))
        parts.extend(int(i) for i in _INDEX.findall(indices))
        pos = m.end()
        if pos == len(text):
            return tuple(parts)
        if text[pos] != ".":
            raise SceneError(f"{text}: not a key path (unexpected {text[pos]!r} at character {pos + 1})")
        pos += 1


def _unquote(quoted: str) -> str:
    return tomllib.loads(f'k = "{quoted}"')["k"]


def format_key(parts: tuple[str | int, ...]) -> str:
    """The key path of ``parts``, spelt as :func:`parse_key` reads it and error messages print it."""
    out = ""
    for p in parts:
        if isinstance(p, int):
            out += f"[{p}]"
        else:
            seg = p if _BARE_KEY.fullmatch(p) else '"' + p.replace("\\", "\\\\").replace('"', '\\"') + '"'
            out += f".{seg}" if out else seg
    return out


def parse_values(text: str, *, key: str = "") -> list:
    """The values of ``--sweep KEY=VALUES``: a TOML array, or ``START:STOP:COUNT``.

    ``START:STOP:COUNT`` gives COUNT evenly spaced numbers from START to STOP
    inclusive, as :func:`numpy.linspace` does.

    Examples
    --------
    >>> parse_values("[1, 5, 20]")
    [1, 5, 20]
    >>> parse_values("0:1:3")
    [0.0, 0.5, 1.0]
    """
    where = f"--sweep {key}" if key else "--sweep"
    m = _RANGE.match(text)
    if m is not None:
        try:
            start, stop = float(m.group(1)), float(m.group(2))
            count = int(m.group(3))
        except ValueError:
            raise SceneError(
                f"{where}: expected START:STOP:COUNT (two numbers and a whole count), got {text!r}"
            ) from None
        if not (math.isfinite(start) and math.isfinite(stop)):
            raise SceneError(f"{where}: START and STOP must be finite, got {text!r}")
        if count < 1:
            raise SceneError(f"{where}: COUNT must be at least 1, got {count}")
        return [float(v) for v in np.linspace(start, stop, count)]
    try:
        values = tomllib.loads(f"v = {text}")["v"]
    except (tomllib.TOMLDecodeError, ValueError) as exc:
        raise SceneError(f"{where}: expected a TOML array such as [1, 5, 20] or START:STOP:COUNT ({exc})") from None
    if not isinstance(values, list):
        raise SceneError(f"{where}: expected a TOML array such as [1, 5, 20] or START:STOP:COUNT, got {text!r}")
    if not values:
        raise SceneError(f"{where}: the array is empty")
    return values


def plain(value: Any) -> Any:
    """``value`` as TOML would give it: numpy arrays and tuples as lists, numpy scalars as Python ones."""
    if isinstance(value, np.ndarray):
        return plain(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if isinstance(value, Mapping):
        return {str(k): plain(v) for k, v in value.items()}
    return value


class SceneDocument:
    """A TOML scene file's tables, from which scenes with values written in are made.

    Parameters
    ----------
    data : mapping
        The file's tables, as :func:`tomllib.load` gives them (copied).
    path : path-like or None
        The file: it prefixes messages and is the base of relative mesh paths.

    Examples
    --------
    >>> doc = SceneDocument({"materials": {"m": {"shininess": 5}}})
    >>> doc.scene({"materials.m.shininess": 50}).materials["m"].shininess
    50.0
    >>> doc.get("materials.m.shininess")
    5
    """

    def __init__(self, data: Mapping, path: str | os.PathLike | None = None) -> None:
        self.data: dict = copy.deepcopy(dict(data))
        self.path = None if path is None else Path(path)
        self._meshes: dict = {}
        self._last: Scene | None = None

    @classmethod
    def from_file(cls, path: str | os.PathLike) -> SceneDocument:
        """Read a TOML scene file (a glTF or mesh file has no key paths of its own)."""
        suffix = Path(path).suffix.lower()
        if suffix in (".gltf", ".glb"):
            raise SceneError(f"{path}: key paths name values of a TOML scene file; a glTF file has none")
        return cls(read_document(path), path)

    @property
    def label(self) -> str:
        return "" if self.path is None else f"{self.path}: "

    def get(self, key: str) -> Any:
        """The value at ``key`` in the file, or raise SceneError if the file does not give one."""
        node: Any = self.data
        parts = parse_key(key)
        for i, p in enumerate(parts):
            try:
                node = node[p]
            except (KeyError, IndexError, TypeError):
                raise SceneError(f"{self.label}{format_key(parts[: i + 1])}: not given in the file") from None
        return node

    def with_values(self, edits: Mapping[str, Any]) -> dict:
        """A copy of the tables with each ``key: value`` of ``edits`` written in.

        Only the structure is checked here (each array index must exist, and a
        missing table is made only where the file may leave it out); the values
        are checked by the parser, as they would be in a file.
        """
        data = copy.deepcopy(self.data)
        for key, value in edits.items():
            parts = parse_key(key)
            node: Any = data
            for i, p in enumerate(parts):
                last = i == len(parts) - 1
                where = format_key(parts[: i + 1])
                if isinstance(p, int):
                    if not isinstance(node, list):
                        raise SceneError(
                            f"{self.label}{format_key(parts[:i])}: not an array, so {where} does not exist"
                        )
                    if p >= len(node):
                        n = len(node)
                        have = f"{n} ({format_key(parts[:i])}[0] to [{n - 1}])" if n > 1 else f"{n}"
                        raise SceneError(f"{self.label}{where}: no such entry (the file has {have})")
                elif not isinstance(node, dict):
                    raise SceneError(f"{self.label}{format_key(parts[:i])}: not a table, so {where} does not exist")
                if last:
                    node[p] = plain(value)
                elif isinstance(p, str) and p not in node:
                    if p not in _OPTIONAL_TABLES:
                        raise SceneError(f"{self.label}{where}: not in the file (only a value it gives can be edited)")
                    node[p] = {}
                    node = node[p]
                else:
                    node = node[p]
        return data

    def scene(self, edits: Mapping[str, Any] | None = None, *, keep: bool = True) -> Scene:
        """The scene of the file with ``edits`` written in.

        Parameters
        ----------
        edits : mapping of str to value, optional
            Key path to value, as ``{"lights[0].position": [3, 4, 5]}``.
        keep : bool
            Hand the render cache of the last scene made on to this one (and
            keep this one's for the next). False only checks the values.

        Raises
        ------
        SceneError
            ``file: key: what is wrong``, as for the file itself.
        """
        data = self.with_values(edits) if edits else self.data
        scene = parse_scene(data, self.path, meshes=self._meshes)
        if keep:
            last = self._last
            if last is not None and "_render_cache" in last.__dict__:
                scene.__dict__["_render_cache"] = last.__dict__.pop("_render_cache")
            self._last = scene
        return scene

    def to_toml(self, edits: Mapping[str, Any] | None = None) -> str:
        """The file's tables, with ``edits`` written in, as TOML text (comments are not kept)."""
        import tomli_w

        return tomli_w.dumps(self.with_values(edits) if edits else self.data)
