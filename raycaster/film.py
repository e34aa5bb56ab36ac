"""The film: the rendered passes, and writing them to EXR and PNG with OpenImageIO.

EXR holds float32 linear data for a compositor: ``R G B A`` (the beauty
premultiplied by its coverage ``A`` over nothing, so ``R = ambient.R + diffuse.R
+ specular.R`` on every pixel; the background is named in the header,
``raycaster:background``), ``Z`` (camera-space depth along the view axis, ``inf``
where nothing is hit), ``N.X N.Y N.Z`` (world-space shading normal) and the
``ambient``, ``diffuse`` and ``specular`` layers, and ``uv.U uv.V`` (texture
coordinates, where the scene has a texture). PNG holds an 8-bit picture for the screen: exposure,
clamp to [0, 1], then the sRGB transfer function (OIIO's colour conversion).
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import stat
import struct
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import SceneError
from .options import default_threads


@dataclass(frozen=True)
class PassInfo:
    """One pass of a :class:`Frame`: how it is stored, named in an EXR and shown in a PNG.

    Attributes
    ----------
    field : str
        The :class:`Frame` attribute.
    channels : int
        1 for an (H, W) pass, else ``n`` for an (H, W, n) one.
    exr : tuple of str
        Its EXR channel names, in order.
    option : str or None
        Its name for ``--pass`` (a PNG of it alone), or None if it has no picture
        of its own (coverage is the PNG's... nothing: a PNG here has no alpha).
    png : {"srgb", "normal", "depth", "uv"} or None
        How :func:`pass_image` shows it: exposed and sRGB-encoded colour;
        ``0.5 n + 0.5``; depth scaled over the image's range; ``(u, v)`` as red
        and green, each wrapped into [0, 1).
    """

    field: str
    channels: int
    exr: tuple[str, ...]
    option: str | None
    png: str | None


#: The pass registry: every pass of a :class:`Frame`, in field and EXR order.
#: Frame, the film kernels' outputs, the EXR writer, ``--pass`` and the tests
#: all read this table.
PASS_REGISTRY: tuple[PassInfo, ...] = (
    PassInfo("color", 3, ("R", "G", "B"), "beauty", "srgb"),
    PassInfo("alpha", 1, ("A",), None, None),
    PassInfo("depth", 1, ("Z",), "depth", "depth"),
    PassInfo("normal", 3, ("N.X", "N.Y", "N.Z"), "normal", "normal"),
    PassInfo("ambient", 3, ("ambient.R", "ambient.G", "ambient.B"), "ambient", "srgb"),
    PassInfo("diffuse", 3, ("diffuse.R", "diffuse.G", "diffuse.B"), "diffuse", "srgb"),
    PassInfo("specular", 3, ("specular.R", "specular.G", "specular.B"), "specular", "srgb"),
    PassInfo("uv", 2, ("uv.U", "uv.V"), "uv", "uv"),
)
_BY_OPTION = {p.option: p for p in PASS_REGISTRY if p.option}
#: What ``--pass`` can write on its own: the beauty, the lecture's three terms, then the data passes.
PASSES = tuple(sorted(_BY_OPTION, key=("beauty", "ambient", "diffuse", "specular", "normal", "depth", "uv").index))
#: Output file endings and the format each means.
FORMATS = {".exr": "exr", ".png": "png"}

# OIIO names of the colour spaces we convert between (its built-in config).
_LINEAR = "lin_rec709"
_SRGB = "srgb_rec709_scene"


class OutputError(SceneError):
    """An output path or format that cannot be written (exit status 2 in the CLI)."""


#: Every pass of a :class:`Frame`, in field (and EXR) order, with its channel count
#: (from :data:`PASS_REGISTRY`).
PASS_CHANNELS = tuple((p.field, p.channels) for p in PASS_REGISTRY)
#: float32 channels per pixel of a whole frame: one pixel of the EXR.
FRAME_CHANNELS = sum(channels for _, channels in PASS_CHANNELS)


@dataclass
class Frame:
    """A rendered image with all its passes, indexed ``(row, col)``.

    Attributes
    ----------
    color : (H, W, 3) float32
        The beauty: ``ambient + diffuse + specular`` where hit, ``background`` elsewhere.
    alpha : (H, W) float32
        Coverage: the fraction of a pixel's samples that hit a surface.
    depth : (H, W) float32
        Camera-space depth along the view axis of the nearest sample hit; ``inf`` on a miss.
    normal : (H, W, 3) float32
        World-space unit shading normal (facing the viewer); 0 on a miss.
    ambient, diffuse, specular : (H, W, 3) float32
        The three passes, averaged over all of a pixel's samples (0 for misses).
    uv : (H, W, 2) float32
        Texture coordinates: the mean over a pixel's samples that hit. Written
        where some material of the scene has a texture map; 0 elsewhere, and
        everywhere in a scene without textures (whose render never works UVs out).
        Optional when a frame is made by hand (zeros).
    metadata : dict
        Camera matrices and render settings, written into the EXR header.
    """

    color: np.ndarray
    alpha: np.ndarray
    depth: np.ndarray
    normal: np.ndarray
    ambient: np.ndarray
    diffuse: np.ndarray
    specular: np.ndarray
    uv: np.ndarray | None = None
    metadata: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        # A frame made from passes of its own (read from an EXR, say) before the uv
        # pass existed: zeros, as a render without textures writes.
        if self.uv is None:
            self.uv = np.zeros((*np.shape(self.color)[:2], 2), np.float32)

    @property
    def width(self) -> int:
        return int(self.color.shape[1])

    @property
    def height(self) -> int:
        return int(self.color.shape[0])

    @classmethod
    def empty(cls, height: int, width: int, background: np.ndarray) -> Frame:
        """A frame filled as if nothing were hit (:meth:`fill_misses`)."""
        frame = cls.allocate(height, width)
        frame.fill_misses(background)
        return frame

    def fill_misses(self, background: np.ndarray) -> None:
        """Write every pixel, in place, as a miss: what the film loops write for a pixel with no hit.

        The colour is ``0 + background``, as the loops sum it (so a background of
        -0.0 gives 0.0, to the bit); coverage and every pass 0, depth inf.
        """
        for name, _ in PASS_CHANNELS:
            getattr(self, name)[:] = 0.0
        self.color[:] = 0.0 + np.asarray(background, np.float64)
        self.depth[:] = np.inf

    @classmethod
    def allocate(cls, height: int, width: int) -> Frame:
        """A frame of uninitialised float32 passes, for a renderer that writes every pixel.

        But for ``uv``, which is zeros: only a textured scene's render writes it,
        and ``np.zeros`` costs nothing until a page is touched (the system's
        zeroed pages), so an untextured render pays neither a pass over it nor
        its page faults.
        """
        return cls(**{
            name: (np.zeros if name == "uv" else np.empty)(
                (height, width) if channels == 1 else (height, width, channels), np.float32
            )
            for name, channels in PASS_CHANNELS
        })  # fmt: skip

    @classmethod
    def _from_block(cls, block: np.ndarray, height: int, width: int) -> Frame:
        """A frame whose passes but ``uv`` are consecutive views of ``block`` ((H W C,) float32, C = all but uv)."""
        passes, start = {}, 0
        for name, channels in PASS_CHANNELS:
            if name == "uv":
                continue
            n = height * width * channels
            shape = (height, width) if channels == 1 else (height, width, channels)
            passes[name] = block[start : start + n].reshape(shape)
            start += n
        return cls(**passes, uv=np.zeros((height, width, 2), np.float32))

    def _repr_png_(self) -> bytes:
        """The beauty as the 8-bit sRGB PNG :func:`write_image` writes: what a notebook shows for a frame."""
        from .display import png_bytes

        return png_bytes(self)

    def show(self, passes=None, *, exposure: float = 0.0, **kwargs):
        """The passes tiled with matplotlib, each labelled (:func:`raycaster.display.show`)."""
        from .display import show

        return show(self, passes, exposure=exposure, **kwargs)

    def map(self, fn) -> Frame:
        """A frame of ``fn(pass)`` for every pass (the metadata is shared)."""
        return Frame(**{name: fn(getattr(self, name)) for name, _ in PASS_CHANNELS}, metadata=self.metadata)

    def rows(self, row0: int, row1: int) -> Frame:
        """Rows ``row0 .. row1 - 1`` of every pass, as views (the metadata is shared)."""
        return self.map(lambda a: a[row0:row1])

    def exr_channels(
        self, out: np.ndarray | None = None, *, background: np.ndarray | None = None
    ) -> tuple[list[str], np.ndarray]:
        """Channel names and every pass as one array, in EXR order.

        Parameters
        ----------
        out : (H, W, FRAME_CHANNELS) float32 array, optional
            C-contiguous; receives the channels instead of a new array.
        background : (3,) float, optional
            The background in :attr:`color`. Given, ``R, G, B`` are the beauty
            premultiplied by ``A`` over nothing, ``color - (1 - alpha) background``
            (the sum of the three passes), as OpenEXR's premultiplied alpha means
            and a compositor expects; the background goes back by compositing
            over it. Without it, ``color`` as it is (right only for a black one).

        Returns
        -------
        names : list of str
            ``R, G, B, A, Z, N.X, N.Y, N.Z``, ``ambient.R`` .. ``specular.B``, ``uv.U``, ``uv.V``.
        data : (H, W, FRAME_CHANNELS) float32 (19 channels)
            ``out`` when given.
        """
        names = [c for p in PASS_REGISTRY for c in p.exr]
        data = np.concatenate(
            [
                getattr(self, name)[..., None] if channels == 1 else getattr(self, name)
                for name, channels in PASS_CHANNELS
            ],
            axis=-1,
            out=out,
            dtype=None if out is not None else np.float32,
        )
        if background is not None and np.any(background):
            # In float32, as the beauty was stored: a miss, 0 + float32(background),
            # then comes to 0 exactly, and a full hit keeps its beauty exactly.
            bg = np.asarray(background, np.float32).reshape(3)
            rgb = data[..., :3]
            rgb -= (np.float32(1) - data[..., 3:4]) * bg
        return names, data


class FilmMemory:
    """The memory of a scene's last frame, used again for its next one once nothing holds that frame.

    A renderer keeps its film between renders (Mitsuba 3's film lives in its
    sensor); ``raycaster.render(scene)`` returns a new :class:`Frame` each
    call, so the scene's render cache (:func:`raycaster.geometry.scene_cache`)
    keeps the block the last frame's passes are views of, and hands it out again
    when no pass, row or view of that frame is left anywhere (the block's
    reference count is back to its own). Fresh memory would cost the kernel's
    page faults and zeroing on first touch, about 16 ms per Mpix here
    (``docs/performance.md``): a tenth of a 1 Mpix render. A frame still held
    (say, kept for comparison) is never written: the next render then takes
    fresh memory. Blocks over :attr:`MAX_BYTES` are not kept, so that a large
    render's memory goes back to the system when its frame goes.
    """

    #: The largest block kept: 256 MiB, a frame of about 3.9 Mpix (1920 x 1080 is 2.1).
    MAX_BYTES = 256 * 2**20
    #: References to a block that only this object holds, counted as ``allocate`` sees them:
    #: the attribute, the local name, and getrefcount's own argument.
    _UNHELD = 3

    def __init__(self) -> None:
        self._block: np.ndarray | None = None
        self._lock = threading.Lock()

    def allocate(self, height: int, width: int) -> Frame:
        """A frame of uninitialised passes (``uv`` zeros), as :meth:`Frame.allocate` gives; reused memory if free."""
        n = height * width * (FRAME_CHANNELS - 2)  # every pass but uv, which stays np.zeros (see Frame.allocate)
        with self._lock:
            block = self._block
            if block is None or block.shape[0] != n or sys.getrefcount(block) > self._UNHELD:
                block = np.empty(n, np.float32)
                self._block = block if block.nbytes <= self.MAX_BYTES else None
            return Frame._from_block(block, height, width)


def output_format(path: str | os.PathLike) -> str:
    """``"exr"`` or ``"png"`` from a path's ending; :class:`OutputError` for anything else."""
    suffix = Path(path).suffix.lower()
    if suffix not in FORMATS:
        raise OutputError(f"{path}: unknown output extension {suffix or '(none)'!r}; use .exr or .png")
    return FORMATS[suffix]


def check_output(path: str | os.PathLike, pass_name: str = "beauty", *, make_dirs: bool = False) -> str:
    """The format of ``path`` (as :func:`output_format`), once it is known writable in principle.

    Raises :class:`OutputError` for an unknown ending, an unknown ``pass_name``,
    a directory that does not exist, or a path that is a directory: what can be
    known before rendering. With ``make_dirs`` (a sequence, whose ``-o`` names
    its folder, as ``out/frame_{i}.exr``), a missing directory is allowed when the
    nearest existing one above it is a directory: the caller makes it.
    """
    if Path(path).is_dir():
        raise OutputError(f"{path}: is a directory; give a file name ending in .exr or .png")
    fmt = output_format(path)
    if pass_name not in PASSES:
        raise OutputError(f"--pass: unknown pass {pass_name!r}; use one of {', '.join(PASSES)}")
    directory = _directory(Path(path))
    if make_dirs:
        above = directory
        while not above.exists() and above != above.parent:
            above = above.parent
        if not above.is_dir():
            raise OutputError(f"{path}: {above} is not a directory")
    elif not directory.is_dir():
        raise OutputError(f"{path}: the output directory {directory} does not exist")
    return fmt


def _directory(path: Path) -> Path:
    return path.parent if str(path.parent) else Path(".")


def pass_image(frame: Frame, name: str, exposure: float = 0.0) -> np.ndarray:
    """One pass as a displayable (H, W, 3) float32 image in [0, 1], display-encoded.

    ``beauty``/``ambient``/``diffuse``/``specular``: times ``2**exposure``, clamped,
    then sRGB-encoded. ``normal``: ``0.5 n + 0.5`` (already data, no transfer curve),
    black on a miss. ``depth``: linear over the hit depth range, from white (the
    nearest hit) to 0.2 grey (the farthest, kept off black), black on a miss.
    """
    if name not in PASSES:
        raise OutputError(f"--pass: unknown pass {name!r}; use one of {', '.join(PASSES)}")
    info = _BY_OPTION[name]
    if info.png == "normal":
        return np.where(frame.alpha[..., None] > 0, 0.5 * frame.normal + 0.5, 0.0).astype(np.float32)
    if info.png == "uv":
        uv = np.nan_to_num(frame.uv.astype(np.float64))
        out = np.zeros((*uv.shape[:2], 3), np.float32)
        out[..., :2] = np.where(frame.alpha[..., None] > 0, uv - np.floor(uv), 0.0)
        return out
    if info.png == "depth":
        z = frame.depth
        hit = np.isfinite(z)
        out = np.zeros(z.shape, np.float32)
        if hit.any():
            lo, hi = float(z[hit].min()), float(z[hit].max())
            span = hi - lo if hi > lo else 1.0
            out[hit] = 1.0 - 0.8 * (z[hit] - lo) / span  # keep the farthest hit off black
        return np.repeat(out[..., None], 3, axis=-1)
    return encode_srgb(getattr(frame, info.field), exposure)


def encode_srgb(linear: np.ndarray, exposure: float = 0.0) -> np.ndarray:
    """Apply exposure (x 2^EV), clamp to [0, 1] and the sRGB curve (OIIO's colorconvert)."""
    import OpenImageIO as oiio

    # float32 spans 2**-149 .. 2**128, so beyond +-1000 EV nothing in [0, 1]
    # changes; and 2.0**1024 overflows a Python float (OverflowError).
    gain = 2.0 ** min(max(float(exposure), -1000.0), 1000.0)
    with np.errstate(over="ignore"):  # a product past float64's range saturates to 1 below
        exposed = np.asarray(linear, np.float64) * gain
    # In place: one float64 copy of the pass at a time, as much as the float32 chain it replaces.
    np.nan_to_num(exposed, copy=False)
    exposed = np.clip(exposed, 0.0, 1.0, out=exposed).astype(np.float32)
    h, w, c = exposed.shape
    buf = oiio.ImageBuf(oiio.ImageSpec(w, h, c, oiio.FLOAT))
    buf.set_pixels(oiio.ROI(0, w, 0, h, 0, 1, 0, c), exposed)
    out = oiio.ImageBufAlgo.colorconvert(buf, _LINEAR, _SRGB)
    if out.has_error:
        raise RuntimeError(f"OpenImageIO colour conversion failed: {out.geterror()}")
    return np.clip(out.get_pixels(oiio.FLOAT), 0.0, 1.0)


def png_pixels(frame: Frame, name: str, exposure: float = 0.0) -> np.ndarray:
    """One pass as the PNG writer is given it: (H, W, 3) uint8 codes, or a float image OIIO quantises.

    The colour passes go through :func:`raycaster.srgb8.encode_srgb8`, the
    look-up of the very 8-bit codes that :func:`pass_image` then OpenImageIO's
    float -> uint8 quantisation give, in a twentieth of the time (a float
    image where a value's rounding depends on its place in the buffer, which
    the writer then rounds as before). The data passes are :func:`pass_image`
    as it is. The file is the same either way, byte for byte.
    """
    if name in _BY_OPTION and _BY_OPTION[name].png == "srgb":
        from .srgb8 import encode_srgb8

        pixels = encode_srgb8(getattr(frame, _BY_OPTION[name].field), exposure)
        if pixels is not None:
            return pixels
    return pass_image(frame, name, exposure)


def _matrix_attribute(m: np.ndarray) -> tuple:
    # OpenEXR and Imath use row vectors (p' = p M); ours act on column vectors.
    return tuple(float(x) for x in np.asarray(m, dtype=np.float64).T.ravel())


def _spec(width: int, height: int, names: list[str], fmt, metadata: dict):
    import OpenImageIO as oiio

    spec = oiio.ImageSpec(width, height, len(names), fmt)
    spec.channelnames = tuple(names)
    if "A" in names:
        spec.alpha_channel = names.index("A")
    if "Z" in names:
        spec.z_channel = names.index("Z")
    for key, value in metadata.items():
        if key in ("worldtocamera", "worldtoscreen"):
            spec.attribute(key, oiio.TypeDesc("matrix"), _matrix_attribute(value))
        elif key == "raycaster:background":
            spec.attribute(key, oiio.TypeColor, tuple(float(x) for x in value))
        elif isinstance(value, (bool, np.bool_)):
            spec.attribute(key, int(value))
        elif isinstance(value, (int, np.integer)):
            spec.attribute(key, int(value))
        elif isinstance(value, (float, np.floating)):
            spec.attribute(key, float(value))
        else:
            spec.attribute(key, str(value))
    return spec


#: Temporary outputs are named ``.<stem>.raycaster-<host>-<pid>-XXXXXXXX.tmp<suffix>``
#: in the output's directory: hidden, recognisably this program's, and saying
#: which process made it. Only a process killed outright (SIGKILL, a power cut)
#: can leave one behind; the next write of the same output removes it (see
#: :func:`_remove_stale`).
TEMP_MARK = ".raycaster-"
#: A leftover temporary file is removed only when it is at least this old (and
#: its process, on this host, is gone): a live render can go minutes between writes.
STALE_SECONDS = 3600


def _host() -> str:
    return re.sub(r"[^A-Za-z0-9_.]", "_", os.uname().nodename) if hasattr(os, "uname") else "host"


def _remove_stale(directory: Path, stem: str, suffix: str) -> None:
    """Delete temporary files of this output left by a killed raycaster, with care.

    Only files named as :class:`AtomicOutput` names them, for this output's stem
    and suffix, made on this host by a process that no longer exists, owned by
    this user, and untouched for :data:`STALE_SECONDS`. Another host's file (a
    shared file system) or another container's (a pid this one cannot see) is
    never touched: its host name differs. Any error leaves the file alone.
    """
    pattern = re.compile(
        rf"\.{re.escape(stem)}{re.escape(TEMP_MARK)}(?P<host>[A-Za-z0-9_.]*)-(?P<pid>\d+)-\w+\.tmp{re.escape(suffix)}"
    )
    host, now = _host(), time.time()
    try:
        names = [e.name for e in os.scandir(directory) if e.name.startswith(f".{stem}{TEMP_MARK}")]
    except OSError:
        return
    for name in names:
        m = pattern.fullmatch(name)
        if m is None or m["host"] != host or int(m["pid"]) == os.getpid():
            continue
        try:
            os.kill(int(m["pid"]), 0)
            continue  # alive (or someone else's: PermissionError below)
        except ProcessLookupError:
            pass
        except (PermissionError, OverflowError, OSError):
            continue
        path = directory / name
        try:
            st = os.lstat(path)
            if stat.S_ISREG(st.st_mode) and st.st_uid == os.geteuid() and now - st.st_mtime >= STALE_SECONDS:
                path.unlink()
        except OSError:
            continue


class AtomicOutput:
    """A temporary file beside ``path`` that becomes ``path`` only on success.

    Readers never see a half-written image: the data goes to a temporary file in
    the same directory (so the final ``os.replace`` is a rename on one file
    system), which is removed on any error, including KeyboardInterrupt.

    A symbolic link at ``path`` is followed: the file it points to is replaced
    (the temporary file is made beside that file) and the link is kept. An
    existing file's permission bits are kept; a new file gets the mode any new
    file would get under the umask. The temporary file is named
    ``.<stem>.raycaster-<host>-<pid>-XXXXXXXX.tmp<suffix>`` (:data:`TEMP_MARK`);
    one a killed run left for the same output is removed (:func:`_remove_stale`).
    """

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        self.tmp: Path | None = None
        self.target = self.path  # the file replaced: the link's target when path is a symlink

    def __enter__(self) -> Path:
        if self.path.is_symlink():
            self.target = Path(os.path.realpath(self.path))
        directory = _directory(self.target)
        if not directory.is_dir():
            raise OutputError(f"{self.path}: the output directory {directory} does not exist")
        _remove_stale(directory, self.target.stem, self.target.suffix)
        try:
            fd, name = tempfile.mkstemp(
                prefix=f".{self.target.stem}{TEMP_MARK}{_host()}-{os.getpid()}-",
                suffix=f".tmp{self.target.suffix}",
                dir=directory,
            )
        except OSError as exc:
            raise OutputError(f"{self.path}: cannot write here: {exc.strerror}") from None
        os.close(fd)
        self.tmp = Path(name)
        return self.tmp

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc_type is None:
            try:
                # mkstemp makes the file private (0600): give it the mode of the
                # file it replaces (a 0600 output stays 0600), or the one any
                # new file would get under the user's umask.
                try:
                    mode = stat.S_IMODE(os.stat(self.target).st_mode)
                except OSError:
                    mode = 0o666 & ~_umask()
                os.chmod(self.tmp, mode)
                os.replace(self.tmp, self.target)
            except BaseException as err:  # Ctrl-C here too must leave no temporary file
                self.tmp.unlink(missing_ok=True)
                if isinstance(err, OSError):
                    raise OutputError(f"{self.path}: cannot write: {err.strerror}") from None
                raise
        else:
            # Measured before the temporary file goes: it is what filled the disk.
            full = isinstance(exc, (OSError, OutputError)) and _disk_full(self.tmp)
            self.tmp.unlink(missing_ok=True)
            if full:
                raise OutputError(f"{self.path}: cannot write: no space left on the device") from None
            if isinstance(exc, OSError):
                raise OutputError(f"{self.path}: cannot write: {exc.strerror or exc}") from None
        return False


def refuse_inputs(path: str | os.PathLike, inputs, what: str = "an input") -> None:
    """Raise :class:`OutputError` if ``path`` is the same file as one of ``inputs`` (following links).

    Writing there would replace the file being read (``raycaster diff a.exr b.exr
    -o a.exr`` did). Only an existing output can be an input, so nothing is
    looked at otherwise; ``inputs`` may be a generator, consumed only then.
    """
    try:
        out = os.stat(path)
    except OSError:
        return
    for item in inputs:
        try:
            st = os.stat(item)
        except (OSError, ValueError):
            continue
        if (st.st_dev, st.st_ino) == (out.st_dev, out.st_ino):
            raise OutputError(f"{path}: is {what} ({item}); writing it would replace it: choose another output name")


def _umask() -> int:
    """The process umask, read without changing it where the system allows.

    ``os.umask`` can only read the mask by setting it; while it is changed,
    files other threads create get that mode. Linux reports it in
    /proc/self/status; elsewhere the mask is briefly set to 077 (the most
    private, so a file made meanwhile is never more open than meant).
    """
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o077)
    os.umask(mask)
    return mask


def _disk_full(path: Path) -> bool:
    """Whether the file system holding ``path`` has (almost) no space left."""
    try:
        return shutil.disk_usage(path.parent).free < 2**20
    except OSError:
        return False


def _write_buffer(path: Path, spec, data: np.ndarray, final: Path) -> None:
    import OpenImageIO as oiio

    out = oiio.ImageOutput.create(str(path))
    if out is None:
        raise OutputError(f"{final}: OpenImageIO cannot write this format: {oiio.geterror()}")
    ok = out.open(str(path), spec) and out.write_image(np.ascontiguousarray(data))
    err = out.geterror()
    ok = out.close() and ok
    if not ok:
        raise OutputError(f"{final}: writing failed: {err or oiio.geterror() or 'unknown error (disk full?)'}")
    if path.suffix.lower() == ".png" and not _ends_with_iend(path):
        # OIIO's PNG writer reports no error when the disk fills; a PNG is
        # complete only if it ends with its IEND chunk.
        raise OutputError(f"{final}: writing failed: the file written is incomplete")


def _ends_with_iend(path: Path) -> bool:
    with open(path, "rb") as f:
        f.seek(0, os.SEEK_END)
        f.seek(max(0, f.tell() - 12))
        return f.read() == b"\x00\x00\x00\x00IEND\xaeB`\x82"


#: Scanlines handed to OpenEXR per write in :class:`StreamingEXR`: one 16-row zip
#: block per core this process may use (2 to 8), which OpenEXR compresses on its
#: own threads in parallel. One block per write (a 1024-wide band) wrote at half
#: the speed on two cores; 32 rows there were as fast as 64 or 128.
CHUNK_ROWS = 16 * max(2, min(default_threads(), 8))
#: A chunk is also kept under this many bytes (but at least 16 rows), so that
#: very wide images do not hold a large chunk.
MAX_CHUNK_BYTES = 32 * 2**20


def chunk_rows(width: int) -> int:
    """Rows per write of a :class:`StreamingEXR` ``width`` pixels wide (FRAME_CHANNELS float32 channels a pixel)."""
    by_bytes = (MAX_CHUNK_BYTES // (max(1, width) * FRAME_CHANNELS * 4)) // 16 * 16
    return min(CHUNK_ROWS, max(16, by_bytes))


class _StreamingImage:
    """What the two streaming writers share: the file opened for scanlines, bands in order."""

    path: Path
    final: Path
    next_row: int

    def _open(self, spec) -> None:
        import OpenImageIO as oiio

        self.out = oiio.ImageOutput.create(str(self.path))
        if self.out is None or not self.out.open(str(self.path), spec):
            err = self.out.geterror() if self.out is not None else oiio.geterror()
            raise OutputError(f"{self.final}: OpenImageIO cannot write this file: {err}")

    def _check_order(self, row0: int) -> None:
        if row0 != self.next_row:
            raise ValueError(f"bands must be written in order: expected row {self.next_row}, got {row0}")

    def _write_scanlines(self, row0: int, row1: int, data: np.ndarray) -> None:
        if not self.out.write_scanlines(row0, row1, 0, data):
            raise OutputError(f"{self.final}: writing failed: {self.out.geterror() or 'disk full?'}")


class StreamingEXR(_StreamingImage):
    """An EXR of every pass, written band by band, top to bottom, as bands finish.

    Bands are copied into one chunk of :func:`chunk_rows` rows, split across
    chunks where they straddle one, and OpenImageIO's ``write_scanlines`` hands
    each full chunk (and the short last one) to OpenEXR, which compresses and
    writes it in blocks of 16 scanlines: no full-resolution pass is ever held.
    Use as a context manager; the file is complete once it exits.

    Parameters
    ----------
    path : Path
        Where to write (the temporary file of an :class:`AtomicOutput`).
    width, height : int
    metadata : dict
        Header attributes, as :attr:`Frame.metadata`.
    final : Path, optional
        The name used in error messages.
    """

    def __init__(self, path: Path, width: int, height: int, metadata: dict, *, final: Path | None = None) -> None:
        self.path, self.width, self.height, self.metadata = Path(path), width, height, metadata
        self.final = final or self.path
        self.out = None
        self.next_row = 0  # the first row not yet given to write_rows
        self._written = 0  # rows handed to OpenEXR; rows _written .. next_row wait in _chunk
        self._chunk: np.ndarray | None = None  # (chunk_rows(width), width, FRAME_CHANNELS) float32, allocated once
        self._late: dict[str, float] = {}  # float attributes to patch into the header once written
        self._background = metadata.get("raycaster:background")  # see Frame.exr_channels

    def set_late_attribute(self, name: str, value: float) -> None:
        """Give the float header attribute ``name`` its value, known only after the header was written.

        ``metadata`` must hold ``name`` with a float placeholder; the value is
        written over it, in place, once the file is complete. (An EXR header
        comes before the pixels and is not compressed, and a float attribute
        has a fixed size, so this is safe where rewriting the header is not.)
        """
        if not isinstance(self.metadata.get(name), float):
            raise ValueError(f"{name}: needs a float placeholder in the metadata the header was written from")
        self._late[name] = float(value)

    def __enter__(self) -> StreamingEXR:
        import OpenImageIO as oiio

        names, _ = Frame.empty(1, 1, np.zeros(3)).exr_channels()
        spec = _spec(self.width, self.height, names, oiio.FLOAT, self.metadata)
        spec.attribute("compression", "zip")
        self._open(spec)
        return self

    def write_rows(self, row0: int, band: Frame) -> None:
        """Write ``band`` (a :class:`Frame` of whole rows) as rows ``row0 ..``; bands must come in order."""
        self._check_order(row0)
        if self._chunk is None:
            self._chunk = np.empty((min(self.height, chunk_rows(self.width)), self.width, FRAME_CHANNELS), np.float32)
        size = self._chunk.shape[0]
        done = 0
        while done < band.height:
            # Copy what fits into the chunk; a full chunk goes to OpenEXR at once.
            start = self.next_row - self._written
            take = min(size - start, band.height - done)
            band.rows(done, done + take).exr_channels(
                out=self._chunk[start : start + take], background=self._background
            )
            done += take
            self.next_row += take
            if self.next_row - self._written == size:
                self._flush()

    def _flush(self) -> None:
        if self.next_row > self._written:
            self._write_scanlines(self._written, self.next_row, self._chunk[: self.next_row - self._written])
            self._written = self.next_row

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: object) -> bool:
        try:
            if exc_type is None:
                self._flush()
        finally:
            ok = self.out.close()
        if exc_type is None and (not ok or self._written != self.height):
            raise OutputError(f"{self.final}: writing failed: {self.out.geterror() or 'incomplete image'}")
        if exc_type is None and self._late:
            self._patch_late_attributes()
        return False

    def _patch_late_attributes(self) -> None:
        with open(self.path, "r+b") as f:
            try:
                attributes = _exr_header_attributes(f.read(1 << 20))
            except ValueError as err:
                raise OutputError(f"{self.final}: cannot read back the header written: {err}") from None
            for name, value in self._late.items():
                if attributes.get(name, ("", 0, 0))[::2] != ("float", 4):
                    raise OutputError(f"{self.final}: the header written has no float attribute {name} to set")
                f.seek(attributes[name][1])
                f.write(struct.pack("<f", value))


def _exr_header_attributes(data: bytes) -> dict[str, tuple[str, int, int]]:
    """Name -> (type name, offset of the value, size of the value) of a single-part OpenEXR header.

    The layout (OpenEXR's file format): a magic number and a version field of
    4 bytes each, then attributes, each a NUL-terminated name, a NUL-terminated
    type name, a little-endian int32 size and the value; an empty name ends
    the header. Walking them, rather than searching the bytes for a name, cannot
    land inside another attribute, the offset table or the pixels.
    """
    if data[:4] != b"\x76\x2f\x31\x01":
        raise ValueError("not an OpenEXR file")
    if struct.unpack_from("<i", data, 4)[0] & 0x1000:
        raise ValueError("a multi-part file")
    found, at = {}, 8
    while True:
        end = data.index(b"\0", at)
        if end == at:
            return found
        type_end = data.index(b"\0", end + 1)
        if type_end + 5 > len(data):
            raise ValueError("the header runs past what was read")
        (size,) = struct.unpack_from("<i", data, type_end + 1)
        found[data[at:end].decode("latin-1")] = (data[end + 1 : type_end].decode("latin-1"), type_end + 5, size)
        at = type_end + 5 + size


class StreamingPNG(_StreamingImage):
    """An 8-bit sRGB PNG of one pass, written band by band, top to bottom, as bands finish.

    Each band is display-encoded as :func:`write_image` does (:func:`png_pixels`)
    and handed to OpenImageIO's ``write_scanlines``, so the file is the one
    :func:`write_image` would write, and no whole frame is held. Not for the
    ``depth`` pass, which is scaled by the depth range of the whole image. Use as
    a context manager; the file is complete once it exits.

    Parameters
    ----------
    path : Path
        Where to write (the temporary file of an :class:`AtomicOutput`).
    width, height : int
    pass_name : str
        One of :data:`PASSES` but ``depth``.
    exposure : float
        EV applied to the colour passes, as in :func:`pass_image`.
    final : Path, optional
        The name used in error messages.
    """

    def __init__(
        self, path: Path, width: int, height: int, pass_name: str, exposure: float = 0.0, *, final: Path | None = None
    ) -> None:
        if pass_name not in PASSES or pass_name == "depth":
            raise ValueError(f"StreamingPNG: pass {pass_name!r} cannot be streamed (depth needs the whole image)")
        self.path, self.width, self.height = Path(path), width, height
        self.pass_name, self.exposure = pass_name, exposure
        self.final = final or self.path
        self.out = None
        self.next_row = 0

    def __enter__(self) -> StreamingPNG:
        import OpenImageIO as oiio

        spec = _spec(self.width, self.height, ["R", "G", "B"], oiio.UINT8, {})
        spec.attribute("oiio:ColorSpace", "srgb_rec709_scene")
        self._open(spec)
        return self

    def write_rows(self, row0: int, band: Frame) -> None:
        """Write ``band`` (a :class:`Frame` of whole rows) as rows ``row0 ..``; bands must come in order."""
        self._check_order(row0)
        self._write_scanlines(
            row0, row0 + band.height, np.ascontiguousarray(png_pixels(band, self.pass_name, self.exposure))
        )
        self.next_row = row0 + band.height

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: object) -> bool:
        if exc_type is None:
            ok = self.out.close()
        else:
            # An unfinished PNG: libpng says "No IDATs written into file" on closing
            # it, straight to file descriptor 2, under the CLI's own one line. The
            # temporary file is thrown away anyway.
            with _c_stderr_silenced():
                ok = self.out.close()
        if exc_type is None:
            if not ok or self.next_row != self.height:
                raise OutputError(f"{self.final}: writing failed: {self.out.geterror() or 'incomplete image'}")
            if not _ends_with_iend(self.path):
                # As in _write_buffer: OIIO's PNG writer reports no error when the disk fills.
                raise OutputError(f"{self.final}: writing failed: the file written is incomplete")
        return False


@contextlib.contextmanager
def _c_stderr_silenced() -> Iterator[None]:
    """Send what C libraries write to file descriptor 2 to the null device, for a moment.

    For the calling thread's cleanup after a failure, once the worker threads are
    done; Python's own ``sys.stderr`` is flushed first and restored after.
    """
    sys.stderr.flush()
    try:
        saved = os.dup(2)
    except OSError:  # no stderr at all: nothing to silence
        yield
        return
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def write_image(
    frame: Frame,
    path: str | os.PathLike,
    *,
    exposure: float = 0.0,
    pass_name: str = "beauty",
    png_compression: int | None = None,
    png_filter: int | None = None,
) -> Path:
    """Write a frame to ``path`` (.exr: every pass; .png: one pass, 8-bit sRGB).

    An EXR's ``R G B`` are the beauty premultiplied over nothing when
    ``frame.metadata`` names the background (``raycaster:background``), as every
    frame :func:`raycaster.render` returns does (:meth:`Frame.exr_channels`). A
    frame built by hand without it is written as it is: right for a black
    background; otherwise set ``frame.metadata["raycaster:background"]`` first.

    Parameters
    ----------
    frame : Frame
    path : str or PathLike
        Ends in ``.exr`` or ``.png``.
    exposure : float
        EV applied to PNG output (x 2^EV); EXR stays unscaled linear.
    pass_name : str
        For PNG, which of :data:`PASSES` to write; an EXR always holds all of them.
    png_compression : int, optional
        zlib level 0-9 of a PNG; None leaves OpenImageIO's default (6). The
        pixels are the same at any level: the viewer takes 0 on loopback (a
        stored PNG, written in under 2 ms at 640 x 480) and 1 for other machines.
    png_filter : int, optional
        libpng's filter choice, as OpenImageIO's ``png:filter`` (8 none, 16 sub,
        32 up, 64 average, 128 Paeth, or a sum to choose per row); None leaves
        OpenImageIO's default. The pixels are the same with any: the viewer takes
        8 with level 0 and 32 (up) with level 1, which writes a frame in a third of
        the default's time for a file of the same size.

    Returns
    -------
    Path
        The path written. The file appears atomically (temporary file, then rename).

    Examples
    --------
    >>> import raycaster  # doctest: +SKIP
    >>> frame = raycaster.render(raycaster.load_scene("scenes/lecture.toml"))  # doctest: +SKIP
    >>> raycaster.write_image(frame, "lecture.exr")  # doctest: +SKIP
    """
    import OpenImageIO as oiio

    fmt = output_format(path)
    if pass_name not in PASSES:
        raise OutputError(f"--pass: unknown pass {pass_name!r}; use one of {', '.join(PASSES)}")
    final = Path(path)
    with AtomicOutput(final) as tmp:
        if fmt == "exr":
            names, data = frame.exr_channels(background=frame.metadata.get("raycaster:background"))
            spec = _spec(frame.width, frame.height, names, oiio.FLOAT, frame.metadata)
            spec.attribute("compression", "zip")
            _write_buffer(tmp, spec, data, final)
        else:
            _write_png(frame, tmp, final, pass_name, exposure, png_compression, png_filter)
    return final


def write_png(
    frame: Frame,
    path: str | os.PathLike,
    *,
    pass_name: str = "beauty",
    exposure: float = 0.0,
    png_compression: int | None = None,
    png_filter: int | None = None,
) -> Path:
    """The PNG :func:`write_image` writes, written straight to ``path``: for a scratch file read back at once.

    No temporary file and rename (a reader may see it half-written), so only
    for a file of one's own, as the viewer's scratch folder: the bytes are
    those of :func:`write_image` with the same arguments.
    """
    if pass_name not in PASSES:
        raise OutputError(f"--pass: unknown pass {pass_name!r}; use one of {', '.join(PASSES)}")
    path = Path(path)
    _write_png(frame, path, path, pass_name, exposure, png_compression, png_filter)
    return path


def _write_png(frame, path: Path, final: Path, pass_name, exposure, compression, png_filter) -> None:
    import OpenImageIO as oiio

    img = png_pixels(frame, pass_name, exposure)
    spec = _spec(frame.width, frame.height, ["R", "G", "B"], oiio.UINT8, {})
    spec.attribute("oiio:ColorSpace", "srgb_rec709_scene")
    if compression is not None:
        spec.attribute("png:compressionLevel", int(compression))
    if png_filter is not None:
        spec.attribute("png:filter", int(png_filter))
    _write_buffer(path, spec, img, final)
