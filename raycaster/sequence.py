"""Sequences: many frames of one scene file (sweeps, turntables), in this process or on Dask.

A frame is the scene file with values written in (:meth:`raycaster.edits.SceneDocument.scene`):
the same parser on the same tables, so every frame is by construction the
file a single ``raycaster render`` of the file with those values would draw.

- :func:`plan_frames` turns ``--sweep`` options (their Cartesian product, the
  first key slowest) and ``--turntable N`` into one edit mapping per frame.
- :func:`render_sequence` checks every frame up front (a bad value stops the job
  before any frame renders), renders the frames that are not already done
  (``resume``), writes each one atomically and appends its line to
  ``manifest.jsonl``; the client alone writes outputs and the manifest.
- ``scheduler="sync"`` renders here, one frame after another, and needs no
  Dask; ``"local"`` and ``"tcp://HOST:PORT"`` are in
  :mod:`raycaster.sequence_dask`, imported only for them.

What goes to a worker is a :class:`ScenePayload`: the scene's tables and every
file they reference, as bytes with a SHA-256. A worker writes the files once
into a private folder keyed by that hash, builds the scene document once per
thread and applies each frame's edits (:func:`render_frame`); Embree scenes
never leave the process that built them. The choices are in ``docs/sequences.md``.
"""

from __future__ import annotations

import atexit
import contextlib
import hashlib
import itertools
import json
import math
import os
import platform
import shutil
import string
import tempfile
import threading
import time
import warnings
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .edits import SceneDocument, format_key, parse_key, plain
from .errors import RaycasterWarning, SceneError
from .film import OutputError, _directory

__all__ = [
    "MANIFEST",
    "FramePlan",
    "ScenePayload",
    "SequenceError",
    "plan_frames",
    "render_frame",
    "render_sequence",
    "turntable_edits",
]

#: The manifest's name, in the folder of the outputs.
MANIFEST = "manifest.jsonl"


class SequenceError(SceneError):
    """A sequence that cannot run as asked: a bad ``-o``, an unreachable scheduler, a refused worker.

    A :class:`SceneError`, so the command line gives it one line and exit status 2.
    """


@dataclass
class FramePlan:
    """One frame of a sequence.

    Attributes
    ----------
    index : int
        The frame number ``i``, from 0.
    edits : dict of str to value
        Key path to the value written in for this frame.
    names : dict of str to value
        The fields ``-o`` may use: ``i``, each key's last name, ``angle`` (turntable).
    output : Path or None
        The file, once :func:`render_sequence` has formatted ``-o``.
    """

    index: int
    edits: dict[str, Any]
    names: dict[str, Any]
    output: Path | None = None

    @property
    def label(self) -> str:
        """The frame's values in one short line (the contact sheet's caption)."""
        parts = [f"{k}={_short(v)}" for k, v in self.names.items() if k not in ("i", "eye", "up")]
        return f"{self.index}: " + ", ".join(parts) if parts else str(self.index)


def _short(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, list):
        return "[" + ", ".join(_short(v) for v in value) + "]"
    return str(value)


def _last_name(key: str) -> str:
    names = [p for p in parse_key(key) if isinstance(p, str)]
    return names[-1]


def _rotation(axis: np.ndarray, degrees: float) -> np.ndarray:
    """The (3, 3) rotation by ``degrees`` about the unit ``axis`` (right-handed; Rodrigues' formula)."""
    k = axis / np.linalg.norm(axis)
    t = math.radians(degrees)
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) * math.cos(t) + math.sin(t) * kx + (1.0 - math.cos(t)) * np.outer(k, k)


def turntable_edits(camera, count: int, axis: Sequence[float] | None = None) -> list[dict[str, Any]]:
    """The camera edits of a turntable: ``count`` frames orbiting ``look_at`` through 360 degrees.

    Frame ``k`` rotates ``eye`` about the line through ``look_at`` along ``axis``
    (default: the camera's ``up``) by ``360 k / count`` degrees, and ``up`` with it,
    so that each view is the first one rigidly turned. Frame 0 writes the
    camera's own values back (no rounding), so it is the scene's own view.

    Parameters
    ----------
    camera : Camera
        The scene's camera (``eye``, ``look_at``, ``up`` as (3,) float).
    count : int
    axis : (3,) float, optional

    Returns
    -------
    list of dict
        ``{"camera.eye": [x, y, z], "camera.up": [x, y, z]}`` per frame.
    """
    eye = np.asarray(camera.eye, np.float64)
    at = np.asarray(camera.look_at, np.float64)
    up = np.asarray(camera.up, np.float64)
    a = up if axis is None else np.asarray(axis, np.float64)
    if a.shape != (3,) or not np.all(np.isfinite(a)) or not np.linalg.norm(a) > 0:
        raise SequenceError(f"--turntable-axis: expected three finite numbers, not all 0, got {plain(a)}")
    frames = []
    for k in range(count):
        if k == 0:
            frames.append({"camera.eye": plain(eye), "camera.up": plain(up)})
            continue
        r = _rotation(a, 360.0 * k / count)
        frames.append({"camera.eye": plain(r @ (eye - at) + at), "camera.up": plain(r @ up)})
    return frames


def _sweep_list(sweeps) -> list[tuple[str, list]]:
    if sweeps is None:
        return []
    items = sweeps.items() if isinstance(sweeps, Mapping) else sweeps
    out = []
    seen: list[tuple[tuple[str | int, ...], str]] = []
    for key, values in items:
        parts = parse_key(key)  # a key path, or SceneError
        for other_parts, other in seen:
            # The same value swept twice (or a table and a value inside it):
            # the later sweep would overwrite the earlier in every frame.
            n = min(len(parts), len(other_parts))
            if parts[:n] == other_parts[:n]:
                raise SequenceError(f"--sweep {key}: the value of --sweep {other} too; sweep each value once")
        seen.append((parts, str(key)))
        values = list(values)
        if not values:
            raise SequenceError(f"--sweep {key}: no values")
        out.append((str(key), values))
    return out


_TURNTABLE_KEYS = ("camera", "camera.eye", "camera.up", "camera.look_at")


def plan_frames(
    doc: SceneDocument,
    sweeps: Mapping[str, Sequence] | Iterable[tuple[str, Sequence]] | None = None,
    turntable: int | None = None,
    turntable_axis: Sequence[float] | None = None,
) -> list[FramePlan]:
    """The frames of a sequence, in order: the Cartesian product of the sweeps, then the turntable.

    The first sweep varies slowest; with a turntable too, each combination of
    sweep values is a whole turn (the turntable varies fastest). A sweep of the
    camera's ``eye``, ``up`` or ``look_at`` cannot be combined with a turntable,
    which sets the first two from the third.
    """
    items = _sweep_list(sweeps)
    if turntable is not None:
        if isinstance(turntable, bool) or int(turntable) != turntable or turntable < 1:
            raise SequenceError(f"--turntable: expected a whole number of frames >= 1, got {turntable!r}")
        for key, _ in items:
            if format_key(parse_key(key)[:2]) in _TURNTABLE_KEYS or format_key(parse_key(key)) == "camera":
                raise SequenceError(
                    f"--sweep {key}: a turntable sets camera.eye and camera.up from the scene's camera; "
                    "sweep other keys with it, or give the camera path as a sweep of camera.eye"
                )
    names = [_last_name(k) for k, _ in items]
    counts = {n: names.count(n) for n in names}
    dims: list[list[tuple[dict, dict]]] = []
    for (key, values), name in zip(items, names, strict=True):
        dim = []
        for v in values:
            label = {name: plain(v)} if counts[name] == 1 and name not in ("i", "angle") else {}
            dim.append(({key: plain(v)}, label))
        dims.append(dim)
    if turntable is not None:
        camera = doc.scene(keep=False).camera
        turns = turntable_edits(camera, int(turntable), turntable_axis)
        dims.append([(e, {"angle": 360.0 * k / int(turntable)}) for k, e in enumerate(turns)])
    plans = []
    for i, combo in enumerate(itertools.product(*dims) if dims else [()]):
        edits: dict[str, Any] = {}
        labels: dict[str, Any] = {"i": i}
        for e, lab in combo:
            edits.update(e)
            labels.update(lab)
        plans.append(FramePlan(i, edits, labels))
    return plans


def _template_fields(template: str) -> set[str]:
    try:
        parsed = list(string.Formatter().parse(template))
    except ValueError as exc:
        raise SequenceError(f"-o {template}: not a format string ({exc})") from None
    return {f.split(".")[0].split("[")[0] for _, f, _, _ in parsed if f is not None}


def output_paths(template: str, plans: list[FramePlan], pass_name: str = "beauty") -> None:
    """Format ``-o`` for every frame (into ``plan.output``), refusing what cannot work before any frame renders.

    Any fields that give every frame its own name will do (``{i}``, or the one
    swept key's ``{fov}``); a pattern with none, or one that gives two frames
    one name, is refused, the message pointing at ``{i}``.
    """
    from .film import check_output

    fields = _template_fields(template)
    available = sorted(plans[0].names)
    positional = sorted(f for f in fields if f == "" or f.isdigit())
    if positional:
        # "{}" or "{0}" would be format()'s positional arguments, of which a frame has none.
        raise SequenceError(
            f"-o {template}: {{{positional[0]}}} is a positional field; name one of {', '.join(available)}"
        )
    if len(plans) > 1 and not fields:
        raise SequenceError(f"-o {template}: {len(plans)} frames need the frame number in the name, as frame_{{i:04d}}")
    seen: dict[Path, int] = {}
    for plan in plans:
        try:
            path = Path(template.format(**plan.names))
        except KeyError as exc:
            raise SequenceError(
                f"-o {template}: {{{exc.args[0]}}} names nothing (available: {', '.join(available)}; "
                "a key's last name is given only when no other sweep key ends in it)"
            ) from None
        except (ValueError, IndexError, TypeError) as exc:
            raise SequenceError(f"-o {template}: cannot format frame {plan.index}: {exc}") from None
        longest = max((len(os.fsencode(part)) for part in path.parts), default=0)
        if longest > 255:  # NAME_MAX: the OS's message would print the whole name ({i:99999999} made 100 MB)
            raise SequenceError(
                f"-o {template[:80]}: frame {plan.index}'s file name has a part of {longest} bytes, more than 255"
            )
        if path in seen:
            hint = "" if "i" in fields else "; add the frame number, as frame_{i:04d}"
            raise SequenceError(f"-o {template}: frames {seen[path]} and {plan.index} would both be {path}{hint}")
        seen[path] = plan.index
        check_output(path, pass_name, make_dirs=True)
        plan.output = path


def manifest_path(plans: list[FramePlan]) -> Path:
    """``manifest.jsonl`` in the folder holding every output (their common folder)."""
    dirs = {os.path.abspath(_directory(p.output)) for p in plans}
    return Path(os.path.commonpath(sorted(dirs))) / MANIFEST


# --- the scene as bytes ---------------------------------------------------------------------------------------


@dataclass
class ScenePayload:
    """What a worker needs to build the scene: its tables and the files they reference, as bytes.

    Attributes
    ----------
    data : dict
        The scene document's tables.
    scene_path : str or None
        The client's absolute path of the scene file (None for a document built in Python).
    label : str or None
        The scene's path as the client spelt it: the EXR header's ``raycaster:scene``.
    base : str
        The client's folder that relative mesh paths are relative to.
    files : dict of str to bytes
        Client-absolute path to the file's bytes: meshes, an OBJ's MTL files and what they name.
        Empty until :meth:`load` (``sync`` never needs the bytes, only their hashes).
    hashes : dict of str to str
        Client-absolute path to the file's SHA-256.
    digest : str
        SHA-256 over the tables and every file (name and hash): the scene's identity.
    """

    data: dict
    scene_path: str | None
    label: str | None
    base: str
    hashes: dict[str, str]
    digest: str = ""
    files: dict[str, bytes] = field(default_factory=dict, repr=False)

    @classmethod
    def build(cls, doc: SceneDocument, scenes: Iterable) -> ScenePayload:
        """The payload of ``doc``, naming every file that any of ``scenes`` (its frames) was read from, hashed."""
        from .meshes import referenced_files
        from .shapes import Mesh

        base = os.path.abspath(doc.path.parent if doc.path is not None else ".")
        hashes: dict[str, str] = {}
        seen: set[int] = set()
        for scene in scenes:
            for obj in scene.objects:
                if not isinstance(obj.shape, Mesh) or id(obj.shape) in seen:
                    continue
                seen.add(id(obj.shape))
                for f in referenced_files(Path(obj.shape.path)):
                    name = os.path.abspath(f)  # Mesh.path is the scene folder (as given) joined to file
                    if name not in hashes and os.path.isfile(name):
                        digest = sha256_file(Path(name))
                        if digest is not None:
                            hashes[name] = digest
        h = hashlib.sha256()
        h.update(json.dumps(plain(doc.data), sort_keys=True).encode())
        for name in sorted(hashes):
            h.update(name.encode() + b"\0" + hashes[name].encode())
        scene_path = None if doc.path is None else os.path.abspath(doc.path)
        label = None if doc.path is None else str(doc.path)
        return cls(plain(doc.data), scene_path, label, base, hashes, h.hexdigest())

    def load(self) -> ScenePayload:
        """Read every file's bytes (for workers), refusing a file changed since it was hashed."""
        for name, digest in self.hashes.items():
            if name not in self.files:
                data = Path(name).read_bytes()
                if hashlib.sha256(data).hexdigest() != digest:
                    raise SequenceError(f"{name}: changed while the sequence was being set up; run it again")
                self.files[name] = data
        return self


def _mirror(root: Path, name: str) -> Path:
    """Where a client-absolute path ``name`` lives under a worker's ``root`` (the same relative layout)."""
    p = Path(name)
    return root.joinpath(*p.parts[1:]) if p.is_absolute() else root / p


def _localise_file(value: Any, root: Path) -> Any:
    """A mesh ``file`` value as the worker reads it: an absolute path moves under ``root``."""
    if isinstance(value, str) and os.path.isabs(value):
        return str(_mirror(root, os.path.abspath(value)))
    return value


def _localise(data: Any, root: Path) -> Any:
    """The tables with every object's absolute mesh ``file`` moved under ``root`` (relative ones need nothing)."""
    out = json.loads(json.dumps(data))
    for obj in out.get("objects", []) if isinstance(out.get("objects"), list) else []:
        if isinstance(obj, dict) and "file" in obj:
            obj["file"] = _localise_file(obj["file"], root)
    return out


# --- a worker's side ------------------------------------------------------------------------------------------

#: Payloads this process has been given (a Dask worker plugin puts them here), by digest.
_PAYLOADS: dict[str, ScenePayload] = {}
_FILES_LOCK = threading.Lock()
#: digest -> the private folder holding that payload's files (written once per process).
_ROOTS: dict[str, Path] = {}
#: (digest, thread id) -> SceneDocument: one per worker thread (a document is for one sequence of edits at a
#: time), dropped with its payload (:func:`uninstall_payload`) so a long-lived worker does not keep old scenes.
_DOCS: dict[tuple[str, int], SceneDocument] = {}
_CONFIGURED: dict[str, Any] = {}


def install_payload(payload: ScenePayload) -> None:
    """Make ``payload`` known to this process (what the worker plugin does on each worker)."""
    _PAYLOADS.setdefault(payload.digest, payload)


def uninstall_payload(digest: str) -> None:
    """Forget a payload: its documents (meshes, BVHs) and its folder of files."""
    with _FILES_LOCK:
        _PAYLOADS.pop(digest, None)
        for key in [k for k in _DOCS if k[0] == digest]:
            del _DOCS[key]
        root = _ROOTS.pop(digest, None)
    if root is not None:
        shutil.rmtree(root, ignore_errors=True)


def _root(payload: ScenePayload) -> Path:
    with _FILES_LOCK:
        root = _ROOTS.get(payload.digest)
        if root is None:
            root = Path(tempfile.mkdtemp(prefix=f"raycaster-scene-{payload.digest[:12]}-"))
            # Removed with the payload (the plugin's teardown), else when the process exits.
            atexit.register(shutil.rmtree, root, True)
            for name, data in payload.files.items():
                target = _mirror(root, name)
                target.parent.mkdir(parents=True, exist_ok=True)
                target.write_bytes(data)
            _ROOTS[payload.digest] = root
        return root


def _document(payload: ScenePayload) -> tuple[SceneDocument, Path]:
    root = _root(payload)
    key = (payload.digest, threading.get_ident())
    doc = _DOCS.get(key)
    if doc is None:
        name = Path(payload.scene_path).name if payload.scene_path else "scene.toml"
        path = _mirror(root, os.path.join(payload.base, name))
        doc = _DOCS[key] = SceneDocument(_localise(payload.data, root), path)
    return doc, root


def configure_threads(threads: int) -> None:
    """Hold this process's libraries to ``threads``: OpenImageIO's pool, Embree's builds, the smooth normals' stages.

    numba's own pool is not used by the renderer (its loops run on raycaster's
    threads), and its size is fixed when numba is imported; a Dask worker started
    by :mod:`raycaster.sequence_dask` has ``NUMBA_NUM_THREADS`` and
    ``OPENIMAGEIO_THREADS`` set in its environment before anything is imported.
    """
    if _CONFIGURED.get("threads") == threads:
        return
    import OpenImageIO as oiio

    from . import triangles
    from .accel import embree

    oiio.attribute("threads", int(threads))
    embree.set_build_threads(int(threads))
    triangles.set_threads(int(threads))
    _CONFIGURED["threads"] = threads


def fingerprint() -> dict[str, str]:
    """The versions that decide a frame's pixels: raycaster and the libraries it renders with."""
    import embreex
    import OpenImageIO as oiio

    from . import __version__

    try:
        import numba

        nb = numba.__version__
    except ImportError:
        nb = "absent"
    return {
        "raycaster": __version__,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "embreex": getattr(embreex, "__version__", "?"),
        "numba": nb,
        "OpenImageIO": oiio.__version__,
    }


#: A small scene every worker renders before its first frame: its pixels must equal the client's.
_CANARY = {
    "image": {"width": 24, "height": 16, "background": [0.1, 0.2, 0.3]},
    "camera": {"eye": [0.3, 0.8, 4.0], "look_at": [0, 0, 0], "fov": 35},
    "materials": {
        "m": {"ambient": [0.1, 0.1, 0.1], "diffuse": [0.7, 0.4, 0.2], "specular": [1, 1, 1], "shininess": 20}
    },
    "lights": [{"type": "point", "position": [3, 4, 5], "ambient": [0.2] * 3, "diffuse": [1] * 3, "specular": [1] * 3}],
    "objects": [
        {"shape": "sphere", "radius": 1, "material": "m"},
        {"shape": "box", "size": [1, 1, 1], "material": "m", "transform": {"translate": [1.2, -0.4, 0.5]}},
    ],
}


def canary_digest(threads: int = 1) -> str:
    """SHA-256 of every pass of the canary scene's render in this process (cached per thread count)."""
    key = f"canary-{threads}"
    if key not in _CONFIGURED:
        from .film import PASS_CHANNELS
        from .parser import parse_scene
        from .schedule import render

        frame = render(parse_scene(_CANARY), threads=threads)
        h = hashlib.sha256()
        for name, _ in PASS_CHANNELS:
            h.update(np.ascontiguousarray(getattr(frame, name)).tobytes())
        _CONFIGURED[key] = h.hexdigest()
    return _CONFIGURED[key]


def _worker_name() -> str:
    try:
        from distributed import get_worker

        return get_worker().address
    except (ImportError, ValueError):
        return f"{platform.node()}:{os.getpid()}"


def render_frame(digest: str, edits: Mapping[str, Any], suffix: str, settings: Mapping[str, Any]) -> dict:
    """Render one frame of an installed payload to bytes, encoded as the single-render command encodes them.

    Runs on a worker. The frame goes through :func:`raycaster.render_to_file`
    into this process's private folder and its bytes are returned; the client
    writes them. A :class:`SceneError` (a value the scene refuses) is returned
    as ``{"error": message}``, so that Dask does not retry what cannot succeed;
    anything else is raised, and retried (``docs/sequences.md``).

    Returns
    -------
    dict
        ``data`` (bytes), ``seconds``, ``worker``, ``fingerprint``, ``canary``, ``builds`` (the
        worker's cumulative build counts: a BVH is built on a worker's first frame only, unless an edit
        changes the geometry).
    """
    from .schedule import render_to_file

    start = time.perf_counter()
    payload = _PAYLOADS.get(digest)
    if payload is None:
        raise RuntimeError(f"raycaster: scene {digest[:12]} was not installed on this worker")
    threads = settings.get("threads")
    if threads is not None:
        configure_threads(threads)
    canary = canary_digest()
    doc, root = _document(payload)
    local = {k: (_localise_file(v, root) if _last_name(k) == "file" else v) for k, v in edits.items()}
    try:
        scene = doc.scene(local)
    except SceneError as exc:
        return {"error": str(exc)}
    # The EXR header names the scene as the client's command would, not this worker's copy.
    scene.path = Path(payload.label) if payload.label is not None else None
    fd, name = tempfile.mkstemp(prefix="frame-", suffix=suffix, dir=root)
    os.close(fd)
    tmp = Path(name)
    try:
        render_to_file(
            scene, tmp, settings.get("width"), settings.get("height"), settings.get("samples"), threads,
            options=settings.get("options"), pass_name=settings.get("pass_name", "beauty"),
            exposure=settings.get("exposure", 0.0),
        )  # fmt: skip
        data = tmp.read_bytes()
    except SceneError as exc:
        return {"error": str(exc)}
    finally:
        tmp.unlink(missing_ok=True)
    return {
        "data": data,
        "seconds": time.perf_counter() - start,
        "worker": _worker_name(),
        "fingerprint": fingerprint(),
        "canary": canary,
        "builds": _builds(scene),
    }


def _builds(scene) -> dict[str, int]:
    """What this process's document has built so far (cumulative): tessellations, BVHs, placements."""
    from .geometry import scene_cache

    return dict(scene_cache(scene).counts)


# --- the client's side ----------------------------------------------------------------------------------------


def job_id(payload: ScenePayload, sweeps, turntable, axis, template: str, settings: Mapping[str, Any]) -> str:
    """The job's identity: the scene's hash, raycaster's version, the sweep and what decides the pixels."""
    from . import __version__

    what = {
        "scene": payload.digest,
        "version": __version__,
        "sweeps": [[k, plain(v)] for k, v in sweeps],
        "turntable": [turntable, plain(axis) if axis is not None else None],
        "out": template,
        "settings": {k: settings.get(k) for k in ("width", "height", "samples", "pass_name", "exposure")},
    }
    return hashlib.sha256(json.dumps(what, sort_keys=True).encode()).hexdigest()[:16]


def sha256_file(path: Path) -> str | None:
    """The file's SHA-256, or None if it cannot be read."""
    h = hashlib.sha256()
    try:
        with open(path, "rb") as f:
            for chunk in iter(lambda: f.read(1 << 20), b""):
                h.update(chunk)
    except OSError:
        return None
    return h.hexdigest()


def read_manifest(path: Path, job: str) -> dict[int, dict]:
    """The last record of each frame of ``job`` in the manifest at ``path`` (none if it is absent)."""
    records: dict[int, dict] = {}
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError):
        return records
    for line in lines:
        try:
            rec = json.loads(line)
        except ValueError:
            continue  # a line cut short by a crash: that frame is rendered again
        if isinstance(rec, dict) and rec.get("job") == job and isinstance(rec.get("frame"), int):
            records[rec["frame"]] = rec
    return records


class _Manifest:
    """``manifest.jsonl``, appended one line per finished frame by the client, each flushed to disk."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.file = None

    def append(self, record: dict) -> None:
        if self.file is None:
            self.file = open(self.path, "a", encoding="utf-8")  # closed by close()
        self.file.write(json.dumps(record) + "\n")
        self.file.flush()
        os.fsync(self.file.fileno())

    def close(self) -> None:
        if self.file is not None:
            self.file.close()
            self.file = None


def write_frame(path: Path, data: bytes) -> str:
    """Write ``data`` to ``path`` atomically (temporary file in its folder, then rename); its SHA-256."""
    from .film import AtomicOutput

    with AtomicOutput(path) as tmp:
        tmp.write_bytes(data)
    return hashlib.sha256(data).hexdigest()


class SequenceResult(list):
    """The manifest records of every frame, in frame order (a list), with the job's summary.

    Attributes
    ----------
    job : str
    rendered : int
        Frames rendered by this call (the others were done already: ``resume``).
    seconds : float
    workers : int
    manifest : Path
    """

    def __init__(
        self, records=(), *, job: str = "", rendered: int = 0, seconds: float = 0.0, workers: int = 1,
        manifest: Path | None = None,
    ) -> None:  # fmt: skip
        super().__init__(records)
        self.job, self.rendered, self.seconds, self.workers, self.manifest = job, rendered, seconds, workers, manifest

    def summary(self) -> str:
        """``64 frames (64 rendered) in 12.3 s, 5.2 frames/s, 2 workers``."""
        fps = self.rendered / self.seconds if self.seconds > 0 else float("inf")
        done = len(self) - self.rendered
        extra = f", {done} already done" if done else ""
        return (
            f"{len(self)} frames ({self.rendered} rendered{extra}) in {self.seconds:.2f} s, "
            f"{fps:.3g} frames/s, {self.workers} worker{'s' if self.workers != 1 else ''}"
        )


def _document_of(scene) -> SceneDocument:
    if isinstance(scene, SceneDocument):
        return scene
    path = Path(scene)
    if path.suffix.lower() in (".gltf", ".glb"):
        raise SequenceError(
            f"{path}: sweeps and turntables edit a TOML scene file by key path; a glTF file has none "
            "(write a TOML scene that places its meshes)"
        )
    return SceneDocument.from_file(path)


def render_sequence(
    scene: str | os.PathLike | SceneDocument,
    sweeps: Mapping[str, Sequence] | Iterable[tuple[str, Sequence]] | None = None,
    out: str = "frame_{i:04d}.exr",
    client: Any = None,
    *,
    turntable: int | None = None,
    turntable_axis: Sequence[float] | None = None,
    scheduler: str | None = None,
    workers: int | None = None,
    threads: int | None = None,
    resume: bool = False,
    width: int | None = None,
    height: int | None = None,
    samples: int | None = None,
    pass_name: str = "beauty",
    exposure: float = 0.0,
    options=None,
    contact_sheet: str | os.PathLike | None = None,
    timeout: float = 10.0,
    progress: Callable[[int, int], None] | None = None,
    cancel: threading.Event | None = None,
    on_frame: Callable[[dict], None] | None = None,
) -> SequenceResult:
    """Render the frames of a sweep or turntable of one scene file, each as its own image file.

    Parameters
    ----------
    scene : path or SceneDocument
        A TOML scene file (or a document built in Python, e.g. from a mesh file).
    sweeps : mapping or iterable of (key, values)
        Key path to the values it takes; several form their Cartesian product,
        the first key slowest.
    out : str
        A format string: ``{i}`` the frame number, each key's last name
        (``{shininess}``), ``{angle}`` on a turntable. Its ending picks EXR or PNG.
    client : distributed.Client, optional
        Render on this Dask client's workers (``scheduler`` is then ignored).
    turntable : int, optional
        Frames of a camera orbit about ``turntable_axis`` (default: the camera's up).
    scheduler : {"sync", "local"} or "tcp://HOST:PORT", optional
        Default: ``local`` for more than one frame when Dask's ``distributed`` is
        installed, else ``sync``.
    workers : int, optional
        ``local``: the number of worker processes (default: one per core, at most one per frame).
    threads : int, optional
        Threads one frame renders with (default: ``sync`` every core; ``local``
        the cores divided among the workers; a ``tcp://`` cluster's workers, each its own cores).
    resume : bool
        Render only the frames that the manifest does not list for this job,
        or whose file no longer matches its SHA-256 there.
    width, height, samples, pass_name, exposure, options
        As for :func:`raycaster.render_to_file`, for every frame.
    contact_sheet : path, optional
        Also tile the frames, each labelled with its values, on this PNG.
    timeout : float
        Seconds to reach a ``tcp://`` scheduler and for its workers to appear.
    progress : callable, optional
        ``progress(frames_done, frames_total)`` on the calling thread as frames finish.
    cancel : threading.Event, optional
        Set it to stop: outstanding frames are cancelled and KeyboardInterrupt raised.
    on_frame : callable, optional
        Called with each new manifest record, once its file is in place.

    Returns
    -------
    SequenceResult
        The manifest records of all frames in frame order (a list), with ``job``,
        ``rendered``, ``seconds``, ``workers`` and :meth:`~SequenceResult.summary`.

    Raises
    ------
    SceneError
        A bad key, value, ``-o`` or scheduler, before any frame renders; or a
        frame the scene refuses, which stops the job.
    """
    from . import __version__
    from .film import refuse_inputs
    from .resources import check_render_memory
    from .schedule import options_for, render_settings

    start = time.perf_counter()
    cancel = cancel or threading.Event()
    doc = _document_of(scene)
    items = _sweep_list(sweeps)
    plans = plan_frames(doc, items, turntable, turntable_axis)
    output_paths(str(out), plans, pass_name)
    options = options_for(options, None)
    # Every frame checked as the file would be, before any renders: a bad value is one line, exit 2.
    scenes = []
    for plan in plans:
        s = doc.scene(plan.edits, keep=False)
        w, h, n, t = render_settings(s, None, width, height, samples, threads, options)
        check_render_memory(w, h, n, threads=t, band_pixels=options.band_pixels, streaming=True)
        scenes.append(s)
    payload = ScenePayload.build(doc, scenes)
    inputs = [*payload.hashes, *([payload.scene_path] if payload.scene_path else [])]
    for plan in plans:
        refuse_inputs(plan.output, inputs, "an input of this sequence")
    if contact_sheet is not None:
        try:
            import PIL  # noqa: F401
        except ImportError:
            raise OutputError(
                "--contact-sheet: needs Pillow, which is not installed (pip install 'raycaster[sheet]')"
            ) from None
        if Path(contact_sheet).suffix.lower() != ".png":
            raise OutputError(f"--contact-sheet {contact_sheet}: the contact sheet is a .png")
        if not _directory(Path(contact_sheet)).is_dir():
            raise OutputError(f"--contact-sheet {contact_sheet}: the folder does not exist")
        # The sheet is written last: over a frame it would replace that frame
        # (its manifest sha256 then wrong), over a texture or mesh the scene's data.
        refuse_inputs(contact_sheet, inputs, "an input of this sequence")
        sheet = os.path.realpath(contact_sheet)
        for plan in plans:
            if os.path.realpath(plan.output) == sheet:
                raise OutputError(
                    f"--contact-sheet {contact_sheet}: is frame {plan.index}'s output too; choose another name"
                )
    # Every check passed: make the frames' folders (-o 'out/frame_{i}.exr' names
    # its folder, as a renderer's output path does), and none before.
    made: list[Path] = []  # removed again, if still empty, when the job fails (an unreachable scheduler)
    for folder in sorted({_directory(p.output) for p in plans}):
        missing = [d for d in (folder, *folder.parents) if not d.exists()]
        made.extend(reversed([d for d in missing if d not in made]))
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputError(f"-o {out}: cannot make the folder {folder}: {exc.strerror or exc}") from None
    settings = {
        "width": width, "height": height, "samples": samples, "threads": threads,
        "pass_name": pass_name, "exposure": exposure, "options": options,
    }  # fmt: skip
    job = job_id(payload, items, turntable, turntable_axis, str(out), settings)
    manifest = manifest_path(plans)
    done: dict[int, dict] = {}
    if resume:
        for i, rec in read_manifest(manifest, job).items():
            if i < len(plans) and sha256_file(plans[i].output) == rec.get("sha256"):
                done[i] = rec
    todo = [p for p in plans if p.index not in done]

    if client is None and scheduler is None:
        scheduler = "local" if len(todo) > 1 else "sync"
        if scheduler == "local" and not _have_distributed():
            warnings.warn(
                "Dask's distributed is not installed (pip install 'raycaster[distributed]'): "
                "rendering the frames in this process, one after another (--scheduler sync)",
                RaycasterWarning,
                stacklevel=2,
            )
            scheduler = "sync"
    if client is None and scheduler != "sync":
        if scheduler != "local" and not (isinstance(scheduler, str) and scheduler.startswith("tcp://")):
            raise SequenceError(f"--scheduler: expected sync, local or tcp://HOST:PORT, got {scheduler!r}")
        if not _have_distributed():
            raise SequenceError(
                f"--scheduler {scheduler}: needs Dask's distributed, which is not installed "
                "(pip install 'raycaster[distributed]'), or use --scheduler sync"
            )
    records = dict(done)
    log = _Manifest(manifest)
    base = manifest.parent

    def finished(plan: FramePlan, data_sha: str, seconds: float, worker: str, builds: dict | None = None) -> None:
        rec = {
            "job": job,
            "frame": plan.index,
            "values": plan.edits,
            "file": os.path.relpath(os.path.abspath(plan.output), base),
            "sha256": data_sha,
            "seconds": round(seconds, 6),
            "worker": worker,
            "raycaster": __version__,
        }
        if builds is not None:
            rec["builds"] = builds
        if "angle" in plan.names:
            rec["angle"] = plan.names["angle"]
        log.append(rec)
        records[plan.index] = rec
        if on_frame is not None:
            on_frame(rec)
        if progress is not None:
            progress(len(records), len(plans))

    if progress is not None:
        progress(len(records), len(plans))
    n_workers = 1
    try:
        if not todo:
            pass  # all done already (resume): no cluster to start
        elif client is None and scheduler == "sync":
            _run_sync(doc, todo, settings, finished, cancel)
        else:
            from .sequence_dask import run_on_dask

            n_workers = run_on_dask(
                payload.load(), todo, settings, finished, cancel, client=client, scheduler=scheduler, workers=workers,
                timeout=timeout,
            )  # fmt: skip
    except BaseException:
        log.close()
        for folder in reversed(made):
            with contextlib.suppress(OSError):
                folder.rmdir()  # only an empty one: a frame written stays
        raise
    finally:
        log.close()
    result = SequenceResult(
        [records[p.index] for p in plans], job=job, rendered=len(todo), seconds=time.perf_counter() - start,
        workers=n_workers, manifest=manifest,
    )  # fmt: skip
    if contact_sheet is not None:
        from .contact_sheet import write_contact_sheet

        write_contact_sheet(contact_sheet, [p.output for p in plans], [p.label for p in plans], pass_name=pass_name)
    return result


def _have_distributed() -> bool:
    try:
        import distributed  # noqa: F401
    except ImportError:
        return False
    return True


def _run_sync(doc: SceneDocument, todo: list[FramePlan], settings: Mapping, finished, cancel) -> None:
    """Each frame in this process, one after another, with the document's render cache handed on."""
    from .schedule import render_to_file

    for plan in todo:
        if cancel.is_set():
            raise KeyboardInterrupt
        t0 = time.perf_counter()
        scene = doc.scene(plan.edits)
        render_to_file(
            scene, plan.output, settings["width"], settings["height"], settings["samples"], settings["threads"],
            options=settings["options"], cancel=cancel, pass_name=settings["pass_name"],
            exposure=settings["exposure"],
        )  # fmt: skip
        where = f"{platform.node()}:{os.getpid()}"
        finished(plan, sha256_file(plan.output), time.perf_counter() - t0, where, _builds(scene))
