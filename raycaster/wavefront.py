"""Wavefront OBJ and MTL: what trimesh gets wrong, done here; materials mapped onto the lecture's model.

trimesh parses MTL files too, but its ``SimpleMaterial`` rounds every colour to
uint8, and a colour line with a trailing ``# comment`` fails to parse and becomes
0.4 grey without a word. So the OBJ's ``mtllib`` files are parsed here, line by
line, and trimesh is used only for the geometry and for which faces use which
``usemtl`` name (see :func:`raycaster.meshes.load_mesh`). trimesh (5.2) also
misreads tab-separated and relative-index OBJ statements; :func:`normalize_obj`
rewrites the text into the form it reads correctly first.

The mapping onto :class:`raycaster.materials.Material` (``docs/formats.md``)::

    rho_a = Ka   (missing: Kd)          rho_d = Kd   (missing: the default grey 0.7)
    rho_s = Ks   (missing: 0)           alpha = Ns   (missing: 1; below 1: 1)

    illum 0  "colour on, ambient off": the flat colour Kd -> rho_a = Kd, rho_d = rho_s = 0
    illum 1  ambient + Lambert        -> rho_s = 0
    illum 2  ambient + Lambert + highlight (the default when illum is absent);
             illum 3..10 (mirror, glass, ...) keep their local part, as 2

Every coefficient is clamped to [0, 1], the range the lecture gives them.
Texture maps scale them per hit (:mod:`raycaster.textures`)::

    map_Kd -> rho_d = Kd x texel      map_Ks -> rho_s = Ks x texel
    map_Ka -> rho_a = Ka x texel      (no map_Ka and no Ka: map_Kd, as rho_a = Kd)
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import SceneError
from .materials import Material
from .untrusted import echo

#: The diffuse reflectance of a material whose MTL entry has no ``Kd``; the same
#: grey as :data:`raycaster.scene.DEFAULT_MATERIAL`.
DEFAULT_KD = (0.7, 0.7, 0.7)
#: ``alpha`` for an entry without ``Ns``, and the smallest ``Ns`` kept as given
#: (``Ns 0``, which Blender writes for a fully rough material, would make
#: ``phong^0 = 1`` over the whole lit side).
DEFAULT_NS = 1.0
MIN_NS = 1.0
#: ``illum`` when an entry has none: the full local model.
DEFAULT_ILLUM = 2

# CIE XYZ (D65) to linear Rec.709 RGB, for colours written as ``Ka xyz X Y Z``.
_XYZ_TO_RGB = np.array(
    [
        [3.2404542, -1.5371385, -0.4985314],
        [-0.9692660, 1.8760108, 0.0415560],
        [0.0556434, -0.2040259, 1.0572252],
    ]
)

_COLOR_KEYS = ("ka", "kd", "ks")


@dataclass
class MtlEntry:
    """One ``newmtl`` block, with the values it states (absent ones are absent).

    Attributes
    ----------
    name : str
    colors : dict of str to (3,) float64
        ``"ka"``, ``"kd"``, ``"ks"`` as written (before clamping).
    ns : float or None
    illum : int or None
    ignored : list of str
        Statements the model has no place for (``Ke``, ``d``, ``bump``, ...).
    where : str
        ``file:line`` of the ``newmtl`` statement, for messages.
    maps : dict of str to MapStatement
        ``"map_ka"``, ``"map_kd"``, ``"map_ks"`` as written.
    """

    name: str
    colors: dict[str, np.ndarray] = field(default_factory=dict)
    ns: float | None = None
    illum: int | None = None
    ignored: list[str] = field(default_factory=list)
    where: str = ""
    maps: dict[str, MapStatement] = field(default_factory=dict)

    def material(self, textures=None) -> Material:
        """The :class:`Material` this entry maps onto (see the module docstring).

        ``textures``, a :class:`raycaster.textures.TextureCache`, decodes the
        entry's ``map_Ka``/``map_Kd``/``map_Ks`` (each file once); without it
        the maps are left out.
        """
        kd = self.colors.get("kd", np.array(DEFAULT_KD))
        ka = self.colors.get("ka", kd)
        ks = self.colors.get("ks", np.zeros(3))
        ns = DEFAULT_NS if self.ns is None else max(self.ns, MIN_NS)
        illum = DEFAULT_ILLUM if self.illum is None else self.illum
        maps = {key: self._texture(key, textures) for key in _MAP_KEYS} if textures is not None else {}
        map_kd, map_ks = maps.get("map_kd"), maps.get("map_ks")
        # The ambient light reflects like the diffuse light where Ka is not given
        # (rho_a = Kd), so there map_Kd textures it too; a given Ka takes map_Ka only.
        map_ka = maps.get("map_ka") if "ka" in self.colors or "map_ka" in self.maps else map_kd
        if illum == 0:
            ka, kd, ks = kd, np.zeros(3), np.zeros(3)
            map_ka, map_kd, map_ks = map_kd, None, None
        elif illum == 1:
            ks, map_ks = np.zeros(3), None
        return Material(
            ambient=np.clip(ka, 0.0, 1.0),
            diffuse=np.clip(kd, 0.0, 1.0),
            specular=np.clip(ks, 0.0, 1.0),
            shininess=ns,
            name=self.name,
            ambient_map=map_ka,
            diffuse_map=map_kd,
            specular_map=map_ks,
        )

    def _texture(self, key: str, textures):
        """The :class:`~raycaster.textures.TextureMap` of statement ``key``, or None (absent, or unusable)."""
        from .textures import TextureMap

        statement = self.maps.get(key)
        if statement is None:
            return None
        image = textures.get(statement.path, f"{statement.where}: {statement.key}")
        if image is None:
            return None
        wrap = "clamp" if statement.clamp else "repeat"
        factor = {"map_ka": "Ka", "map_kd": "Kd", "map_ks": "Ks"}[key]
        return TextureMap(image, wrap_s=wrap, wrap_t=wrap, filter="bilinear", flip_v=True, factor=factor)


#: The texture statements that scale a coefficient (``rho_a``, ``rho_d``, ``rho_s``).
_MAP_KEYS = ("map_ka", "map_kd", "map_ks")
#: Options of a texture statement and how many values each takes (-o, -s and -t
#: take one to three numbers).
_MAP_OPTIONS = {
    "-blendu": 1, "-blendv": 1, "-cc": 1, "-clamp": 1, "-mm": 2, "-texres": 1, "-bm": 1, "-boost": 1,
    "-imfchan": 1, "-type": 1, "-o": 3, "-s": 3, "-t": 3,
}  # fmt: skip


@dataclass
class MapStatement:
    """One ``map_Kd``-like statement: its file and the options kept.

    Attributes
    ----------
    key : str
        As written (``map_Kd``).
    path : Path
        The image, relative to the MTL file's directory.
    clamp : bool
        ``-clamp on``: clamp instead of repeat.
    ignored : list of str
        Options the renderer does not honour (``-o``, ``-s``, ``-bm``, ...).
    where : str
        ``file:line``.
    """

    key: str
    path: Path
    clamp: bool = False
    ignored: list[str] = field(default_factory=list)
    where: str = ""


def parse_map(key: str, words: list[str], directory: Path, where: str) -> MapStatement | None:
    """A texture statement's options and file name (the rest of the line, spaces kept); None without a name.

    Examples
    --------
    >>> m = parse_map("map_Kd", ["-clamp", "on", "-s", "2", "2", "my", "tex.png"], Path("d"), "a.mtl:3")
    >>> m.path.as_posix(), m.clamp, m.ignored
    ('d/my tex.png', True, ['-s'])
    """
    clamp, ignored, i = False, [], 0
    while i < len(words) and words[i].lower() in _MAP_OPTIONS:
        option = words[i].lower()
        count = _MAP_OPTIONS[option]
        values = []
        i += 1
        while len(values) < count and i < len(words) - 1:
            if count == 3 and values and not _is_number(words[i]):
                break  # -o, -s, -t take one to three numbers
            values.append(words[i])
            i += 1
        if option == "-clamp":
            clamp = bool(values) and values[0].lower() == "on"
        elif option not in ("-blendu", "-blendv", "-texres"):
            ignored.append(words[i - len(values) - 1])
    name = " ".join(words[i:])
    if not name:
        return None
    return MapStatement(key=key, path=directory / name, clamp=clamp, ignored=ignored, where=where)


def _is_number(word: str) -> bool:
    try:
        float(word)
    except ValueError:
        return False
    return True


def normalize_name(name: str) -> str:
    """A material name as ``newmtl``/``usemtl`` mean it: comment dropped, spaces collapsed."""
    return " ".join(name.split("#", 1)[0].split())


def _numbers(words: list[str], where: str, key: str) -> list[float]:
    values = []
    for w in words:
        try:
            x = float(w)
        except ValueError:
            raise SceneError(f"{where}: {key}: expected numbers, got {echo(repr(' '.join(words)))}") from None
        if not math.isfinite(x):
            raise SceneError(f"{where}: {key}: expected finite numbers, got {echo(repr(' '.join(words)))}")
        values.append(x)
    return values


def _color(words: list[str], where: str, key: str) -> np.ndarray:
    """``r [g b]``, or ``xyz X [Y Z]``; ``spectral`` curves are not supported."""
    if words and words[0].lower() == "spectral":
        raise SceneError(f"{where}: {key} spectral: spectral curves (.rfl files) are not supported; give r g b")
    xyz = bool(words) and words[0].lower() == "xyz"
    values = _numbers(words[1:] if xyz else words, where, key)
    if len(values) == 1:  # the MTL spec: one value stands for all three
        values *= 3
    if len(values) != 3:
        raise SceneError(f"{where}: {key}: expected 1 or 3 numbers, got {echo(repr(' '.join(words)))}")
    rgb = np.array(values, dtype=np.float64)
    return _XYZ_TO_RGB @ rgb if xyz else rgb


def parse_mtl(text: str, label: str = "mtl", directory: Path | None = None) -> dict[str, MtlEntry]:
    """Parse the text of an MTL file.

    Parameters
    ----------
    text : str
    label : str
        The file, for messages (``label:line: key: what is wrong``).
    directory : Path, optional
        Where texture file names are relative to (the MTL's directory); default
        the current directory.

    Returns
    -------
    dict of str to MtlEntry
        Keyed by :func:`normalize_name` of each ``newmtl``; a later entry of the
        same name replaces an earlier one, as in other OBJ readers.

    Raises
    ------
    SceneError
        For a malformed ``Ka``/``Kd``/``Ks``/``Ns``/``illum`` line, naming the line.

    Examples
    --------
    >>> m = parse_mtl("newmtl red\\nKd 0.63 0.065 0.05 # Red\\nNs 10\\n")["red"].material()
    >>> m.diffuse.tolist(), m.ambient.tolist(), m.specular.tolist(), m.shininess
    ([0.63, 0.065, 0.05], [0.63, 0.065, 0.05], [0.0, 0.0, 0.0], 10.0)
    """
    entries: dict[str, MtlEntry] = {}
    current: MtlEntry | None = None
    for number, raw in enumerate(text.splitlines(), start=1):
        where = f"{label}:{number}"
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        key, *words = line.split()
        low = key.lower()
        if low == "newmtl":
            name = normalize_name(raw.strip()[len(key) :])
            current = MtlEntry(name=name, where=where)
            entries[name] = current
            continue
        if current is None:
            continue  # statements before the first newmtl belong to no material
        if low in _COLOR_KEYS:
            current.colors[low] = _color(words, where, key)
        elif low == "ns":
            values = _numbers(words, where, key)
            if len(values) != 1:
                raise SceneError(f"{where}: {key}: expected one number, got {echo(repr(' '.join(words)))}")
            current.ns = values[0]
        elif low == "illum":
            if len(words) != 1 or not re.fullmatch(r"\d+", words[0]) or int(words[0]) > 10:
                raise SceneError(f"{where}: {key}: expected a whole number 0..10, got {echo(repr(' '.join(words)))}")
            current.illum = int(words[0])
        elif low in _MAP_KEYS:
            statement = parse_map(key, raw.split("#", 1)[0].split()[1:], directory or Path("."), where)
            if statement is not None:
                current.maps[low] = statement
        elif key not in current.ignored:
            current.ignored.append(key)
    return entries


def obj_statements(obj_text: str) -> list[tuple[int, list[str]]]:
    r"""The statements of an OBJ text as ``(line number, words)``.

    Comments are dropped, and a line ending in a backslash continues on the next
    one, as if the two were one line with a space between them (so ``f 1 2\``
    then ``3`` is the face ``1 2 3``). Lines end at LF, CR LF or a lone CR, the
    ends :meth:`str.splitlines` knows. The line number is that of the
    statement's first line. :func:`normalize_obj` and the structure check
    (:mod:`raycaster.meshcheck`) both read the file through this, so they see
    the same statements.

    Examples
    --------
    >>> obj_statements("v 0 0 0 # origin\rf 1 2\\\r\n3\n\nusemtl a")
    [(1, ['v', '0', '0', '0']), (2, ['f', '1', '2', '3']), (5, ['usemtl', 'a'])]
    """
    statements: list[tuple[int, list[str]]] = []
    words: list[str] = []
    first = 0
    for number, raw in enumerate(obj_text.splitlines(), start=1):
        line = raw.split("#", 1)[0].rstrip()
        more = line.endswith("\\")
        if not words:
            first = number
        words += (line[:-1] if more else line).split()
        if more:
            continue
        if words:
            statements.append((first, words))
        words = []
    if words:
        statements.append((first, words))
    return statements


def normalize_obj(obj_text: str) -> str:
    r"""The OBJ text in the plain form trimesh parses correctly.

    trimesh (5.2) reads ``v``, ``f`` and ``usemtl`` only when a single space
    follows the keyword at the very start of a line: ``v<TAB>1 0 0`` and indented
    statements are skipped, after which face indices point at the wrong vertices.
    It also resolves *relative* (negative) face indices against the end of the
    whole file instead of the vertices read so far. So every statement
    (:func:`obj_statements`: comments dropped, backslash continuations joined)
    is written on one line with single spaces, and each index ``-k`` of an ``f``
    or ``l`` statement made absolute (``count + 1 - k`` for its kind, ``v``,
    ``vt`` or ``vn``).

    Examples
    --------
    >>> normalize_obj("v 0 0 0\nv\t1 0 0\n  v 0 1 0\nf -3 -2 -1 # tri\nv 0 0 1\nvn 0 0 1\nf 1//-1 -3//-1 -1//1")
    'v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nv 0 0 1\nvn 0 0 1\nf 1//1 2//1 4//1'
    """
    counts = [0, 0, 0]  # v, vt, vn read so far
    kinds = {"v": 0, "vt": 1, "vn": 2}
    out = []
    for _, words in obj_statements(obj_text):
        head = words[0]
        if head in kinds:
            counts[kinds[head]] += 1
        elif head in ("f", "l"):
            for i in range(1, len(words)):
                if "-" not in words[i]:
                    continue
                parts = words[i].split("/")
                for k, part in enumerate(parts):
                    if part.startswith("-") and part[1:].isdigit():
                        parts[k] = str(counts[k] + 1 - int(part[1:]))
                words[i] = "/".join(parts)
        out.append(" ".join(words))
    return "\n".join(out)


def mtllib_names(obj_text: str) -> list[str]:
    """The MTL files an OBJ names, in order (``mtllib a.mtl b.mtl`` names two).

    A name with spaces is kept whole when the whole remainder of the line is one
    existing file; :func:`read_obj_materials` checks that.
    """
    names = []
    for raw in obj_text.splitlines():
        line = raw.split("#", 1)[0].strip()
        if line.startswith("mtllib") and line[6:7].isspace():
            names.append(line[6:].strip())
    return names


def usemtl_names(obj_text: str) -> list[str]:
    """Every distinct ``usemtl`` name as trimesh reads it (the raw remainder of the line)."""
    seen: dict[str, None] = {}
    for raw in obj_text.splitlines():
        if raw.startswith("usemtl") and raw[6:7].isspace():
            seen.setdefault(raw[6:].strip(), None)
    return list(seen)


@dataclass
class ObjMaterials:
    """The materials an OBJ file can use, read from its MTL files.

    Attributes
    ----------
    entries : dict of str to MtlEntry
        Every ``newmtl`` of every ``mtllib`` file, by normalised name.
    usemtl : list of str
        The ``usemtl`` names in the OBJ, raw.
    missing_files : list of Path
        ``mtllib`` files that do not exist.
    """

    entries: dict[str, MtlEntry]
    usemtl: list[str]
    missing_files: list[Path]

    def lookup(self, usemtl_name: str | None) -> MtlEntry | None:
        """The entry a ``usemtl`` name refers to, or None (no name, or not in any MTL)."""
        if usemtl_name is None:
            return None
        return self.entries.get(normalize_name(usemtl_name))

    def for_trimesh(self, obj_text: str) -> tuple[str, bytes, dict[str, MtlEntry | None]]:
        """The OBJ text and MTL handed to trimesh, and what each of its material names stands for.

        trimesh is asked only which faces use which material. Each ``usemtl``
        line is rewritten to a short token, one per MTL entry it resolves to
        (``rc0``, ``rc1``, ...), and ``rcnone`` for every name that resolves to
        none. Why: trimesh makes one mesh per distinct name and gives each a
        unique name by trying ``name_1``, ``name_2``, ... in turn when there is
        no MTL to name them, which is quadratic (20,000 names took 58 s); and
        names that mean the same material need not be separate meshes. The
        file's ``mtllib`` lines are replaced by one naming the MTL returned
        here, which lists every token (and nothing else), so that trimesh keeps
        each group's token (it drops the name of a material it cannot find)
        and neither rounds colours nor opens texture images.

        Returns
        -------
        text : str
        mtl : bytes
        tokens : dict of str to MtlEntry or None
        """
        tokens: dict[str, MtlEntry | None] = {}
        by_entry: dict[str | None, str] = {}
        lines = []
        for line in obj_text.split("\n"):
            if line.startswith("mtllib ") or line == "mtllib":
                continue
            if line.startswith("usemtl ") or line == "usemtl":
                entry = self.lookup(line[7:])
                key = None if entry is None else entry.name
                if key not in by_entry:
                    by_entry[key] = "rcnone" if entry is None else f"rc{len(by_entry)}"
                    tokens[by_entry[key]] = entry
                line = f"usemtl {by_entry[key]}"
            lines.append(line)
        if tokens:
            lines.insert(0, "mtllib raycaster-names.mtl")
        mtl = "".join(f"newmtl {token}\n" for token in tokens).encode()
        return "\n".join(lines), mtl, tokens


def _is_file(path: Path) -> bool:
    """``path.is_file()``, False for a name the system refuses (longer than 255 bytes, say) instead of raising."""
    try:
        return path.is_file()
    except (OSError, ValueError):  # ENAMETOOLONG; ValueError for a NUL in the name
        return False


def read_obj_materials(obj_path: Path, obj_text: str, where: str) -> ObjMaterials:
    """Parse every MTL file an OBJ names, relative to the OBJ's directory.

    Each file is parsed once, however often ``mtllib`` names it (1,000 repeats
    of an 850 KB MTL took 160 s when each was parsed): as entries of a later
    file replace those of an earlier one, only a file's last mention counts,
    and the result is the same. Messages start with ``where`` (the key path).
    """
    entries: dict[str, MtlEntry] = {}
    missing: dict[Path, None] = {}  # a dict, not a list: 70,000 distinct missing names must not cost 70,000^2
    files: dict[Path, Path] = {}  # resolved -> as named, in the order of last mention
    for spec in mtllib_names(obj_text):
        whole = obj_path.parent / spec
        for file in [whole] if _is_file(whole) else [obj_path.parent / part for part in spec.split()]:
            if not _is_file(file):
                missing[file] = None
                continue
            try:
                key = file.resolve()
            except (OSError, RuntimeError):
                key = file
            files.pop(key, None)
            files[key] = file
    for file in files.values():
        try:
            text = file.read_bytes().decode("utf-8", errors="replace")
        except OSError as exc:
            raise SceneError(f"{where}: cannot read material file {file}: {exc.strerror or exc}") from None
        try:
            entries.update(parse_mtl(text, str(file), file.parent))
        except SceneError as exc:
            raise SceneError(f"{where}: {exc}") from None
    return ObjMaterials(entries=entries, usemtl=usemtl_names(obj_text), missing_files=list(missing))


#: Above this many material groups, :func:`obj_batches` hands trimesh the OBJ in
#: batches of this many groups, each with only the vertices its faces use.
GROUPS_PER_BATCH = 64


def obj_batches(obj_text: str, per_batch: int = GROUPS_PER_BATCH) -> list[tuple[str, list[str]]]:
    r"""The text :meth:`ObjMaterials.for_trimesh` made, split for trimesh into batches of material groups.

    trimesh's OBJ reader allocates and scans masks over all the file's vertices
    for every material group, so its cost is groups x vertices: 20,000 groups of
    one face took 4.4 s in it, 10,000 took 1.3 s. A batch holds ``per_batch``
    groups (in order of first use) with only the ``v``, ``vt`` and ``vn`` lines
    their faces use, renumbered in file order, so each group comes out as it
    would from the whole file, and the cost is linear. A text of at most
    ``per_batch`` groups, or one whose faces name a ``vt`` or ``vn`` that does
    not exist (trimesh's own handling then applies), is returned whole.

    Returns
    -------
    list of (str, list of str)
        Each batch's text, and the ``usemtl`` names it uses (for the MTL that
        names them: one that lists every name would be parsed once per batch).

    Examples
    --------
    >>> text = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nusemtl a\nf 1 2 3\nusemtl b\nf 2 4 3"
    >>> obj_batches(text, per_batch=1)
    [('v 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl a\nf 1 2 3', ['a']), ('v 1 0 0\nv 0 1 0\nv 1 1 0\nusemtl b\nf 1 3 2', ['b'])]
    """
    header: list[str] = []
    pools: dict[str, list[str]] = {"v": [], "vt": [], "vn": []}
    groups: dict[str | None, list[list[str]]] = {}
    current = None
    for line in obj_text.split("\n"):
        head, _, rest = line.partition(" ")
        if head in pools:
            pools[head].append(line)
        elif head == "usemtl":
            current = rest
        elif head == "f":
            groups.setdefault(current, []).append(rest.split())
        elif head == "mtllib":
            header.append(line)
    if len(groups) <= per_batch:
        return [(obj_text, [key for key in groups if key is not None])]
    try:
        return _batches(header, pools, groups, per_batch)
    except ValueError:  # an index that is not a number: leave it to trimesh, as before
        return [(obj_text, [key for key in groups if key is not None])]


def _batches(header: list[str], pools: dict, groups: dict, per_batch: int) -> list[tuple[str, list[str]]]:
    """:func:`obj_batches`' work; ValueError for an index that is not a number or not in its pool."""
    sizes = [len(pools[k]) for k in ("v", "vt", "vn")]
    keys = list(groups)
    batches = []
    for start in range(0, len(keys), per_batch):
        batch = keys[start : start + per_batch]
        used: list[set[int]] = [set(), set(), set()]
        for key in batch:
            for face in groups[key]:
                for ref in face:
                    for k, part in enumerate(ref.split("/")[:3]):
                        if part:
                            used[k].add(int(part))
        if any(i < 1 or i > sizes[k] for k in range(3) for i in used[k]):
            raise ValueError("an index past its pool")
        order = [sorted(u) for u in used]
        new = [{old: i + 1 for i, old in enumerate(o)} for o in order]
        lines = list(header)
        for k, kind in enumerate(("v", "vt", "vn")):
            lines += [pools[kind][i - 1] for i in order[k]]
        for key in batch:
            if key is not None:
                lines.append(f"usemtl {key}")
            for face in groups[key]:
                refs = (
                    "/".join(str(new[k][int(p)]) if p else "" for k, p in enumerate(ref.split("/")[:3])) for ref in face
                )
                lines.append("f " + " ".join(refs))
        batches.append(("\n".join(lines), [key for key in batch if key is not None]))
    return batches
