"""The ``raycaster`` command: parse arguments, call the library, map errors to exit codes.

Exit status: 0 success, 1 a ``diff`` over its thresholds, 2 bad input (scene,
mesh, output path, arguments), 128 + the signal's number when stopped by one:
130 Ctrl-C (SIGINT), 143 SIGTERM, 129 SIGHUP. A stopped render leaves no output
file, not even a temporary one. The library never prints or exits; this module
alone does.
"""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

from .cli_startup import _FINISHED, STOP_SIGNALS, install_early_stop

EXIT_OK = 0
EXIT_DIFFERENT = 1
EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 128 + signal.SIGINT  # Ctrl-C; SIGTERM and SIGHUP give 128 + theirs (STOP_SIGNALS)


class _Stopped(KeyboardInterrupt):
    """Raised in the main thread by a stop signal (SIGINT, SIGTERM, SIGHUP), so that the render unwinds as on Ctrl-C."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


def _raise_stopped(signum: int, frame: object) -> None:
    raise _Stopped(signum)


class _ArgumentParser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, status 2, as for any bad input
        self.exit(EXIT_BAD_INPUT, f"error: {message} (see {self.prog} --help)\n")


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {value}")
    return value


def _finite_float(text: str) -> float:
    import math

    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def build_parser() -> argparse.ArgumentParser:
    from . import __version__
    from .film import PASSES
    from .framing import UP_AXES, VIEWS

    parser = _ArgumentParser(
        prog="raycaster",
        description="Ray cast scenes with the lecture's local illumination model.",
        epilog="Exit status: 0 done, 1 a diff over its thresholds, 2 bad input, "
        "128 + the signal's number when stopped (130 Ctrl-C, 143 SIGTERM, 129 SIGHUP).",
    )
    parser.add_argument("--version", action="version", version=f"raycaster {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_ArgumentParser)

    r = sub.add_parser("render", help="render a scene file to EXR or PNG")
    r.add_argument(
        "scene", help="scene file (.toml, or glTF 2.0 .gltf/.glb), or a mesh file (.obj, .ply, .stl, .off) to frame"
    )
    r.add_argument("-o", "--output", help="output .exr or .png (default: <scene stem>.exr here)")
    r.add_argument("--width", type=_positive_int, help="override [image] width")
    r.add_argument("--height", type=_positive_int, help="override [image] height")
    r.add_argument("--samples", type=_positive_int, help="override [image] samples per pixel")
    r.add_argument("--threads", type=_positive_int, help="worker threads (default: all cores)")
    r.add_argument("--exposure", type=_finite_float, help="PNG exposure in EV (x 2^EV; default 0)")
    r.add_argument(
        "--pass",
        dest="pass_name",
        default="beauty",
        choices=PASSES,
        help="for PNG: write this pass alone",
    )
    r.add_argument("-q", "--quiet", action="store_true", help="no progress bar and no summary")
    r.add_argument("--camera", help="glTF only: which camera (index into cameras, or a camera or node name)")
    _view_arguments(r, VIEWS, UP_AXES)
    r.add_argument(
        "--print-scene",
        nargs="?",
        const="-",
        metavar="FILE",
        help="write the TOML scene this render would use to FILE (mesh paths relative to it), "
        "or to stdout (absolute paths), and render nothing",
    )
    from .cli_sequence import add_arguments as add_sequence_arguments

    add_sequence_arguments(r, _positive_int, _finite_float)  # --sweep, --turntable, --scheduler, ...

    p = sub.add_parser("probe", help="print the shading of one pixel's ray, term by term")
    p.add_argument("scene", help="scene file (.toml, .gltf or .glb)")
    p.add_argument("row", nargs="?", type=int, help="pixel row (0 at the top)")
    p.add_argument("col", nargs="?", type=int, help="pixel column (0 at the left)")
    p.add_argument("--pixel", nargs=2, type=int, metavar=("ROW", "COL"), help="the pixel, instead of ROW COL")
    p.add_argument("--width", type=_positive_int, help="override [image] width (probe a render of this size)")
    p.add_argument("--height", type=_positive_int, help="override [image] height")
    p.add_argument("--camera", help="glTF only: which camera")
    _view_arguments(p, VIEWS, UP_AXES)
    p.add_argument("--json", action="store_true", help="print JSON instead of text")

    d = sub.add_parser("diff", help="compare two images, like OIIO's idiff (exit 1 over the thresholds)")
    d.add_argument("a", help="first image (the reference for FLIP)")
    d.add_argument("b", help="second image")
    d.add_argument("-o", "--output", help="write |A - B| to this .exr (or .png)")
    d.add_argument("--channels", default="R,G,B", help="comma-separated channels to compare (default R,G,B)")
    d.add_argument("--fail", type=_finite_float, default=None, help="a pixel fails over this error (0.004)")
    d.add_argument("--failpercent", type=_finite_float, default=None, help="allowed %% of failing pixels (0.02)")
    d.add_argument("--hardfail", type=_finite_float, default=None, help="no pixel may exceed this error (0.012)")
    d.add_argument("--json", action="store_true", help="print JSON instead of text")

    v = sub.add_parser(
        "view", help="a live view of a scene in the browser: edit lights, materials, camera; probe pixels"
    )
    v.add_argument("scene", help="scene file (.toml), or a mesh file (.obj, .ply, .stl, .off) to frame")
    v.add_argument("--port", type=_port, default=8765, help="port to listen on (default 8765; 0: any free one)")
    v.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1, this machine only)")
    v.add_argument("--no-browser", action="store_true", help="do not open the page in the default browser")
    v.add_argument("--width", type=_positive_int, help="mesh files: the framed scene's [image] width")
    v.add_argument("--height", type=_positive_int, help="mesh files: the framed scene's [image] height")
    _view_arguments(v, VIEWS, UP_AXES)
    v.set_defaults(camera=None)
    return parser


def _port(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a port number, got {text!r}") from None
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"expected a port number from 0 to 65535, got {value}")
    return value


def _view_arguments(parser: argparse.ArgumentParser, views, ups) -> None:
    parser.add_argument(
        "--view",
        choices=views,
        help="mesh and glTF files: frame the whole mesh from this side (default iso: front, above, right; "
        "a glTF file's own camera otherwise)",
    )
    parser.add_argument("--up", choices=ups, help="mesh and glTF files: the up axis the views are named in (default y)")


def _document(args: argparse.Namespace):
    """The scene file's tables (:class:`raycaster.edits.SceneDocument`) for a TOML or mesh file; None for glTF."""
    from .edits import SceneDocument
    from .errors import SceneError
    from .meshview import DIRECT_SUFFIXES, mesh_document

    path = Path(args.scene)
    suffix = path.suffix.lower()
    if suffix in (".gltf", ".glb"):
        return None
    if suffix in DIRECT_SUFFIXES:
        if args.camera is not None:
            raise SceneError(f"--camera: only for glTF scenes; {path} is a mesh, framed from --view")
        return mesh_document(path, width=args.width, height=args.height, view=args.view or "iso", up=args.up or "y")
    for flag in ("camera", "view", "up"):
        if getattr(args, flag, None) is not None:
            what = "glTF scenes" if flag == "camera" else "mesh and glTF files"
            raise SceneError(f"--{flag}: only for {what}; {path} sets its camera in [camera]")
    return SceneDocument.from_file(path)


def _load(args: argparse.Namespace):
    """The scene named on the command line; glTF and mesh files take the size, camera and view options."""
    path = Path(args.scene)
    if path.suffix.lower() in (".gltf", ".glb"):
        from .gltf import load_gltf_scene

        camera = args.camera
        if camera is not None and camera.isdigit():
            camera = int(camera)
        return load_gltf_scene(
            path, width=args.width, height=args.height, camera=camera, require_triangles=True,
            view=args.view, up=args.up or "y",
        )  # fmt: skip
    return _document(args).scene()


def _print_scene(args: argparse.Namespace) -> int:
    """``render --print-scene``: the scene file this render would use, to stdout or a file; no render."""
    from .errors import SceneError
    from .film import AtomicOutput, refuse_inputs
    from .meshview import scene_text
    from .schedule import render_settings

    doc = _document(args)
    if doc is None:
        raise SceneError(f"--print-scene: {args.scene} is a glTF scene; its cameras and lights have no TOML form here")
    scene = doc.scene()
    # The size the render would take (one side alone keeps the scene's aspect), written in.
    width, height, _, _ = render_settings(scene, None, args.width, args.height, args.samples, 1)
    edits = {"image.width": width, "image.height": height}
    if args.samples is not None:
        edits["image.samples"] = args.samples
    doc.data = doc.with_values(edits)
    if args.print_scene == "-":
        sys.stdout.write(scene_text(doc))
        return EXIT_OK
    out = Path(args.print_scene)
    if out.is_dir():
        raise SceneError(f"--print-scene: {out} is a directory; give a file name ending in .toml")
    if not (out.parent if str(out.parent) else Path(".")).is_dir():
        raise SceneError(f"--print-scene: the directory of {out} does not exist")
    refuse_inputs(out, _scene_inputs(scene), "an input of this scene")
    text = scene_text(doc, out)
    with AtomicOutput(out) as tmp:
        tmp.write_text(text, encoding="utf-8")
    if not args.quiet:
        print(f"{out}: the scene of {args.scene}", file=sys.stderr)
    return EXIT_OK


class _Progress:
    """A tqdm bar on stderr that appears only once a render has run about a second."""

    def __init__(self, total: int, quiet: bool) -> None:
        self.bar = None
        if not quiet:
            from tqdm import tqdm

            self.bar = tqdm(
                total=total, unit="row", delay=1.0, leave=False, file=sys.stderr, dynamic_ncols=True, disable=None
            )  # disable=None: no bar when stderr is not a terminal (a log keeps one clean line)

    def __call__(self, done: int, total: int) -> None:
        if self.bar is not None:
            self.bar.update(done - self.bar.n)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


@contextlib.contextmanager
def _status(text: str, quiet: bool, *, after: float = 1.0) -> Iterator[None]:
    """``text`` and the seconds so far on stderr while a slow step runs, then cleared.

    For the steps before the progress bar can count rows: loading a large mesh,
    building its BVH. Shown only on a terminal, and only once the step has taken
    ``after`` seconds, as the bar is; nothing is left behind on the screen.
    """
    if quiet or not sys.stderr.isatty():
        yield
        return
    done = threading.Event()
    shown = threading.Event()
    start = time.monotonic()

    def show() -> None:
        while not done.wait(after if not shown.is_set() else 0.5):
            shown.set()
            try:
                sys.stderr.write(f"\r{text}... {time.monotonic() - start:.0f} s")
                sys.stderr.flush()
            except OSError:  # the terminal has gone (SIGHUP)
                return

    worker = threading.Thread(target=show, name="raycaster-status", daemon=True)
    worker.start()
    try:
        yield
    finally:
        done.set()
        worker.join()
        if shown.is_set():
            # Back to the line's start, and clear it.
            _quietly(lambda: (sys.stderr.write("\r\x1b[K"), sys.stderr.flush()))


class _Stops:
    """What :func:`_signals_cancel` hands its caller: the signals received, and the cancel event they set."""

    def __init__(self) -> None:
        self.cancel = threading.Event()
        self.received: list[int] = []
        #: While True, a second signal raises at once (see _signals_cancel).
        self.insist_raises = True

    def stop_if_asked(self) -> None:
        """Raise :class:`_Stopped` if a stop signal has come: call where stopping is safe."""
        if self.received:
            raise _Stopped(self.received[0])


@contextlib.contextmanager
def _signals_cancel() -> Iterator[_Stops]:
    """While inside, a stop signal sets :attr:`_Stops.cancel` instead of raising where it lands.

    The caller checks (:meth:`_Stops.stop_if_asked`) where stopping is safe, and
    the bands check ``cancel`` too, so the render unwinds from its own loop,
    where every file is closed and the temporary output removed. An exception
    raised wherever the signal lands is not safe: inside an output file's set-up
    it can skip the clean-up; inside OpenImageIO's import its bindings abort the
    process; trimesh's import catches it and carries on, so the signal is lost.

    A step between checks can be long (a 5 M-triangle mesh loads in about 20 s),
    so a second signal while :attr:`_Stops.insist_raises` is true (no output file
    open yet) raises at once, as an impatient user means it to.
    """
    stops = _Stops()

    def handler(signum: int, frame: object) -> None:
        stops.received.append(signum)
        stops.cancel.set()
        if stops.insist_raises and len(stops.received) > 1:
            raise _Stopped(stops.received[0])

    if threading.current_thread() is not threading.main_thread():
        yield stops
        return
    previous = {}
    try:
        # One at a time, each recorded as soon as it is in, so that the finally
        # puts back every handler that was replaced, whenever a signal lands.
        for sig in STOP_SIGNALS:
            previous[sig] = signal.getsignal(sig)
            signal.signal(sig, handler)
        yield stops
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


#: Worker threads of :func:`_stoppable` not seen to end (abandoned to a stop
#: signal): :func:`entry_point` ends the process without waiting for them.
_ABANDONED: list[threading.Thread] = []


def _stoppable(stops: _Stops, fn, *args, **kwargs):
    """``fn(*args, **kwargs)`` in a worker thread, while this (the main) thread waits for it or a stop signal.

    For the steps before any output file is open: parsing, loading meshes,
    building the BVH, decoding images. Python runs signal handlers in the main
    thread only, between bytecodes, so a long step in the main thread (a
    trimesh parse, a large sort, Embree's build in C, ``open`` of a FIFO no one
    writes to) held a signal for minutes. Waiting here in steps of 0.05 s, the
    main thread raises :class:`_Stopped` within that of the signal. The worker
    is left to run (a daemon thread: it holds no file open for writing), and
    :func:`entry_point` ends the process without waiting for it.
    """
    if threading.current_thread() is not threading.main_thread():
        return fn(*args, **kwargs)
    result: list = []
    failure: list[BaseException] = []

    def work() -> None:
        try:
            result.append(fn(*args, **kwargs))
        except BaseException as exc:  # handed to the main thread, which raises it
            failure.append(exc)

    worker = threading.Thread(target=work, name="raycaster-load", daemon=True)
    # Listed until it has ended, so that however this thread leaves (a second
    # signal raises inside join), entry_point knows it may still be running.
    _ABANDONED.append(worker)
    worker.start()
    while worker.is_alive():
        if stops.received:
            raise _Stopped(stops.received[0])
        worker.join(0.05)
    _ABANDONED.remove(worker)
    if failure:
        raise failure[0].with_traceback(None)
    stops.stop_if_asked()
    return result[0]


@contextlib.contextmanager
def _native_stderr_quiet() -> Iterator[None]:
    """File descriptor 2 sent to /dev/null while native code that prints there runs.

    libpng writes ``libpng error: ...`` to stderr itself when a PNG is cut
    short, ahead of the one line that says so (with OpenImageIO's own words for
    it). Python's ``sys.stderr`` is untouched; it writes through the same
    descriptor, so nothing is printed inside this block.
    """
    import os

    try:
        saved = os.dup(2)
        null = os.open(os.devnull, os.O_WRONLY)
    except OSError:
        yield
        return
    try:
        sys.stderr.flush()
        os.dup2(null, 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(null)


def _quietly(close) -> None:
    """``close()``, ignoring a terminal that has gone (SIGHUP: writes to it fail with EIO)."""
    try:
        close()
    except OSError:
        pass


def _too_large(args: argparse.Namespace, exc: Exception) -> Exception:
    """A render too large for memory, named by where its size came from: the file's keys or the flags."""
    from .errors import SceneError
    from .parser import MESH_SCENE_SUFFIXES

    # glTF and mesh files have no [image] table: their sizes are the defaults, or follow the other side.
    no_table = Path(args.scene).suffix.lower() in (".gltf", ".glb", *MESH_SCENE_SUFFIXES)
    keys = [
        f"--{key}" if getattr(args, key) else (f"the default {key} (--{key} sets it)" if no_table else f"image.{key}")
        for key in ("width", "height", "samples")
    ]
    return SceneError(f"{args.scene}: {', '.join(keys)}: {exc.detail}")


def _scene_inputs(scene):
    """Every file the scene was read from: its own, its meshes, and what those reference."""
    from .meshes import referenced_files
    from .shapes import Mesh

    if scene.path is not None:
        yield scene.path
    seen = set()
    for obj in scene.objects:
        if isinstance(obj.shape, Mesh) and id(obj.shape) not in seen:
            seen.add(id(obj.shape))
            yield from referenced_files(obj.shape.path)


def _render(args: argparse.Namespace) -> int:
    if args.print_scene is not None:
        return _print_scene(args)
    from . import cli_sequence

    if cli_sequence.wanted(args):
        return cli_sequence.run(args)
    from .film import OutputError, check_output, refuse_inputs
    from .geometry import prepare
    from .options import RenderOptions
    from .resources import TooLargeError, check_render_memory
    from .schedule import render_settings, render_to_file

    scene_path = Path(args.scene)
    if args.output == "":
        raise OutputError("-o: the output path is empty")
    out = Path(args.output) if args.output is not None else Path.cwd() / f"{scene_path.stem}.exr"
    # The extension, the directory, not a directory itself: before any work.
    fmt = check_output(out, args.pass_name)
    if fmt == "exr" and args.pass_name != "beauty":
        raise OutputError(f"--pass {args.pass_name}: only for PNG output; {out} will hold every pass as EXR layers")
    if fmt == "exr" and args.exposure is not None:
        raise OutputError(f"--exposure: only for PNG output; {out} stores the linear values, unscaled")
    refuse_inputs(out, [scene_path], "the scene file")
    progress = None
    with _signals_cancel() as stops:
        try:
            from .kernels import warm_up

            warm_up()
            with _status(f"loading {scene_path.name}", args.quiet):
                scene = _stoppable(stops, _load, args)
            refuse_inputs(out, _scene_inputs(scene), "an input of this render")
            options = RenderOptions(threads=args.threads)
            width, height, samples, threads = render_settings(
                scene, None, args.width, args.height, args.samples, args.threads, options
            )
            # Bands stream into the file as they finish: no whole frame in memory
            # (but for a PNG of the depth pass, which is scaled over the whole image).
            in_memory = fmt == "png" and args.pass_name == "depth"
            try:
                check_render_memory(
                    width, height, samples, threads=threads, band_pixels=options.band_pixels, streaming=not in_memory
                )
            except TooLargeError as exc:
                raise _too_large(args, exc) from None
            start = time.perf_counter()
            with _status("tessellating and building the BVH", args.quiet):
                # The BVH is built here, under the status line; render_to_file
                # finds it in the scene's cache.
                _stoppable(stops, prepare, scene, width, height, options=options)
            progress = _Progress(height, args.quiet)
            stops.insist_raises = False  # from here on a file is open: only the bands' own checks stop it
            render_to_file(
                scene, out, width, height, samples, threads, options=options, progress=progress, cancel=stops.cancel,
                exposure=args.exposure or 0.0, pass_name=args.pass_name,
            )  # fmt: skip
            # The file is complete and in place: a signal from here on must not say otherwise.
            args.status_if_stopped = EXIT_OK
        except KeyboardInterrupt:
            if stops.received:  # the bands stopped for a signal: say which
                raise _Stopped(stops.received[0]) from None
            raise
        finally:
            if progress is not None:
                _quietly(progress.close)
        # Still inside: a signal now, with the file in place, must not say "no output written".
        seconds = time.perf_counter() - start
        if not args.quiet:
            rays = width * height * samples
            print(
                f"{out}: {width}x{height}, {samples} spp, {threads} thread{'s' if threads != 1 else ''}, "
                f"{seconds:.2f} s, {rays / seconds / 1e6:.3g} Mrays/s",
                file=sys.stderr,
            )
    return EXIT_OK


def _probe(args: argparse.Namespace) -> int:
    import json

    from .probe import format_probe, probe_dict, probe_pixel

    if args.pixel is not None and args.row is None:
        row, col = args.pixel
    elif args.pixel is None and args.row is not None and args.col is not None:
        row, col = args.row, args.col
    else:
        from .errors import SceneError

        raise SceneError("probe: give the pixel as ROW COL or as --pixel ROW COL (one of the two)")
    with _signals_cancel() as stops:
        scene = _stoppable(stops, _load, args)
        probe = _stoppable(stops, probe_pixel, scene, row, col, width=args.width, height=args.height)
        print(json.dumps(probe_dict(probe), indent=2) if args.json else format_probe(probe))
    return EXIT_OK


def _diff(args: argparse.Namespace) -> int:
    import json

    from . import imagediff

    channels = tuple(c.strip() for c in args.channels.split(",") if c.strip())
    if not channels:
        from .errors import SceneError

        raise SceneError("--channels: expected channel names such as R,G,B")
    if args.output is not None:
        from .film import OutputError, output_format, refuse_inputs

        if args.output == "":
            raise OutputError("-o: the output path is empty")
        output_format(args.output)  # a bad extension fails before the comparison
        refuse_inputs(args.output, [args.a, args.b], "an image being compared")
    thresholds = {
        "fail": imagediff.DEFAULT_FAIL if args.fail is None else args.fail,
        "fail_percent": imagediff.DEFAULT_FAIL_PERCENT if args.failpercent is None else args.failpercent,
        "hard_fail": imagediff.DEFAULT_HARD_FAIL if args.hardfail is None else args.hardfail,
    }
    with _signals_cancel() as stops, _native_stderr_quiet():
        result, difference = _stoppable(stops, imagediff.compare_files, args.a, args.b, channels=channels, **thresholds)
        if args.output is not None:
            stops.insist_raises = False  # the difference image is being written: let it finish or fail whole
            imagediff.write_difference(args.output, difference, channels)
        # Decided, and any output complete: a signal from here on must not say otherwise.
        args.status_if_stopped = EXIT_OK if result.passed else EXIT_DIFFERENT
    if args.json:
        data = {k: (None if isinstance(v, float) and v != v else v) for k, v in result.as_dict().items()}
        data["psnr"] = None if result.psnr == float("inf") else result.psnr
        print(json.dumps({"a": args.a, "b": args.b, "channels": list(channels), **data}, indent=2))
    else:
        h, w, _ = difference.shape
        print(f"{args.a} vs {args.b}: {w}x{h}, channels {','.join(channels)}")
        print(result.summary())
    return EXIT_OK if result.passed else EXIT_DIFFERENT


@contextlib.contextmanager
def _warnings_printed() -> Iterator[None]:
    """Each :class:`~raycaster.errors.RaycasterWarning` printed as one line, ``warning: <message>``, on stderr.

    Every one, each time (the library's default filter would show a repeated
    message once); other warnings are shown as Python shows them.
    """
    import warnings

    from .errors import RaycasterWarning

    with warnings.catch_warnings():
        warnings.simplefilter("always", RaycasterWarning)
        shown = warnings.showwarning

        def show(message, category, filename, lineno, file=None, line=None) -> None:
            if issubclass(category, RaycasterWarning):
                _quietly(lambda: print(f"warning: {message}", file=sys.stderr))
            else:
                shown(message, category, filename, lineno, file, line)

        warnings.showwarning = show
        yield


def _view(args: argparse.Namespace) -> int:
    """``raycaster view``: serve the scene's page until a stop signal (then 128 + its number, 130 for Ctrl-C)."""
    import warnings

    from .errors import RaycasterWarning, SceneError

    try:
        from .viewer.server import ViewerServer
        from .viewer.state import ViewerState
    except ImportError as exc:
        raise SceneError(
            f"view: needs the viewer extra ({exc.name} is not installed): pip install 'raycaster[viewer]'"
        ) from None
    with _warnings_printed():
        # Once per message, not per frame: a drag renders tens of frames a second.
        warnings.simplefilter("default", RaycasterWarning)
        with _signals_cancel() as stops:
            doc = _stoppable(stops, _document, args)
            if doc is None:
                raise SceneError(f"{args.scene}: the viewer edits key paths of a TOML scene file; a glTF file has none")
            state = _stoppable(stops, ViewerState, doc)
        server = ViewerServer(state, host=args.host, port=args.port)
        print(f"raycaster view: {server.url}  (Ctrl-C stops it)", flush=True)
        signum = server.run(open_browser=not args.no_browser)
    if signum is not None:
        _quietly(lambda: print(f"{STOP_SIGNALS.get(signum, 'stopped')}: the viewer has stopped", file=sys.stderr))
        args.status_if_stopped = 128 + signum
        return 128 + signum
    return EXIT_OK


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    from .errors import SceneError

    # SIGTERM and SIGHUP would otherwise kill the process where it stands and
    # leave the temporary output file behind; as exceptions they unwind it.
    previous = {}
    _FINISHED.clear()
    try:
        if threading.current_thread() is threading.main_thread():
            # SIGINT too: the command's own early handler (install_early_stop) ends the process.
            for sig in STOP_SIGNALS:
                previous[sig] = signal.getsignal(sig)
                signal.signal(sig, _raise_stopped)
        if args.command == "render":
            with _warnings_printed():
                return _render(args)
        if args.command == "probe":
            with _warnings_printed():
                return _probe(args)
        if args.command == "diff":
            return _diff(args)
        if args.command == "view":
            return _view(args)
        parser.error(f"unknown command {args.command!r}")
    except SceneError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt as exc:
        if getattr(args, "status_if_stopped", None) is not None:
            return args.status_if_stopped  # the output was complete before the signal came
        signum = getattr(exc, "signum", signal.SIGINT)
        _quietly(lambda: print(f"{STOP_SIGNALS[signum]}: no output written", file=sys.stderr))
        return 128 + signum
    except MemoryError:
        print("error: out of memory; lower the resolution or samples", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as exc:  # a file system fault the library did not foresee: still one line
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"error: {where}{exc.strerror or exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    finally:
        _FINISHED.set()  # the answer is decided: a late signal must not change it (see _early_stop)
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return EXIT_OK


def entry_point() -> None:
    """The console script (and ``python -m raycaster.cli``)."""
    install_early_stop()  # raycaster/__init__.py has already, for this command; harmless twice
    status = main()
    if any(worker.is_alive() for worker in _ABANDONED):
        # A step abandoned to a signal is still running in a worker thread: do
        # not wait for it, nor let interpreter shutdown meet it half way.
        import os

        _quietly(sys.stdout.flush)
        _quietly(sys.stderr.flush)
        os._exit(status)
    sys.exit(status)


if __name__ == "__main__":
    entry_point()
