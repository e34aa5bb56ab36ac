"""``raycaster render SCENE --sweep KEY=VALUES ... | --turntable N``: the command line of a sequence.

:func:`add_arguments` adds the options to the ``render`` subcommand;
:func:`wanted` says whether a parsed command asks for a sequence, and
:func:`run` runs it with :func:`raycaster.render_sequence`, with one progress
bar over frames and a summary line. Bad input is one line and status 2, as for
any render; Ctrl-C cancels the outstanding frames and exits 130, leaving only
whole frames (each listed in ``manifest.jsonl``: ``--resume`` renders the rest).
"""

from __future__ import annotations

import argparse
import sys
import warnings


def _sweep(text: str) -> tuple[str, str]:
    key, eq, values = text.partition("=")
    if not eq or not key.strip() or not values.strip():
        raise argparse.ArgumentTypeError(f"expected KEY=VALUES, such as materials.m.shininess=[1,5,20], got {text!r}")
    return key.strip(), values.strip()


def _axis(text: str) -> tuple[float, float, float]:
    import math

    try:
        parts = tuple(float(p) for p in text.replace(" ", "").strip("[]()").split(","))
    except ValueError:
        parts = ()
    if len(parts) != 3 or not all(math.isfinite(p) for p in parts) or not any(parts):
        raise argparse.ArgumentTypeError(f"expected three numbers X,Y,Z, not all 0, got {text!r}")
    return parts


def add_arguments(r: argparse.ArgumentParser, positive_int, finite_float) -> None:
    """The sequence options of ``raycaster render``."""
    g = r.add_argument_group("sequences (docs/sequences.md)")
    g.add_argument(
        "--sweep", action="append", type=_sweep, metavar="KEY=VALUES", default=None,
        help="a key path of the scene file and its values, a TOML array [1,5,20] or START:STOP:COUNT; "
        "several form their product, the first slowest; -o then uses {i} and each key's last name",
    )  # fmt: skip
    g.add_argument("--turntable", type=positive_int, metavar="N", help="N frames of the camera orbiting its look_at")
    g.add_argument("--turntable-axis", type=_axis, metavar="X,Y,Z", help="the orbit's axis (default: camera up)")
    g.add_argument(
        "--scheduler", metavar="sync|local|tcp://HOST:PORT",
        help="where frames render: this process, a local Dask cluster (the default for several frames), "
        "or a running Dask scheduler",
    )  # fmt: skip
    g.add_argument("--workers", type=positive_int, help="--scheduler local: worker processes (default: one per core)")
    g.add_argument("--resume", action="store_true", help="render only the frames manifest.jsonl does not hold")
    g.add_argument("--contact-sheet", metavar="SHEET.png", help="also tile the frames, labelled, on this PNG")
    g.add_argument(
        "--timeout", type=finite_float, default=10.0, help="seconds to reach a tcp:// scheduler (default 10)"
    )


def wanted(args: argparse.Namespace) -> bool:
    """Whether ``args`` asks for a sequence."""
    return bool(getattr(args, "sweep", None)) or getattr(args, "turntable", None) is not None


def _refuse_single_options(args: argparse.Namespace) -> None:
    from .errors import SceneError

    if args.camera is not None:
        raise SceneError("--camera: only for glTF scenes; a sequence edits a TOML scene file")
    if args.output is None:
        raise SceneError("-o: a sequence needs an output pattern with {i}, such as -o 'out/frame_{i:04d}.exr'")
    if args.workers is not None and args.scheduler not in (None, "local"):
        raise SceneError(f"--workers: only for --scheduler local (the workers of {args.scheduler} are its own)")
    if args.output.lower().endswith(".exr"):
        if args.pass_name != "beauty":
            raise SceneError(f"--pass {args.pass_name}: only for PNG output; EXR frames hold every pass as layers")
        if args.exposure is not None:
            raise SceneError("--exposure: only for PNG output; EXR frames store the linear values, unscaled")


def run(args: argparse.Namespace) -> int:
    """Render the sequence ``args`` asks for; the exit status."""
    from . import cli
    from .edits import parse_values
    from .errors import RaycasterWarning
    from .sequence import render_sequence

    _refuse_single_options(args)
    # A TOML file's tables, or those of a mesh file framed as a single render
    # frames it (cli._document); a glTF file has none, and render_sequence says so.
    doc = cli._document(args)
    scene = doc if doc is not None else args.scene
    sweeps = [(key, parse_values(values, key=key)) for key, values in (args.sweep or [])]
    if args.scheduler is not None and args.scheduler != "sync" and args.scheduler != "local":
        if not args.scheduler.startswith("tcp://"):
            from .errors import SceneError

            raise SceneError(f"--scheduler: expected sync, local or tcp://HOST:PORT, got {args.scheduler!r}")
    bar = None
    written = [0, 0]

    def progress(done: int, total: int) -> None:
        nonlocal bar
        written[:] = [done, total]
        if args.quiet:
            return
        if bar is None:
            from tqdm import tqdm

            bar = tqdm(total=total, unit="frame", leave=False, file=sys.stderr, dynamic_ncols=True, disable=None)
        bar.update(done - bar.n)

    with cli._signals_cancel() as stops, warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RaycasterWarning)
        try:
            result = render_sequence(
                scene, sweeps, args.output, turntable=args.turntable, turntable_axis=args.turntable_axis,
                scheduler=args.scheduler, workers=args.workers, threads=args.threads, resume=args.resume,
                width=args.width, height=args.height, samples=args.samples, pass_name=args.pass_name,
                exposure=args.exposure or 0.0, contact_sheet=args.contact_sheet, timeout=args.timeout,
                progress=progress, cancel=stops.cancel,
            )  # fmt: skip
        except KeyboardInterrupt:
            signum = stops.received[0] if stops.received else 2
            cli._quietly(bar.close if bar is not None else lambda: None)
            done, total = written
            cli._quietly(
                lambda: print(
                    f"{cli.STOP_SIGNALS[signum]}: stopped; {done} of {total} frames written "
                    "(manifest.jsonl lists them; --resume renders the rest)",
                    file=sys.stderr,
                )
            )
            args.status_if_stopped = 128 + signum
            return 128 + signum
        finally:
            if bar is not None:
                cli._quietly(bar.close)
            for w in caught:
                if issubclass(w.category, RaycasterWarning):
                    print(f"warning: {w.message}", file=sys.stderr)
                else:
                    warnings.showwarning(w.message, w.category, w.filename, w.lineno)
        args.status_if_stopped = 0
        if not args.quiet:
            print(f"{args.output}: {result.summary()}", file=sys.stderr)
    return 0
