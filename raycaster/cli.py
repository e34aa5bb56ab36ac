"""The ``raycaster`` command: parse arguments, call the library, map errors to exit codes.

Exit status: 0 success, 1 a ``diff`` over its thresholds, 2 bad input (scene,
mesh, output path, arguments), 130 interrupted (Ctrl-C). The library never
prints or exits; this module alone does.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

EXIT_OK = 0
EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130


class _ArgumentParser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, status 2, as for any bad input
        self.exit(EXIT_BAD_INPUT, f"error: {message}\n")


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
    parser = _ArgumentParser(
        prog="raycaster", description="Ray cast scenes with the lecture's local illumination model."
    )
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_ArgumentParser)

    r = sub.add_parser("render", help="render a scene file to EXR or PNG")
    r.add_argument("scene", help="scene file (.toml)")
    r.add_argument("-o", "--output", help="output .exr or .png (default: <scene stem>.exr here)")
    r.add_argument("--width", type=_positive_int, help="override [image] width")
    r.add_argument("--height", type=_positive_int, help="override [image] height")
    r.add_argument("--samples", type=_positive_int, help="override [image] samples per pixel")
    r.add_argument("--threads", type=_positive_int, help="worker threads (default: all cores)")
    r.add_argument("--exposure", type=_finite_float, default=0.0, help="PNG exposure in EV (x 2^EV)")
    r.add_argument(
        "--pass",
        dest="pass_name",
        default="beauty",
        choices=("beauty", "ambient", "diffuse", "specular", "normal", "depth"),
        help="for PNG: write this pass alone",
    )
    r.add_argument("-q", "--quiet", action="store_true", help="no progress bar and no summary")
    return parser


class _Progress:
    """A tqdm bar on stderr that appears only once a render has run about a second."""

    def __init__(self, total: int, quiet: bool) -> None:
        self.bar = None
        if not quiet:
            from tqdm import tqdm

            self.bar = tqdm(total=total, unit="row", delay=1.0, leave=False, file=sys.stderr, dynamic_ncols=True)

    def __call__(self, done: int, total: int) -> None:
        if self.bar is not None:
            self.bar.update(done - self.bar.n)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _render(args: argparse.Namespace) -> int:
    from .film import output_format, write_image
    from .parser import load_scene
    from .render import default_threads, render

    scene_path = Path(args.scene)
    out = Path(args.output) if args.output else Path.cwd() / f"{scene_path.stem}.exr"
    output_format(out)  # fail on a bad extension before spending time rendering
    if not (out.parent if str(out.parent) else Path(".")).is_dir():
        from .film import OutputError

        raise OutputError(f"{out}: the output directory {out.parent} does not exist")
    scene = load_scene(scene_path)
    width = args.width or scene.image.width
    height = args.height or scene.image.height
    samples = args.samples or scene.image.samples
    threads = args.threads or default_threads()
    progress = _Progress(height, args.quiet)
    start = time.perf_counter()
    try:
        frame = render(scene, width, height, samples, threads, progress=progress)
    finally:
        progress.close()
    seconds = time.perf_counter() - start
    write_image(frame, out, exposure=args.exposure, pass_name=args.pass_name)
    if not args.quiet:
        rays = width * height * samples
        print(
            f"{out}: {width}x{height}, {samples} spp, {threads} threads, "
            f"{seconds:.2f} s, {rays / seconds / 1e6:.2f} Mrays/s",
            file=sys.stderr,
        )
    return EXIT_OK


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    from .errors import SceneError

    try:
        if args.command == "render":
            return _render(args)
        parser.error(f"unknown command {args.command!r}")
    except SceneError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("interrupted: no output written", file=sys.stderr)
        return EXIT_INTERRUPTED
    except MemoryError:
        print("error: out of memory; lower the resolution or samples", file=sys.stderr)
        return EXIT_BAD_INPUT
    return EXIT_OK


def entry_point() -> None:
    """The console script."""
    sys.exit(main())


if __name__ == "__main__":
    entry_point()
