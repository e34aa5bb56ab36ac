"""The viewer's scene: one scene file, the edits made to it, and its frames, safe to share between request threads.

:class:`ViewerState` is the whole of the viewer but the HTTP layer
(:mod:`raycaster.viewer.app`), so scripts and tests can drive it directly. It
holds one :class:`~raycaster.edits.SceneDocument` and the edits accumulated so
far; the scene shown is always ``doc.scene(edits)``, the file with those values
written in, so a frame after any sequence of edits is by construction what
``raycaster render`` gives for the file that :meth:`ViewerState.toml` writes.

Concurrency, which the issue states as guarantees:

- **Edits never interleave.** :meth:`edit` checks the merged edits by parsing
  them (the parser's own ``file: key: what`` on a bad value) and only then
  swaps them in, with the version number, under one lock. A reader takes both
  under the same lock, so no request sees half an edit.
- **One render at a time.** A :class:`~raycaster.scene.Scene` must not be
  rendered from two threads at once (its cache commits Embree's top level), and
  the document hands its render cache from scene to scene; every render and
  probe therefore runs under one render lock, and only there is the scene of a
  new version made (``doc.scene(edits)``, which takes the cache over).
- **Latest edit wins.** An edit sets the cancel event of the render in
  progress (:func:`raycaster.schedule.render` stops between bands); that
  render then starts again on the newest version, and the request that asked
  for it gets the newest frame. A request never waits for a frame nobody will
  see.
"""

from __future__ import annotations

import copy
import os
import tempfile
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .. import srgb8
from ..edits import SceneDocument, format_key, parse_key, plain
from ..errors import SceneError
from ..film import PASSES, Frame, OutputError, write_image, write_png
from ..options import RenderOptions
from ..probe import probe_dict, probe_pixel
from ..resources import TooLargeError
from ..scene import Scene
from ..schedule import render

__all__ = ["FrameResult", "ViewerClosed", "ViewerState"]

#: zlib level and libpng filter of the viewer's PNGs, served over loopback: stored
#: (level 0, no filter). The pixels are the CLI's at any setting; a stored 640 x 480
#: frame (900 KiB) is written in under 2 ms where level 1 takes 4-6 ms, and
#: loopback carries the difference in about a millisecond (docs/viewer.md).
PNG_LOOPBACK = (0, 8)
#: ... and served to other machines (``--host``): level 1 with the "up" filter
#: (each row less the one above), a third of the time of OpenImageIO's default
#: filtering at that level for a file of the same size (64-130 KiB a frame).
PNG_NETWORK = (1, 32)


class ViewerClosed(Exception):
    """The viewer is shutting down: no more renders."""


@dataclass
class FrameResult:
    """A rendered frame and what it is a frame of.

    Attributes
    ----------
    frame : Frame
        Every pass, (H, W[, 3]) float32; never written to once handed out.
    version : int
        The edit version it shows (0 is the file as it is).
    seconds : float
        Wall time of the render itself (0 when the frame was already made).
    restarts : int
        Renders of older versions cancelled for this one by newer edits.
    """

    frame: Frame
    version: int
    seconds: float
    restarts: int = 0


class ViewerState:
    """A scene file under edit, with its latest frame.

    Parameters
    ----------
    doc : SceneDocument
        The scene file's tables.
    options : RenderOptions, optional
        How to render (threads, backend...); the defaults otherwise, as the CLI.
    threads : int, optional
        Worker threads of each render; all the cores by default, as the CLI.

    Examples
    --------
    >>> state = ViewerState.from_file("scenes/lecture.toml")  # doctest: +SKIP
    >>> state.edit({"materials.shiny_50.shininess": 10})["materials"]["shiny_50"]["shininess"]  # doctest: +SKIP
    10
    >>> state.frame(640, 480).frame.color.shape  # doctest: +SKIP
    (480, 640, 3)
    """

    def __init__(self, doc: SceneDocument, *, options: RenderOptions | None = None, threads: int | None = None) -> None:
        self.doc = doc
        self.options = options
        self.threads = threads
        #: zlib level and libpng filter of the PNGs :meth:`encode` writes: :data:`PNG_LOOPBACK`;
        #: the server sets :data:`PNG_NETWORK` when it serves other machines.
        self.png_settings: tuple[int, int] = PNG_LOOPBACK
        self._edits: dict[str, Any] = {}
        self._version = 0
        # Guards _edits, _version, _json, _cancel and _closed: held while an edit
        # is checked (a parse: milliseconds, unless it names a new mesh file) and
        # for moments otherwise. Taken before _doc_lock, never after it.
        self._state_lock = threading.Lock()
        # Guards the document (its mesh table and the render cache it hands on).
        self._doc_lock = threading.Lock()
        # One render or probe at a time (see the module's docstring).
        self._render_lock = threading.Lock()
        self._cancel: threading.Event | None = None
        self._closed = False
        self._scene: Scene | None = None
        self._scene_version = -1
        self._frame: FrameResult | None = None
        self._frame_key: tuple | None = None
        # Parse the file once now: a bad file fails before any server starts,
        # with the parser's message, and its meshes are loaded here, once.
        with self._doc_lock:
            self._scene = doc.scene({})
        self._scene_version = 0
        self._json = self._scene_json_of(self._scene, {})
        self.passes: list[str] = available_passes(self._scene)
        self._tmp = tempfile.TemporaryDirectory(prefix="raycaster-view-", dir=_scratch_dir())
        # The display transform's table (and its compiled look-up) now, not in the first frame's request.
        srgb8.table()
        srgb8.encode_srgb8(np.zeros((1, 1, 3), np.float32))

    @classmethod
    def from_file(cls, path: str | os.PathLike, **kwargs) -> ViewerState:
        """The viewer of a TOML scene file (a glTF file has no key paths to edit)."""
        return cls(SceneDocument.from_file(path), **kwargs)

    @property
    def label(self) -> str:
        return self.doc.label

    @property
    def version(self) -> int:
        with self._state_lock:
            return self._version

    def edits(self) -> dict[str, Any]:
        """A copy of the edits so far, key path to value, in the order they apply."""
        with self._state_lock:
            return copy.deepcopy(self._edits)

    # -- edits -----------------------------------------------------------------

    def edit(self, changes: Mapping[str, Any]) -> dict:
        """Write ``changes`` (key path to value) into the scene, all or nothing; the new scene as JSON.

        As :meth:`versioned_edit`, without the version.
        """
        return self.versioned_edit(changes)[0]

    def versioned_edit(self, changes: Mapping[str, Any]) -> tuple[dict, int]:
        """Write ``changes`` (key path to value) into the scene, all or nothing.

        Returns
        -------
        dict
            The new scene as JSON (:meth:`scene_json`).
        int
            Its version: the number of edits applied since the file was read.

        Raises
        ------
        SceneError
            The parser's ``file: key: what is wrong`` (or a key that is not a key
            path); the scene is then unchanged.
        """
        if not isinstance(changes, Mapping):
            raise SceneError('the edit must be a JSON object of key paths and values, as {"camera.eye": [0, 0, 9]}')
        canonical: dict[str, Any] = {}
        for key, value in changes.items():
            if not isinstance(key, str):
                raise SceneError(f"{key!r}: a key path must be a string")
            parts = parse_key(key)
            _check_value(format_key(parts), value)
            canonical[format_key(parts)] = plain(value)
        with self._state_lock:  # one edit at a time: a second waits here, then merges onto the first
            merged = _merge(self._edits, canonical)
            _refuse_new_files(self.doc, merged)
            with self._doc_lock:
                # Only a check (and the values in effect, for the JSON): the
                # scene to render is made under the render lock.
                checked = self.doc.scene(merged, keep=False)
                data = self._scene_json_of(checked, merged)
            self._edits = merged
            self._version += 1
            self._json = data
            if self._cancel is not None:
                self._cancel.set()  # the render in progress shows an older version: stop it
            version = self._version
        return copy.deepcopy(data), version

    def scene_json(self) -> dict:
        """The current scene as JSON, with the scene file's key paths.

        The file's tables with the edits written in; each material's, light's
        and the camera's values that the page controls, and ``[image]``'s, are
        given too where the file leaves them out (the default in effect), so
        every value shown is the one rendered and each is editable at its key path.
        """
        return self.versioned_scene_json()[0]

    def versioned_scene_json(self) -> tuple[dict, int]:
        """:meth:`scene_json` and its version, taken together (no edit can come between)."""
        with self._state_lock:
            data, version = self._json, self._version
        return copy.deepcopy(data), version

    def _scene_json_of(self, scene: Scene, edits: Mapping[str, Any]) -> dict:
        data = plain(self.doc.with_values(edits) if edits else self.doc.data)
        return _with_effective_values(data, scene)

    def toml(self) -> str:
        """The edited scene as a TOML scene file (``doc.to_toml(edits)``; comments are not kept)."""
        return self.versioned_toml()[0]

    def versioned_toml(self) -> tuple[str, int]:
        """:meth:`toml` and the version it is of."""
        with self._state_lock:
            edits, version = copy.deepcopy(self._edits), self._version
        with self._doc_lock:
            return self.doc.to_toml(edits), version

    # -- frames ----------------------------------------------------------------

    def _current(self) -> tuple[Scene, int]:
        """The scene of the newest version; call with the render lock held."""
        with self._state_lock:
            edits, version = self._edits, self._version
        if version != self._scene_version:
            with self._doc_lock:
                # Hands the render cache on from the last scene made: no BVH is
                # rebuilt for a light, material or camera edit.
                self._scene = self.doc.scene(edits)
            self._scene_version = version
        return self._scene, version

    def frame(self, width: int | None = None, height: int | None = None) -> FrameResult:
        """The frame of the newest version at this size, rendered unless it is the last one made.

        A render that a newer edit cancels starts again on the newest version,
        so the frame returned is never older than the last edit made before it
        began.

        Raises
        ------
        SceneError
            A render too large for memory (:mod:`raycaster.resources`), or a
            scene that fails only when rendered.
        ViewerClosed
            The viewer is shutting down.
        """
        restarts = 0
        with self._render_lock:
            while True:
                scene, version = self._current()
                w, h = width or scene.image.width, height or scene.image.height
                key = (version, w, h)
                if self._frame_key == key:
                    return FrameResult(self._frame.frame, version, 0.0, restarts)
                cancel = threading.Event()
                with self._state_lock:
                    if self._closed:
                        raise ViewerClosed("the viewer is shutting down")
                    if self._version != version:
                        continue  # an edit came in since _current(): render that instead
                    self._cancel = cancel
                # The last frame is stale now: let it go before rendering, so that its
                # memory can be used again once no request holds it.
                self._frame = self._frame_key = None
                start = time.perf_counter()
                try:
                    frame = render(scene, w, h, threads=self.threads, options=self.options, cancel=cancel)
                except TooLargeError as exc:
                    # Named by where the size came from, as the CLI names its flags.
                    given = "width, height" if (width or height) else "image.width, image.height, image.samples"
                    raise SceneError(f"{given}: {exc.detail}") from None
                except KeyboardInterrupt:
                    if not cancel.is_set():
                        raise
                    with self._state_lock:
                        if self._closed:
                            raise ViewerClosed("the viewer is shutting down") from None
                    restarts += 1
                    continue  # a newer edit stopped it: render the newest version
                finally:
                    with self._state_lock:
                        self._cancel = None
                seconds = time.perf_counter() - start
                self._frame = FrameResult(frame, version, seconds)
                self._frame_key = key
                return FrameResult(frame, version, seconds, restarts)

    def current_scene(self) -> Scene:
        """The scene of the newest version (made if an edit came since the last render).

        Do not render it yourself while the viewer serves: renders go through
        :meth:`frame`, one at a time.
        """
        with self._render_lock:
            return self._current()[0]

    def probe(self, row: int, col: int, width: int | None = None, height: int | None = None) -> dict:
        """What ``raycaster probe --json`` prints for pixel ``(row, col)`` of the newest version."""
        return self.versioned_probe(row, col, width, height)[0]

    def versioned_probe(
        self, row: int, col: int, width: int | None = None, height: int | None = None
    ) -> tuple[dict, int]:
        """:meth:`probe` and the version it is of."""
        with self._render_lock:
            scene, version = self._current()
            return probe_dict(probe_pixel(scene, row, col, width=width, height=height)), version

    def encode(self, frame: Frame, fmt: str, pass_name: str = "beauty") -> bytes:
        """The bytes of ``frame`` as the CLI writes it: an EXR of every pass, or an 8-bit PNG of one.

        Written by :func:`raycaster.film.write_image` (a PNG by
        :func:`raycaster.film.write_png`, its PNG without the rename) into the
        viewer's scratch folder and read back, so the pixels are the CLI's; the PNG is only
        compressed otherwise (:attr:`png_settings`).
        """
        if fmt not in ("png", "exr"):
            raise OutputError(f"format: unknown format {fmt!r}; use png or exr")
        if pass_name not in PASSES:
            raise OutputError(f"pass: unknown pass {pass_name!r}; use one of {', '.join(PASSES)}")
        if fmt == "exr" and pass_name != "beauty":
            raise OutputError(f"pass: {pass_name}: only for PNG; an EXR holds every pass as a layer")
        fd, name = tempfile.mkstemp(suffix=f".{fmt}", dir=self._tmp.name)
        os.close(fd)
        path = Path(name)
        try:
            if fmt == "png":
                # Straight into the scratch file, which nobody else reads: write_image's
                # temporary file, stale-file scan and rename cost about a millisecond.
                level, png_filter = self.png_settings
                write_png(frame, path, pass_name=pass_name, png_compression=level, png_filter=png_filter)
            else:
                write_image(frame, path)
            return path.read_bytes()
        finally:
            path.unlink(missing_ok=True)

    def close(self) -> None:
        """Stop the render in progress and refuse new ones (the server is shutting down)."""
        with self._state_lock:
            self._closed = True
            if self._cancel is not None:
                self._cancel.set()

    def cleanup(self) -> None:
        """Remove the scratch folder (after :meth:`close`, once no request is running)."""
        self._tmp.cleanup()


def available_passes(scene: Scene) -> list[str]:
    """The passes worth offering for ``scene``: :data:`film.PASSES`, ``uv`` only where a material has a texture map.

    The uv pass is filled on the textured path alone (``docs/formats.md``), so
    for an untextured scene it would be black. An edit cannot add a texture (a
    scene file's materials name none), so the list is fixed for the session.
    """
    from ..textures import has_maps

    materials = list(scene.materials.values())
    for obj in scene.objects:
        tris = getattr(obj.shape, "triangles", None)
        materials.extend(getattr(tris, "materials", None) or [])
    textured = any(has_maps(m) for m in materials)
    return [p for p in PASSES if p != "uv" or textured]


def _refuse_new_files(doc: SceneDocument, edits: Mapping[str, Any]) -> None:
    """Refuse edits that name a file the scene file does not: the viewer opens only the scene's own files.

    Anyone who can reach the server could otherwise have it read any mesh file
    (and the textures its MTL names) its user can, and learn which paths exist
    from the errors. A mesh is changed in the scene file, not through the page.
    """
    before = [o.get("file") if isinstance(o, Mapping) else None for o in doc.data.get("objects", []) or []]
    after = doc.with_values(edits).get("objects", []) or []
    for i, obj in enumerate(after):
        file = obj.get("file") if isinstance(obj, Mapping) else None
        if file is not None and (i >= len(before) or file != before[i]):
            raise SceneError(
                f"{doc.label}objects[{i}].file: the viewer opens only the files the scene file names "
                "(change the mesh in the scene file)"
            )


def _scratch_dir() -> str | None:
    """A memory-backed folder for encoding images when there is one (/dev/shm), else the system's temporary one."""
    shm = "/dev/shm"
    return shm if os.path.isdir(shm) and os.access(shm, os.W_OK | os.X_OK) else None


def _check_value(key: str, value: Any) -> None:
    """Refuse what no TOML file can hold (null, anywhere in the value), before the parser sees it."""
    if value is None:
        raise SceneError(f"{key}: null is not a value a scene file can hold")
    if isinstance(value, Mapping):
        for k, v in value.items():
            _check_value(f"{key}.{k}", v)
    elif isinstance(value, list):
        for i, v in enumerate(value):
            _check_value(f"{key}[{i}]", v)


def _merge(edits: Mapping[str, Any], changes: Mapping[str, Any]) -> dict[str, Any]:
    """``edits`` then ``changes``, in the order they apply, with what a change replaces dropped.

    An edit written again moves to the end (it is applied last, over any
    edit of a table that holds it), and an edit inside a table or array that a
    change replaces whole (``lights[0].position`` under ``lights[0]``) is
    dropped: the change writes over it.
    """
    merged = dict(edits)
    for key, value in changes.items():
        parts = parse_key(key)
        for old in list(merged):
            old_parts = parse_key(old)
            if old_parts[: len(parts)] == parts:
                del merged[old]
        merged[key] = value
    return merged


#: What the page controls, per light type, and the Light attribute each is read from.
_LIGHT_KEYS = {
    "ambient": ("ambient", "ambient"),
    "diffuse": ("diffuse", "diffuse"),
    "specular": ("specular", "specular"),
    "position": ("position", "position"),
    "direction": ("direction", "direction"),
    "attenuation": ("attenuation", "attenuation"),
    "cutoff": ("cutoff", "cutoff_deg"),
    "exponent": ("exponent", "exponent"),
    "penumbra": ("penumbra", "penumbra_deg"),
}
_LIGHT_TYPE_KEYS = {
    "ambient": ("ambient",),
    "directional": ("ambient", "diffuse", "specular", "direction"),
    "point": ("ambient", "diffuse", "specular", "position", "attenuation"),
    "spot": (
        "ambient",
        "diffuse",
        "specular",
        "position",
        "direction",
        "attenuation",
        "cutoff",
        "exponent",
        "penumbra",
    ),
}


def _with_effective_values(data: dict, scene: Scene) -> dict:
    """``data`` (the file's tables) with the values in effect filled in where the file leaves them out."""
    image = data.setdefault("image", {})
    for key, value in (
        ("width", scene.image.width),
        ("height", scene.image.height),
        ("samples", scene.image.samples),
        ("background", scene.image.background),
    ):
        image.setdefault(key, plain(value))
    cam = scene.camera
    camera = data.setdefault("camera", {})
    camera.setdefault("type", cam.type)
    for key in ("eye", "look_at", "up"):
        camera.setdefault(key, plain(getattr(cam, key)))
    if cam.window is None:
        camera.setdefault("fov", plain(cam.fov_deg))
    for name, table in (data.get("materials") or {}).items():
        m = scene.materials.get(name)
        if m is None or not isinstance(table, dict):
            continue
        for key in ("ambient", "diffuse", "specular", "shininess"):
            table.setdefault(key, plain(getattr(m, key)))
    for table, light in zip(data.get("lights") or [], scene.lights, strict=False):
        if not isinstance(table, dict):
            continue
        for key in _LIGHT_TYPE_KEYS.get(light.type, ()):
            toml_key, attr = _LIGHT_KEYS[key]
            table.setdefault(toml_key, plain(getattr(light, attr)))
    return data
