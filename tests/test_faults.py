"""Faults outside the scene file: too little memory, unwritable or full disks, Ctrl-C.

Each fault is produced for real where this machine allows it (a subprocess as a
user who may not write, a tiny tmpfs that fills up, SIGINT to a rendering
process) and skipped, saying why, where it does not.
"""

from __future__ import annotations

import ctypes
import errno
import os
import re
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from conftest import SCENES

import raycaster
from raycaster import cli, film, resources
from raycaster.errors import SceneError
from raycaster.parser import parse_scene
from raycaster.schedule import render, render_settings, render_to_file

TINY = {
    "image": {"width": 16, "height": 8},
    "objects": [{"shape": "sphere", "radius": 1}],
    "camera": {"eye": [0, 0, 5]},
}


# -- memory ---------------------------------------------------------------------------


def test_estimate_counts_the_frame_and_the_bands_in_flight():
    # 100 x 10 pixels, 4 samples: rows of 400 rays, 40 rows per 16384-ray band, so
    # one band holds the whole image (4000 rays); two threads cannot share it.
    # The frame: 19 float32 channels (colour 3, alpha, depth, normal 3, ambient 3,
    # diffuse 3, specular 3, uv 2), and the EXR writer's interleaved copy of them.
    channels = sum(a.shape[-1] if a.ndim == 3 else 1 for a in vars(raycaster.Frame.empty(1, 1, np.zeros(3))).values()
                   if isinstance(a, np.ndarray))  # fmt: skip
    assert channels == 19
    frame = 100 * 10 * channels * 4 * 2
    assert resources.estimate_render_bytes(100, 10, 4, threads=2) == frame + 4000 * resources.BYTES_PER_RAY
    # Streaming holds no frame, only the writer's chunk of rows (here the whole 10).
    chunk = 10 * 100 * channels * 4
    assert (
        resources.estimate_render_bytes(100, 10, 4, threads=2, streaming=True) == chunk + 4000 * resources.BYTES_PER_RAY
    )
    # A row longer than a band is a band: 10 rows of 10**6 rays, two in flight.
    chunk = 10 * 1000 * channels * 4
    in_flight = 2 * 10**6 * resources.BYTES_PER_RAY
    assert resources.estimate_render_bytes(1000, 10, 1000, threads=2, streaming=True) == chunk + in_flight


@pytest.mark.parametrize(
    ("size", "expected"), [("2G", 2 * 2**30), ("500M", 500 * 2**20), ("1.5K", 1536), ("123", 123), ("4GiB", 4 * 2**30)]
)
def test_memory_limit_setting(size, expected):
    assert resources.parse_size(size) == expected


def test_bad_memory_limit_setting(monkeypatch):
    monkeypatch.setenv(resources.LIMIT_VARIABLE, "lots")
    with pytest.raises(SceneError, match="RAYCASTER_MEMORY_LIMIT: expected a size such as 2G"):
        resources.available_memory()


def test_the_machine_reports_its_memory():
    limit, source = resources.available_memory()
    assert limit is not None and limit > 2**20, "no MemAvailable in /proc/meminfo?"
    assert source in ("available memory", "this container's memory limit")


def test_a_render_too_large_for_the_machine_is_refused_before_any_work(monkeypatch):
    scene = parse_scene(TINY)
    # Would fail loudly if the render had started: nothing is tessellated or traced.
    monkeypatch.setattr(sys.modules["raycaster.schedule"], "prepare", lambda *a, **k: pytest.fail("prepare() ran"))
    with pytest.raises(SceneError) as info:
        render(scene, 200_000, 200_000, 1, 2)
    message = str(info.value)
    # 4e10 pixels x (76-byte frame + 76-byte EXR copy: 19 float32 channels) = 6.08e12 bytes = 5.53 TiB.
    assert message.startswith("image: 200000 x 200000 pixels at 1 sample per pixel need about 5.5 TiB of memory, ")
    assert re.search(r"more than the [\d.]+ [KMGT]iB of (available memory|this container's memory limit); ", message)


def test_samples_too_many_for_the_machine_are_refused(monkeypatch):
    monkeypatch.setenv(resources.LIMIT_VARIABLE, "1G")
    with pytest.raises(SceneError) as info:
        render(parse_scene(TINY), 64, 48, 10**7, 1)
    # One row is already more than a band: 64 x 10**7 = 6.4e8 rays in flight on the
    # one thread, at 512 bytes each (resources.BYTES_PER_RAY) = 3.2768e11 bytes;
    # the frame adds 64 x 48 x 136 bytes. In all, 305.2 GiB.
    assert resources.BYTES_PER_RAY == 512
    assert str(info.value) == (
        "image: 64 x 48 pixels at 10000000 samples per pixel need about 305.2 GiB of memory, "
        f"more than the 1.0 GiB of the {resources.LIMIT_VARIABLE} setting; lower the width, height or samples"
    )


def test_a_render_that_fits_the_limit_runs(monkeypatch):
    monkeypatch.setenv(resources.LIMIT_VARIABLE, "64M")
    frame = render(parse_scene(TINY), 16, 8, 1, 1)
    assert frame.color.shape == (8, 16, 3)


# -- helpers: the real command, and a process that file permissions apply to -----------

LECTURE = SCENES / "lecture.toml"
SMALL = ["--width", "32", "--height", "12", "-q"]


def test_a_render_too_large_names_where_its_size_came_from(tmp_path, monkeypatch):
    """From the CLI, the memory refusal names the scene file and the keys, or the flags, that set the size."""
    monkeypatch.setenv(resources.LIMIT_VARIABLE, "1G")
    scene = tmp_path / "big.toml"
    scene.write_text(
        LECTURE.read_text().replace("width = ", "width = 100000 #", 1).replace("height = ", "height = 100000 #", 1)
    )
    # A PNG of the depth pass is rendered in memory (it is scaled over the whole image).
    proc = run("render", str(scene), "-o", str(tmp_path / "x.png"), "--pass", "depth", "-q")
    assert proc.returncode == 2
    line = one_line(proc)
    assert line.startswith(
        f"error: {scene}: image.width, image.height, image.samples: 100000 x 100000 pixels at 1 sample"
    )
    assert line.endswith(
        f"more than the 1.0 GiB of the {resources.LIMIT_VARIABLE} setting; lower the width, height or samples"
    )
    proc = run("render", str(LECTURE), "-o", str(tmp_path / "x.png"), "--pass", "depth", "--width", "100000",
               "--height", "100000")  # fmt: skip
    assert one_line(proc).startswith(f"error: {LECTURE}: --width, --height, image.samples: 100000 x 100000 pixels")
    assert list(tmp_path.iterdir()) == [scene]


def test_threads_are_capped_at_the_bands_and_reported_as_used(tmp_path):
    # 32 x 12 at 1 spp is one band (16384 rays): one thread can work, whatever is asked.
    assert render_settings(parse_scene(TINY), None, 32, 12, 1, 100000)[3] == 1
    frame = render(parse_scene(TINY), 32, 12, 1, 100000)
    assert frame.metadata["raycaster:threads"] == 1
    proc = run(
        "render", str(LECTURE), "-o", str(tmp_path / "x.exr"), "--width", "32", "--height", "12", "--threads", "64"
    )
    assert proc.returncode == 0 and ", 1 thread, " in proc.stderr


def _drop_root_file_powers() -> None:  # pragma: no cover - runs in the child
    """preexec_fn: drop CAP_DAC_OVERRIDE and CAP_DAC_READ_SEARCH from the bounding set.

    Root ignores file permissions through those two capabilities; without them
    in the bounding set, the program exec'd next keeps uid 0 (so it can still
    run Python from /root) but a file of mode 000 is as unreadable to it as to
    anyone. Setting the uid to nobody would not do: nobody cannot reach the
    Python under /root.
    """
    libc = ctypes.CDLL(None, use_errno=True)
    for cap in (1, 2):  # CAP_DAC_OVERRIDE, CAP_DAC_READ_SEARCH
        if libc.prctl(24, cap, 0, 0, 0) != 0:  # PR_CAPBSET_DROP
            raise OSError(ctypes.get_errno(), "prctl(PR_CAPBSET_DROP) failed")


def run(*args: str, restricted: bool = False, timeout: float = 120) -> subprocess.CompletedProcess:
    """The CLI in a subprocess; ``restricted``: file permissions apply even if we are root."""
    preexec = _drop_root_file_powers if restricted and os.geteuid() == 0 else None
    return subprocess.run(
        [sys.executable, "-m", "raycaster.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        preexec_fn=preexec,
    )


@pytest.fixture
def permissions_apply(tmp_path):
    """Skip unless a restricted subprocess is really refused a mode-000 file."""
    probe = tmp_path / "probe"
    probe.write_text("x")
    probe.chmod(0)
    proc = subprocess.run(
        [sys.executable, "-c", f"open({str(probe)!r})"],
        capture_output=True,
        preexec_fn=_drop_root_file_powers if os.geteuid() == 0 else None,
    )
    probe.unlink()
    if proc.returncode == 0:
        pytest.skip("file permissions cannot be made to apply here (root without a way to drop CAP_DAC_OVERRIDE)")


def one_line(proc: subprocess.CompletedProcess) -> str:
    assert "Traceback" not in proc.stderr, proc.stderr
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, proc.stderr
    return lines[0]


# -- the scene file itself, through the CLI ---------------------------------------------


@pytest.mark.parametrize(
    ("content", "what"),
    [
        (
            b"[image]\nwidth = 64\n[camera\neye = [0, 0, 5]\n",
            "invalid TOML: Expected ']' at the end of a table declaration (at line 3, column 8)",
        ),
        (LECTURE.read_bytes()[:400], "invalid TOML: "),  # cut inside a table
        (
            b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR\x00\x00",
            "cannot read scene file: not UTF-8 text (byte 0x89 at offset 0)",
        ),
        (b"\x00\x01\x02garbage", "invalid TOML: "),
        (b"", "the scene file is empty"),
        (
            b"[materials.a]\ndiffuse = [1, 0, 0]\n[materials.a]\ndiffuse = [0, 1, 0]\n",
            "invalid TOML: Cannot declare ('materials', 'a') twice (at line 3, column 13)",
        ),
    ],
    ids=["bad-toml", "truncated", "binary", "control-bytes", "empty", "duplicate-material"],
)
def test_broken_scene_file(tmp_path, content, what):
    scene = tmp_path / "scene.toml"
    scene.write_bytes(content)
    out = tmp_path / "out.exr"
    proc = run("render", str(scene), "-o", str(out), *SMALL)
    assert proc.returncode == 2
    line = one_line(proc)
    assert line.startswith(f"error: {scene}: {what}"), line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene.toml"]


def test_scene_path_is_a_directory(tmp_path):
    proc = run("render", str(tmp_path), "-o", str(tmp_path / "out.exr"), *SMALL)
    assert proc.returncode == 2
    assert one_line(proc) == f"error: {tmp_path}: cannot read scene file: Is a directory"


def test_unreadable_scene_file(tmp_path, permissions_apply):
    scene = tmp_path / "scene.toml"
    scene.write_bytes(LECTURE.read_bytes())
    scene.chmod(0)
    proc = run("render", str(scene), "-o", str(tmp_path / "out.exr"), *SMALL, restricted=True)
    assert proc.returncode == 2
    assert one_line(proc) == f"error: {scene}: cannot read scene file: Permission denied"


def test_unreadable_mesh_file(tmp_path, permissions_apply):
    (tmp_path / "tet.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n")
    (tmp_path / "tet.obj").chmod(0)
    scene = tmp_path / "scene.toml"
    scene.write_text('[[objects]]\nshape = "mesh"\nfile = "tet.obj"\n')
    proc = run("render", str(scene), "-o", str(tmp_path / "out.exr"), *SMALL, restricted=True)
    assert proc.returncode == 2
    assert one_line(proc) == (
        f"error: {scene}: objects[0].file: {tmp_path / 'tet.obj'}: cannot read mesh file: Permission denied"
    )


# -- the output -----------------------------------------------------------------------


def test_unwritable_output_directory(tmp_path, permissions_apply):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o555)
    out = locked / "out.exr"
    proc = run("render", str(LECTURE), "-o", str(out), *SMALL, restricted=True)
    assert proc.returncode == 2
    assert one_line(proc) == f"error: {out}: cannot write here: Permission denied"
    assert list(locked.iterdir()) == []


def test_output_directory_under_a_file(tmp_path):
    (tmp_path / "notes.txt").write_text("keep me")
    out = tmp_path / "notes.txt" / "out.exr"
    proc = run("render", str(LECTURE), "-o", str(out), *SMALL)
    assert proc.returncode == 2
    assert one_line(proc) == f"error: {out}: the output directory {out.parent} does not exist"
    assert (tmp_path / "notes.txt").read_text() == "keep me"


def test_output_path_is_a_directory(tmp_path, monkeypatch):
    (tmp_path / "out.exr").mkdir()
    # Refused before any work: nothing is even loaded.
    monkeypatch.setattr(sys.modules["raycaster.schedule"], "prepare", lambda *a, **k: pytest.fail("prepare() ran"))
    for given in (tmp_path / "out.exr", f"{tmp_path}/"):
        assert cli.main(["render", str(LECTURE), "-o", str(given), *SMALL]) == 2
    proc = run("render", str(LECTURE), "-o", str(tmp_path / "out.exr"), *SMALL)
    assert proc.returncode == 2
    assert one_line(proc) == f"error: {tmp_path / 'out.exr'}: is a directory; give a file name ending in .exr or .png"
    assert [p.name for p in tmp_path.iterdir()] == ["out.exr"] and list((tmp_path / "out.exr").iterdir()) == []


@pytest.fixture
def full_disk(tmp_path):
    """A 16 KiB tmpfs: a real file system that fills up. Skips where mounting is not allowed."""
    mount = tmp_path / "small"
    mount.mkdir()
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=16k", "tmpfs", str(mount)], capture_output=True)
    if proc.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs to fill: {proc.stderr.decode().strip() or 'mount failed'}")
    try:
        yield mount
    finally:
        subprocess.run(["umount", str(mount)], check=True)


@pytest.mark.parametrize("name", ["out.exr", "out.png"])
def test_full_disk(full_disk, name):
    out = full_disk / name
    # Coloured light on white: neither the EXR nor the PNG compresses into 16 KiB.
    proc = run("render", str(SCENES / "colored-lights.toml"), "-o", str(out), "--width", "400", "--height", "300", "-q")
    assert proc.returncode == 2
    assert one_line(proc) == f"error: {out}: cannot write: no space left on the device"
    assert list(full_disk.iterdir()) == []  # neither the output nor the temporary file


@pytest.mark.parametrize(
    ("name", "extra", "where"),
    [
        ("out.png", [], "raycaster.film.StreamingPNG.write_rows"),  # streamed band by band
        ("out.exr", [], "raycaster.film.StreamingEXR._flush"),  # streamed in chunks
        ("out.png", ["--pass", "depth"], "raycaster.film._write_buffer"),  # the whole frame at once
    ],
)
def test_a_failed_write_keeps_the_old_output(tmp_path, monkeypatch, capsys, name, extra, where):
    out = tmp_path / name
    out.write_bytes(b"the previous render")

    def broken(*args, **kwargs):
        raise OSError(errno.EIO, "Input/output error")

    monkeypatch.setattr(where, broken)
    assert cli.main(["render", str(LECTURE), "-o", str(out), *SMALL, *extra]) == 2
    assert capsys.readouterr().err == f"error: {out}: cannot write: Input/output error\n"
    assert out.read_bytes() == b"the previous render"
    assert [p.name for p in tmp_path.iterdir()] == [name]


_FAIL_SECOND_BAND = """
import errno, sys
from raycaster import cli, film
calls = []
write_rows = film.StreamingPNG.write_rows
def failing(self, row0, band):
    calls.append(row0)
    if len(calls) == 2:
        raise OSError(errno.EIO, "Input/output error")
    write_rows(self, row0, band)
film.StreamingPNG.write_rows = failing
sys.exit(cli.main(sys.argv[1:]))
"""


def test_a_streamed_png_that_fails_half_way_says_one_line(tmp_path):
    """In a real process, so that what C libraries write to file descriptor 2 is seen
    too: closing the unfinished PNG must not add libpng's "No IDATs written"."""
    out = tmp_path / "out.png"
    cmd = [sys.executable, "-c", _FAIL_SECOND_BAND, "render", str(LECTURE), "-o", str(out)]
    done = subprocess.run([*cmd, "--width", "200", "--height", "150"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert done.stderr == f"error: {out}: cannot write: Input/output error\n"
    assert list(tmp_path.iterdir()) == []


# -- Ctrl-C -----------------------------------------------------------------------------


STOPS = [(signal.SIGINT, 130, "interrupted"), (signal.SIGTERM, 143, "terminated")]
if hasattr(signal, "SIGHUP"):  # not on Windows
    STOPS.append((signal.SIGHUP, 129, "hung up"))


@pytest.mark.parametrize(("sig", "status", "said"), STOPS, ids=[s.name for s, _, _ in STOPS])
@pytest.mark.parametrize("suffix", [".exr", ".png"])  # both stream band by band
def test_a_signal_stops_a_render_promptly_and_leaves_nothing(tmp_path, suffix, sig, status, said):
    """Ctrl-C, ``kill`` / ``timeout`` / a batch scheduler (SIGTERM) and a closed
    terminal (SIGHUP) all stop the render within a band, remove the temporary file
    and say so in one line, with status 128 + the signal's number."""
    out = tmp_path / f"out{suffix}"
    # About 100 s of work on two cores today, so that a render that finished its
    # bands before stopping would overrun the 60 s allowed below many times over.
    cmd = [sys.executable, "-m", "raycaster.cli", "render", str(SCENES / "colored-lights.toml"), "-o", str(out)]
    proc = subprocess.Popen(
        [*cmd, "--width", "2000", "--height", "2000", "--samples", "256"], stderr=subprocess.PIPE, text=True
    )
    try:
        # The temporary file appears when the stream opens, after imports, scene
        # and BVH: from then on the bands are being traced.
        deadline = time.monotonic() + 120  # a hang guard, not a speed target
        while not any(tmp_path.iterdir()):
            assert proc.poll() is None, f"the render ended before it could be interrupted: {proc.stderr.read()}"
            assert time.monotonic() < deadline, "the render never opened its output"
            time.sleep(0.05)
        proc.send_signal(sig)
        # Stopping "promptly" means within a band (milliseconds), not after the
        # remaining bands (minutes): a generous bound that no load can explain.
        _, stderr = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == status, stderr[-3000:]
    assert stderr == f"{said}: no output written\n"
    assert list(tmp_path.iterdir()) == []  # no output, no temporary file


def test_interrupt_keeps_the_old_output(tmp_path, monkeypatch, capsys):
    out = tmp_path / "out.exr"
    out.write_bytes(b"the previous render")

    def interrupt(self, done, total):
        raise KeyboardInterrupt  # as SIGINT would, with the temporary file open

    monkeypatch.setattr(cli._Progress, "__call__", interrupt)
    assert cli.main(["render", str(LECTURE), "-o", str(out), "--width", "64", "--height", "600"]) == 130
    assert capsys.readouterr().err == "interrupted: no output written\n"
    assert out.read_bytes() == b"the previous render"
    assert [p.name for p in tmp_path.iterdir()] == ["out.exr"]


class _SetOnSecondQuery(threading.Event):
    """A cancel event that becomes set when it is queried the second time.

    The render loop asks once before a band and the band asks again before its
    work: this is a Ctrl-C handler (or another thread) setting the event between
    the two, the moment a skipped band can slip through as if it were done.
    """

    def __init__(self) -> None:
        super().__init__()
        self.queries = 0

    def is_set(self) -> bool:
        self.queries += 1
        if self.queries == 2:
            self.set()
        return super().is_set()


def test_cancel_between_the_loop_and_the_band_check_interrupts_a_one_thread_render(tmp_path):
    scene = parse_scene(TINY)  # 16 x 8 pixels: a single band
    # Before the fix render() returned the frame with the skipped band's np.empty rows.
    with pytest.raises(KeyboardInterrupt):
        render(scene, 16, 8, 1, 1, cancel=_SetOnSecondQuery())
    # ... and render_to_file() handed the skipped band (None) to the EXR writer: AttributeError.
    with pytest.raises(KeyboardInterrupt):
        render_to_file(scene, tmp_path / "out.exr", 16, 8, 1, 1, cancel=_SetOnSecondQuery())
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("step", ["chmod", "replace"])
def test_interrupt_while_the_output_is_renamed_into_place_leaves_no_temporary_file(tmp_path, monkeypatch, step):
    out = tmp_path / "out.exr"
    out.write_bytes(b"the previous render")
    frame = render(parse_scene(TINY), 16, 8, 1, 1)

    def interrupt(*args, **kwargs):
        raise KeyboardInterrupt  # SIGINT arriving in the last step of the write

    monkeypatch.setattr(film.os, step, interrupt)
    with pytest.raises(KeyboardInterrupt):
        film.write_image(frame, out)
    monkeypatch.undo()
    assert out.read_bytes() == b"the previous render"
    assert [p.name for p in tmp_path.iterdir()] == ["out.exr"]


def test_a_write_never_changes_the_process_umask(tmp_path, monkeypatch):
    # Reading the umask by setting it (os.umask(0) then back) opens a window in
    # which files other threads create are world-writable.
    frame = render(parse_scene(TINY), 16, 8, 1, 1)
    old = os.umask(0o027)
    try:
        calls = []
        real = os.umask
        monkeypatch.setattr(film.os, "umask", lambda mask: calls.append(mask) or real(mask))
        film.write_image(frame, tmp_path / "out.exr")
        monkeypatch.undo()
        assert calls == []
        # A new file's mode under umask 027: rw for the owner, r for the group.
        assert (tmp_path / "out.exr").stat().st_mode & 0o777 == 0o640
    finally:
        os.umask(old)


@pytest.mark.parametrize(
    ("files", "expected"),
    [
        # cgroup v2: 2 GiB limit, 1.9 GiB charged of which 1.5 GiB is inactive page
        # cache the kernel reclaims before it would kill: 1.6 GiB of headroom, not 0.1.
        (
            {
                "memory.max": "2147483648",
                "memory.current": str(1900 * 2**20),
                "memory.stat": "anon 1\ninactive_file 1572864000\n",
            },
            2147483648 - 1900 * 2**20 + 1572864000,
        ),
        ({"memory.max": "max", "memory.current": "123", "memory.stat": "inactive_file 5\n"}, None),
        ({"memory.max": "1000", "memory.current": "400"}, 600),  # no memory.stat: the charge as it is
        # cgroup v1 names the hierarchy's inactive cache total_inactive_file.
        (
            {
                "memory/memory.limit_in_bytes": "1000",
                "memory/memory.usage_in_bytes": "900",
                "memory/memory.stat": "inactive_file 10\ntotal_inactive_file 300\n",
            },
            400,
        ),
    ],
    ids=["v2-page-cache", "v2-unlimited", "v2-no-stat", "v1-page-cache"],
)
def test_container_headroom_counts_reclaimable_page_cache(tmp_path, files, expected):
    for name, text in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    assert resources._cgroup_headroom(tmp_path) == expected


def test_a_second_signal_while_loading_stops_at_once_and_handlers_are_put_back(tmp_path):
    """The first stop signal only asks (it is honoured at the next safe point); a
    second one before any file is open raises at once; afterwards, and after
    cli.main, every handler is the one that was there before."""
    before = {sig: signal.getsignal(sig) for sig in cli.STOP_SIGNALS}
    with pytest.raises(KeyboardInterrupt) as stopped:
        with cli._signals_cancel() as stops:
            os.kill(os.getpid(), signal.SIGTERM)
            deadline = time.monotonic() + 30  # the handler runs at the next bytecode; a hang guard
            while not stops.received:
                assert time.monotonic() < deadline
            assert stops.cancel.is_set()
            os.kill(os.getpid(), signal.SIGTERM)
            while time.monotonic() < deadline:  # the second one raises here
                pass
            pytest.fail("the second signal did not raise")
    assert stopped.value.signum == signal.SIGTERM
    assert {sig: signal.getsignal(sig) for sig in cli.STOP_SIGNALS} == before
    assert cli.main(["render", str(LECTURE), "-o", str(tmp_path / "x.png"), *SMALL]) == 0
    assert {sig: signal.getsignal(sig) for sig in cli.STOP_SIGNALS} == before
