"""Sequences (issue 14): sweeps and turntables, in this process and on Dask.

Every frame is compared with an independent answer: a single ``raycaster
render`` of a scene file whose text has the frame's values written in by the
test itself (string formatting of the file's text, not raycaster.edits). PNG
frames must be the same bytes; EXR frames the same pixels in every channel (their
headers differ in ``raycaster:render_seconds``, and may in ``raycaster:threads``).

Dask runs as ``LocalCluster(processes=False)`` for the logic; two tests start
process workers (``--scheduler local``, and a worker killed once by a plugin).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT, SCENES, assert_finite

from raycaster import sequence as seq
from raycaster.cli import main
from raycaster.edits import SceneDocument
from raycaster.errors import RaycasterWarning, SceneError

W, H = 48, 36

# A scene of our own: a sphere and an OBJ (with an MTL) placed by an absolute
# path, so that a worker must get the files as bytes and rewrite that path.
SCENE = """
[image]
width = {width}
height = {height}

[camera]
eye = {eye}
look_at = [0, 0, 0]
up = {up}
fov = 40

[materials.m]
ambient = [0.1, 0.1, 0.1]
diffuse = [0.7, 0.3, 0.2]
specular = [0.8, 0.8, 0.8]
shininess = {shininess}

[[lights]]
type = "point"
position = {position}
ambient = [0.2, 0.2, 0.2]
diffuse = [1, 1, 1]
specular = [1, 1, 1]

[[objects]]
shape = "sphere"
radius = 0.8
material = "m"

[[objects]]
shape = "mesh"
file = "{mesh}"
transform = {{ translate = [1.1, -0.3, 0.2] }}
"""

OBJ = """mtllib tet.mtl
usemtl green
v 0 0 0
v 0.8 0 0
v 0 0.8 0
v 0 0 0.8
f 1 3 2
f 1 2 4
f 1 4 3
f 2 3 4
"""

MTL = """newmtl green
Ka 0.05 0.2 0.05
Kd 0.2 0.7 0.3
Ks 0.5 0.5 0.5
Ns 30
"""

BASE = {"width": W, "height": H, "eye": [0.5, 1.0, 4.0], "up": [0, 1, 0], "shininess": 20, "position": [3, 4, 5]}


def toml_value(v) -> str:
    return "[" + ", ".join(repr(float(x)) for x in v) + "]" if isinstance(v, list) else repr(v)


@pytest.fixture
def scene_dir(tmp_path) -> Path:
    """A scene file and the mesh it names by absolute path (in another folder)."""
    meshes = tmp_path / "meshes"
    meshes.mkdir()
    (meshes / "tet.obj").write_text(OBJ)
    (meshes / "tet.mtl").write_text(MTL)
    (tmp_path / "scene").mkdir()
    write_scene(tmp_path / "scene" / "s.toml", tmp_path)
    return tmp_path


def write_scene(path: Path, root: Path, **values) -> Path:
    v = {**BASE, **values}
    text = SCENE.format(mesh=str(root / "meshes" / "tet.obj"), **{k: toml_value(x) for k, x in v.items()})
    path.write_text(text)
    return path


def single_render(tmp_path: Path, root: Path, out: Path, **values) -> Path:
    """``raycaster render`` of the scene with ``values`` written into its text by this test."""
    scene = write_scene(tmp_path / f"single-{out.stem}.toml", root, **values)
    assert main(["render", str(scene), "-o", str(out), "-q"]) == 0
    assert_lit(out)
    return out


def assert_lit(path: Path) -> None:
    """The image shows the lit objects: a comparison of two black frames would prove nothing."""
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(str(path))
    data = np.asarray(inp.read_image(oiio.FLOAT), np.float32)[..., :3]
    inp.close()
    assert_finite(data)
    assert (data.max(axis=-1) > 0.1).mean() > 0.01, f"{path.name}: hardly anything lit"


def exr_channels(path: Path) -> dict[str, np.ndarray]:
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(str(path))
    spec = inp.spec()
    data = np.asarray(inp.read_image(oiio.FLOAT), np.float32)
    inp.close()
    return {name: data[..., k] for k, name in enumerate(spec.channelnames)}


def assert_same_exr(a: Path, b: Path) -> None:
    ca, cb = exr_channels(a), exr_channels(b)
    assert list(ca) == list(cb)
    for name in ca:
        if name != "Z":  # depth is +inf at a miss, by design
            assert_finite(ca[name], cb[name])
        np.testing.assert_array_equal(ca[name], cb[name], err_msg=name)


# --- planning -------------------------------------------------------------------------------------------------


def test_sweeps_form_their_product_first_key_slowest(scene_dir):
    doc = SceneDocument.from_file(scene_dir / "scene" / "s.toml")
    plans = seq.plan_frames(
        doc, [("materials.m.shininess", [1, 5, 20]), ("lights[0].position", [[1, 2, 3], [4, 5, 6]])]
    )
    assert [p.index for p in plans] == list(range(6))
    got = [(p.edits["materials.m.shininess"], p.edits["lights[0].position"]) for p in plans]
    want = [(s, q) for s in (1, 5, 20) for q in ([1, 2, 3], [4, 5, 6])]
    assert got == want
    assert plans[3].names == {"i": 3, "shininess": 5, "position": [4, 5, 6]}


def test_a_value_swept_twice_is_refused(scene_dir):
    # The later sweep overwrote the earlier in every frame: fov [1, 2] x fov [3, 4]
    # made four frames of 3, 4, 3, 4, each rendered twice.
    doc = SceneDocument.from_file(scene_dir / "scene" / "s.toml")
    for sweeps in (
        [("materials.m.shininess", [1, 5]), ("materials.m.shininess", [7, 9])],
        [("materials.m.shininess", [1, 5]), ('materials."m".shininess', [7, 9])],
        [("lights[0].position", [[1, 2, 3]]), ("lights[0]", [{"position": [4, 5, 6]}])],
    ):
        with pytest.raises(SceneError, match=r"--sweep .*: the value of --sweep .* too"):
            seq.plan_frames(doc, sweeps)
    # Sibling keys are a product as before.
    plans = seq.plan_frames(doc, [("lights[0].position", [[1, 2, 3]]), ("materials.m.shininess", [1, 5])])
    assert len(plans) == 2


def test_turntable_orbits_look_at_rigidly(scene_dir):
    from scipy.spatial.transform import Rotation

    doc = SceneDocument.from_file(scene_dir / "scene" / "s.toml")
    eye, up = np.array(BASE["eye"], float), np.array(BASE["up"], float)
    n = 8
    for axis in (None, [1.0, 1.0, 0.0]):
        plans = seq.plan_frames(doc, turntable=n, turntable_axis=axis)
        assert plans[0].edits == {"camera.eye": BASE["eye"], "camera.up": BASE["up"]}  # the scene's own view
        a = up if axis is None else np.array(axis) / np.linalg.norm(axis)
        for k, p in enumerate(plans):
            r = Rotation.from_rotvec(a * math.radians(360.0 * k / n))  # an independent rotation
            np.testing.assert_allclose(p.edits["camera.eye"], r.apply(eye), atol=1e-12)
            np.testing.assert_allclose(p.edits["camera.up"], r.apply(up), atol=1e-12)
            assert p.names["angle"] == pytest.approx(360.0 * k / n)


def test_turntable_with_sweep_is_a_product_but_not_of_the_camera(scene_dir):
    doc = SceneDocument.from_file(scene_dir / "scene" / "s.toml")
    plans = seq.plan_frames(doc, [("materials.m.shininess", [1, 5])], turntable=3)
    assert [(p.edits["materials.m.shininess"], p.names["angle"]) for p in plans] == [
        (s, a) for s in (1, 5) for a in (0.0, 120.0, 240.0)
    ]
    with pytest.raises(SceneError, match=r"turntable sets camera\.eye"):
        seq.plan_frames(doc, [("camera.eye", [[0, 0, 5]])], turntable=3)


# --- bit-identity -----------------------------------------------------------------------------------------------


def test_sync_frames_are_the_single_renders(scene_dir, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    sweeps = [("materials.m.shininess", [1, 50]), ("lights[0].position", [[3, 4, 5], [-3, 4, 5]])]
    records = seq.render_sequence(scene_dir / "scene" / "s.toml", sweeps, str(out / "f_{i:02d}.png"), scheduler="sync")
    assert len(records) == 4 and records.rendered == 4
    i = 0
    for s in (1, 50):
        for q in ([3, 4, 5], [-3, 4, 5]):
            ref = single_render(tmp_path, scene_dir, tmp_path / f"ref{i}.png", shininess=s, position=q)
            assert (out / f"f_{i:02d}.png").read_bytes() == ref.read_bytes()
            assert records[i]["sha256"] == seq.sha256_file(ref)
            i += 1
    assert len({r["sha256"] for r in records}) == 4  # each value changed the image
    # An EXR turntable: every pass equal to the single render of the rotated camera.
    recs = seq.render_sequence(
        scene_dir / "scene" / "s.toml", None, str(out / "t{i}.exr"), turntable=3, scheduler="sync"
    )
    for k, rec in enumerate(recs):
        eye, up = rec["values"]["camera.eye"], rec["values"]["camera.up"]
        ref = single_render(tmp_path, scene_dir, tmp_path / f"tt{k}.exr", eye=eye, up=up)
        assert_same_exr(out / f"t{k}.exr", ref)
    assert not np.array_equal(exr_channels(out / "t0.exr")["R"], exr_channels(out / "t1.exr")["R"])


def test_dask_threads_frames_are_the_single_renders(scene_dir, tmp_path):
    """The Dask path (the payload, the worker's copy of the files, the client's writes), workers as threads."""
    from distributed import Client, LocalCluster

    out = tmp_path / "out"
    out.mkdir()
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None) as cluster:
        with Client(cluster) as client:
            recs = seq.render_sequence(
                scene_dir / "scene" / "s.toml", {"materials.m.shininess": [2, 30, 90]}, str(out / "f{i}.exr"),
                client=client, threads=1,
            )  # fmt: skip
    for k, s in enumerate((2, 30, 90)):
        ref = single_render(tmp_path, scene_dir, tmp_path / f"r{k}.exr", shininess=s)
        assert_same_exr(out / f"f{k}.exr", ref)
        assert recs[k]["worker"].startswith(("inproc://", "tcp://"))
    lines = [json.loads(x) for x in (out / "manifest.jsonl").read_text().splitlines()]
    assert sorted(x["frame"] for x in lines) == [0, 1, 2]
    assert {x["job"] for x in lines} == {recs.job}
    for x in lines:
        assert seq.sha256_file(out / x["file"]) == x["sha256"]
        assert x["raycaster"] and x["seconds"] > 0


def test_local_process_workers_via_the_cli(scene_dir, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    args = ["render", str(scene_dir / "scene" / "s.toml"), "--sweep", "materials.m.shininess=[3, 40]"]
    args += ["--sweep", "lights[0].position=[[3, 4, 5], [0, 6, 2]]", "-o", str(out / "{i}_{shininess}.png")]
    assert main([*args, "--scheduler", "local", "--workers", "2"]) == 0
    err = capsys.readouterr().err
    assert "4 frames (4 rendered)" in err and "2 workers" in err
    i = 0
    for s in (3, 40):
        for q in ([3, 4, 5], [0, 6, 2]):
            ref = single_render(tmp_path, scene_dir, tmp_path / f"ref{i}.png", shininess=s, position=q)
            assert (out / f"{i}_{s}.png").read_bytes() == ref.read_bytes(), i
            i += 1
    assert len({p.read_bytes() for p in out.glob("*.png")}) == 4  # each value changed the image


class _KillOnce:
    """A worker plugin: the first worker to start a frame dies at once (os._exit), leaving a marker file."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def transition(self, key, start, finish, **kwargs):
        if finish == "executing" and "-frame-" in str(key) and not os.path.exists(self.marker):
            Path(self.marker).write_text(str(os.getpid()))
            os._exit(1)


def test_a_killed_worker_s_frame_is_rendered_again(scene_dir, tmp_path):
    import cloudpickle
    from distributed import Client, LocalCluster
    from distributed.diagnostics.plugin import WorkerPlugin

    cloudpickle.register_pickle_by_value(sys.modules[__name__])  # workers cannot import this test module
    plugin = type("KillOnce", (_KillOnce, WorkerPlugin), {})(str(tmp_path / "killed"))
    out = tmp_path / "out"
    out.mkdir()
    values = [1, 8, 30, 120]
    try:
        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
            with Client(cluster) as client:
                client.register_plugin(plugin, name="kill-once")
                recs = seq.render_sequence(
                    scene_dir / "scene" / "s.toml", {"materials.m.shininess": values}, str(out / "f{i}.png"),
                    client=client, threads=1,
                )  # fmt: skip
    finally:
        cloudpickle.unregister_pickle_by_value(sys.modules[__name__])
    assert (tmp_path / "killed").exists()  # a worker did die mid-job
    assert len(recs) == 4
    for k, s in enumerate(values):
        ref = single_render(tmp_path, scene_dir, tmp_path / f"r{k}.png", shininess=s)
        assert (out / f"f{k}.png").read_bytes() == ref.read_bytes()
    assert not [p for p in out.iterdir() if ".raycaster-" in p.name]  # no temporary file left


# --- resume, faults, refusals -----------------------------------------------------------------------------------


def test_resume_renders_only_the_missing_frames(scene_dir, tmp_path):
    import threading

    out = tmp_path / "out"
    out.mkdir()
    scene = scene_dir / "scene" / "s.toml"
    sweeps = {"materials.m.shininess": [1, 2, 4, 8, 16]}
    stop = threading.Event()
    seen = []

    def after(rec):  # stop the job after two frames, as Ctrl-C would
        seen.append(rec["frame"])
        if len(seen) == 2:
            stop.set()

    with pytest.raises(KeyboardInterrupt):
        seq.render_sequence(scene, sweeps, str(out / "f{i}.png"), scheduler="sync", cancel=stop, on_frame=after)
    assert sorted(p.name for p in out.glob("f*.png")) == ["f0.png", "f1.png"]
    rendered = []
    recs = seq.render_sequence(
        scene,
        sweeps,
        str(out / "f{i}.png"),
        scheduler="sync",
        resume=True,
        on_frame=lambda r: rendered.append(r["frame"]),
    )
    assert rendered == [2, 3, 4] and recs.rendered == 3 and len(recs) == 5
    # A frame whose file no longer matches its manifest hash is rendered again; nothing else is.
    (out / "f3.png").write_bytes(b"not the frame")
    rendered.clear()
    recs = seq.render_sequence(
        scene,
        sweeps,
        str(out / "f{i}.png"),
        scheduler="sync",
        resume=True,
        on_frame=lambda r: rendered.append(r["frame"]),
    )
    assert rendered == [3]
    for k, s in enumerate(sweeps["materials.m.shininess"]):
        assert (out / f"f{k}.png").read_bytes() == single_render(
            tmp_path, scene_dir, tmp_path / f"r{k}.png", shininess=s
        ).read_bytes()
    # A changed sweep is another job: nothing of the old one is taken for it.
    rendered.clear()
    seq.render_sequence(
        scene, {"materials.m.shininess": [1, 2, 4, 8, 17]}, str(out / "f{i}.png"), scheduler="sync", resume=True,
        on_frame=lambda r: rendered.append(r["frame"]),
    )  # fmt: skip
    assert rendered == [0, 1, 2, 3, 4]


def test_workers_need_no_shared_disk(scene_dir, tmp_path):
    """The payload carries the scene and its mesh and MTL as bytes; the worker renders with the originals gone."""
    scene = scene_dir / "scene" / "s.toml"
    ref = single_render(tmp_path, scene_dir, tmp_path / "ref.png", shininess=7)
    doc = SceneDocument.from_file(scene)
    payload = seq.ScenePayload.build(doc, [doc.scene(keep=False)])
    assert sorted(Path(f).name for f in payload.hashes) == ["tet.mtl", "tet.obj"]
    payload.load()
    (scene_dir / "meshes").rename(scene_dir / "gone")
    seq.install_payload(payload)
    try:
        res = seq.render_frame(payload.digest, {"materials.m.shininess": 7}, ".png", {"threads": 1})
    finally:
        seq.uninstall_payload(payload.digest)
    assert res["data"] == ref.read_bytes()
    assert res["fingerprint"] == seq.fingerprint() and res["canary"] == seq.canary_digest()


def test_a_frame_the_scene_refuses_stops_the_job(scene_dir, tmp_path):
    from distributed import Client, LocalCluster

    from raycaster.sequence_dask import run_on_dask

    doc = SceneDocument.from_file(scene_dir / "scene" / "s.toml")
    payload = seq.ScenePayload.build(doc, [doc.scene(keep=False)]).load()
    plans = [seq.FramePlan(0, {"materials.m.shininess": -1}, {"i": 0}, tmp_path / "f0.png")]  # never checked up front
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cluster:
        with Client(cluster) as client:
            with pytest.raises(SceneError, match=r"materials\.m\.shininess: expected a number > 0"):
                run_on_dask(
                    payload, plans, {"threads": 1}, lambda *a: None, __import__("threading").Event(), client=client
                )
    assert not (tmp_path / "f0.png").exists()


def test_a_worker_with_other_versions_is_refused(scene_dir, tmp_path, monkeypatch):
    from distributed import Client, LocalCluster

    from raycaster import sequence_dask

    real = sequence_dask._check_worker
    monkeypatch.setattr(sequence_dask, "_check_worker", lambda t: ({**real(t)[0], "numpy": "0.0"}, real(t)[1]))
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cluster:
        with Client(cluster) as client:
            with pytest.raises(SceneError, match=r"refused: its versions differ.*numpy 0\.0"):
                seq.render_sequence(scene_dir / "scene" / "s.toml", {"materials.m.shininess": [1, 2]},
                                    str(tmp_path / "f{i}.png"), client=client)  # fmt: skip
            monkeypatch.setattr(sequence_dask, "_check_worker", lambda t: (real(t)[0], "0" * 64))
            with pytest.raises(SceneError, match="canary scene differs"):
                seq.render_sequence(scene_dir / "scene" / "s.toml", {"materials.m.shininess": [1, 2]},
                                    str(tmp_path / "f{i}.png"), client=client)  # fmt: skip
    assert not list(tmp_path.glob("f*.png"))


def test_output_names_need_only_be_distinct(tmp_path):
    """-o takes any fields that give each frame its own file: {i} is not required
    where one swept key's values differ ({fov}); a pattern that names two frames
    alike points at {i}, and a positional field ({0}, {}) is named as such."""
    plans = [seq.FramePlan(k, {"camera.fov": v}, {"i": k, "fov": v}) for k, v in enumerate([30.0, 40.0])]
    seq.output_paths(str(tmp_path / "f{fov:.0f}.png"), plans)
    assert [p.output.name for p in plans] == ["f30.png", "f40.png"]
    close = [seq.FramePlan(k, {"camera.fov": v}, {"i": k, "fov": v}) for k, v in enumerate([30.2, 30.4])]
    with pytest.raises(seq.SequenceError, match=r"frames 0 and 1 would both be .*g30\.png; add the frame number"):
        seq.output_paths(str(tmp_path / "g{fov:.0f}.png"), close)
    for pattern in ("f{0}.png", "f{}.png", "f{i}{0}.png"):
        with pytest.raises(seq.SequenceError, match=r"is a positional field; name one of fov, i"):
            seq.output_paths(str(tmp_path / pattern), plans)
    with pytest.raises(seq.SequenceError, match=r"\{j\} names nothing \(available: fov, i"):
        seq.output_paths(str(tmp_path / "f{j}.png"), plans)


# --- the command line ------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--sweep", "materials.m.shininess=[1,5]", "-o", "{d}/f.png"], "2 frames need the frame number"),
        (["--sweep", "materials.m.shinyness=[1,5]", "-o", "{d}/f{{i}}.png"], "materials.m.shinyness: unknown key"),
        (["--sweep", "materials.q.shininess=[1,5]", "-o", "{d}/f{{i}}.png"], "materials.q: not in the file"),
        (["--sweep", "lights[4].position=[[1,2,3]]", "-o", "{d}/f{{i}}.png"], r"lights\[4\]: no such entry"),
        (["--sweep", "materials.m.shininess=[5,-1]", "-o", "{d}/f{{i}}.png"], "shininess: expected a number > 0"),
        (["--sweep", "materials.m.shininess=1:5", "-o", "{d}/f{{i}}.png"], "expected a TOML array"),
        (["--sweep", "materials.m.shininess=[1,5]", "-o", "{d}/f{{i}}{{nope}}.png"], r"\{nope\} names nothing"),
        (["--sweep", "materials.m.shininess=[1,5]", "-o", "{d}/f{{i}}.tif"], "unknown output extension"),
        (["--sweep", "materials.m.shininess=[1,5]", "-o", "/dev/null/f{{i}}.png"], "/dev/null is not a directory"),
        (["--sweep", "materials.m.shininess=[5,-1]", "-o", "{d}/new/f{{i}}.png"], "shininess: expected a number > 0"),
        (["--sweep", "materials.m.shininess=[1,5]", "-o", "{d}/f{{i:300}}.png"], "a part of 305 bytes, more than 255"),
        (["--turntable", "2", "-o", "{d}/f{{i}}.png", "--turntable-axis", "0,0,0"], "--turntable-axis"),
        (["--turntable", "2", "-o", "{d}/f{{i}}.png", "--scheduler", "nowhere"], "--scheduler: expected sync"),
        (["--turntable", "2", "-o", "{d}/f{{i}}.png", "--scheduler", "tcp://127.0.0.1:9", "--timeout", "1"],
         r"--scheduler tcp://127\.0\.0\.1:9: cannot reach a Dask scheduler within 1 s"),
        # Found only once the folders are made: they are removed again.
        (["--turntable", "2", "-o", "{d}/new/sub/f{{i}}.png", "--scheduler", "tcp://127.0.0.1:9", "--timeout", "1"],
         r"--scheduler tcp://127\.0\.0\.1:9: cannot reach a Dask scheduler within 1 s"),
        (["--turntable", "2", "--sweep", "camera.up=[[0,1,0]]", "-o", "{d}/f{{i}}.png"], "turntable sets camera"),
        (["--turntable", "2"], "-o: a sequence needs an output pattern"),
        (["--turntable", "2", "-o", "{d}/f{{i}}.png", "--scheduler", "sync", "--workers", "2"], "--workers: only for"),
    ],
)  # fmt: skip
def test_cli_bad_input_is_one_line_and_status_2(scene_dir, tmp_path, capsys, extra, message):
    import re

    d = tmp_path / "out"
    d.mkdir()
    args = [a.format(d=d) if "{d}" in a else a.replace("{{", "{").replace("}}", "}") for a in extra]
    try:
        status = main(["render", str(scene_dir / "scene" / "s.toml"), *args])
    except SystemExit as exc:  # argparse's own checks exit (with status 2) as for any bad argument
        status = exc.code
    assert status == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert re.search(message, err), err
    assert list(d.iterdir()) == []  # nothing rendered, no manifest


def test_missing_output_folders_are_made(scene_dir, tmp_path):
    # -o names the frames' folder, as a renderer's output path does; the bad-input
    # cases above check that a refused job makes none.
    status = main(["render", str(scene_dir / "scene" / "s.toml"), "--sweep", "materials.m.shininess=[1,5]",
                   "-o", str(tmp_path / "new" / "sub" / "f{i}.png"), "--scheduler", "sync", "--quiet"])  # fmt: skip
    assert status == 0
    assert sorted(p.name for p in (tmp_path / "new" / "sub").iterdir()) == ["f0.png", "f1.png", "manifest.jsonl"]


def test_contact_sheet_tiles_the_frames(scene_dir, tmp_path, capsys):
    from PIL import Image

    out = tmp_path / "out"
    out.mkdir()
    sheet = tmp_path / "sheet.png"
    args = ["render", str(scene_dir / "scene" / "s.toml"), "--sweep", "materials.m.shininess=[1, 5, 20, 50, 100]"]
    assert main([*args, "-o", str(out / "a{i}.exr"), "--scheduler", "sync", "--contact-sheet", str(sheet)]) == 0
    img = np.asarray(Image.open(sheet).convert("RGB"))
    # 5 frames: one row of 48x36 tiles with 18 px captions and 4 px gaps.
    assert img.shape == (36 + 18 + 4 + 4, 5 * (48 + 4) + 4, 3)
    # The first tile is the first frame, shown as its beauty over the background, sRGB-encoded.
    from raycaster.contact_sheet import read_display

    np.testing.assert_array_equal(img[4 : 4 + 36, 4 : 4 + 48], read_display(out / "a0.exr"))
    assert img[4 + 36 : 4 + 36 + 18, 4 : 4 + 48].max() > 150  # a caption is drawn


def test_contact_sheet_over_a_frame_or_an_input_is_refused(scene_dir, tmp_path, capsys):
    # The sheet, written last, replaced frame 0 (whose manifest sha256 was then
    # wrong) or a file the scene reads, such as its mesh's material library.
    out = tmp_path / "out"
    out.mkdir()
    mtl = scene_dir / "meshes" / "tet.mtl"
    before = mtl.read_bytes()
    args = ["render", str(scene_dir / "scene" / "s.toml"), "--sweep", "materials.m.shininess=[1, 5]", "-q"]
    args += ["-o", str(out / "a{i}.png"), "--scheduler", "sync"]
    capsys.readouterr()
    assert main([*args, "--contact-sheet", str(out / "a0.png")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "is frame 0's output too" in err, err
    from PIL import Image

    texture = mtl.with_suffix(".png")
    Image.new("RGB", (2, 2), (200, 100, 50)).save(texture)
    original = texture.read_bytes()
    mtl.write_text(MTL + "map_Kd tet.png\n")
    assert main([*args, "--contact-sheet", str(texture)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "is an input of this sequence" in err, err
    assert texture.read_bytes() == original
    assert not list(out.iterdir())
    mtl.write_bytes(before)


def test_sync_needs_no_dask(scene_dir, tmp_path):
    code = (
        "import sys, raycaster; sys.modules['distributed'] = None; sys.modules['dask'] = None\n"
        "import warnings; warnings.simplefilter('error')\n"
        f"from raycaster.cli import main; sys.exit(main(['render', {str(scene_dir / 'scene' / 's.toml')!r}, "
        f"'--sweep', 'materials.m.shininess=[1,5]', '-o', {str(tmp_path / 'f{i}.png')!r}]))\n"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    # The default for several frames is local; without distributed it says so and renders here.
    assert proc.returncode == 0, proc.stderr
    assert "warning: Dask's distributed is not installed" in proc.stderr
    assert (tmp_path / "f0.png").exists() and (tmp_path / "f1.png").exists()
    # Asked for by name, local without distributed is one line and status 2.
    code = code.replace("'-o',", "'--scheduler', 'local', '-o',").replace("f{i}.png", "g{i}.png")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.startswith("error: --scheduler local: needs Dask's distributed") and proc.stderr.count("\n") == 1
    assert not list(tmp_path.glob("g*.png"))


def test_default_falls_back_to_sync_with_a_warning(scene_dir, tmp_path, monkeypatch):
    monkeypatch.setattr(seq, "_have_distributed", lambda: False)
    with pytest.warns(RaycasterWarning, match="not installed"):
        recs = seq.render_sequence(
            scene_dir / "scene" / "s.toml", {"materials.m.shininess": [1, 2]}, str(tmp_path / "f{i}.png")
        )
    assert recs.workers == 1 and len(recs) == 2


def test_gltf_needs_a_toml_scene(tmp_path):
    with pytest.raises(SceneError, match="a glTF file has none"):
        seq.render_sequence(SCENES / "gltf-lights.gltf", {"materials.m.shininess": [1]}, str(tmp_path / "f{i}.png"))


def test_a_worker_builds_the_bvh_once(scene_dir, tmp_path):
    """A material sweep on one worker: every frame after the first finds the tessellations and BVHs built."""
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cluster:
        with Client(cluster) as client:
            recs = seq.render_sequence(
                scene_dir / "scene" / "s.toml", {"materials.m.shininess": [1, 2, 3, 4]}, str(tmp_path / "f{i}.png"),
                client=client, threads=1,
            )  # fmt: skip
    # (A re-parsed primitive is tessellated again, cheaply; its BVH, keyed by its parameters, is not rebuilt.)
    # The embree backend builds one BVH per shape (2) and places them; embreex (no numba) one flattened BVH.
    builds = [(r["builds"]["bvh"], r["builds"]["geometry"], r["builds"].get("place", 0)) for r in recs]
    assert builds[0][0] >= 1
    assert all(b == builds[0] for b in builds), builds
    # The same in this process (sync), with the document's render cache handed from frame to frame.
    recs = seq.render_sequence(
        scene_dir / "scene" / "s.toml", {"lights[0].position": [[3, 4, 5], [1, 1, 1], [0, 5, 0]]},
        str(tmp_path / "g{i}.png"), scheduler="sync",
    )  # fmt: skip
    assert all(r["builds"]["bvh"] == recs[0]["builds"]["bvh"] >= 1 for r in recs)


def _processes_with(mark: str) -> list[int]:
    """Processes whose environment holds ``mark`` (the command's and every process it started)."""
    found = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if mark.encode() in (d / "environ").read_bytes():
                    found.append(int(d.name))
            except OSError:
                continue
    return found


@pytest.mark.skipif(not Path("/proc/self/environ").exists(), reason="needs /proc to find the workers")
@pytest.mark.parametrize("scheduler", ["sync", "local"])
def test_ctrl_c_cancels_and_leaves_only_whole_frames(scene_dir, tmp_path, scheduler):
    import signal
    import time
    import uuid

    out = tmp_path / "out"
    out.mkdir()
    mark = f"RAYCASTER_TEST_MARK={uuid.uuid4().hex}"
    env = {**os.environ, "PYTHONPATH": str(ROOT), mark.split("=")[0]: mark.split("=")[1]}
    cmd = [sys.executable, "-m", "raycaster.cli", "render", str(scene_dir / "scene" / "s.toml"), "--width", "400"]
    cmd += ["--height", "300", "--sweep", "materials.m.shininess=1:100:80", "-o", str(out / "f{i:02d}.exr")]
    cmd += ["--scheduler", scheduler, "--threads", "1"] + (["--workers", "2"] if scheduler == "local" else [])
    proc = subprocess.Popen(cmd, env=env, stderr=subprocess.PIPE, text=True)
    manifest = out / "manifest.jsonl"
    deadline = time.monotonic() + 90
    while not (manifest.exists() and manifest.read_text().count("\n") >= 2) and time.monotonic() < deadline:
        assert proc.poll() is None, proc.stderr.read()
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    try:
        err = proc.communicate(timeout=60)[1]
    finally:
        proc.kill()
    assert proc.returncode == 130, err
    assert "interrupted: stopped;" in err and "Traceback" not in err, err
    lines = [json.loads(x) for x in manifest.read_text().splitlines()]
    frames = sorted(p.name for p in out.glob("f*.exr"))
    assert 2 <= len(frames) < 80
    # Every frame under its final name is whole: in the manifest, with its hash; no temporary file is left.
    assert sorted(x["file"] for x in lines) == frames
    for x in lines:
        assert seq.sha256_file(out / x["file"]) == x["sha256"]
    assert sorted(p.name for p in out.iterdir()) == sorted([*frames, "manifest.jsonl"])
    time.sleep(1.0)
    assert _processes_with(mark) == []  # the cluster's workers are gone too


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.skipif(not Path("/proc/self/environ").exists(), reason="needs /proc to find the workers")
def test_a_running_scheduler_over_tcp(scene_dir, tmp_path, capsys):
    """``dask scheduler`` and ``dask worker`` started on loopback, as a user would; frames equal the single renders."""
    import time
    import uuid

    dask_cmd = Path(sys.executable).with_name("dask")
    if not dask_cmd.exists():
        pytest.skip("the dask command is not installed beside this Python")
    port = _free_port()
    mark = uuid.uuid4().hex
    env = {**os.environ, "PYTHONPATH": str(ROOT), "RAYCASTER_TEST_MARK": mark}
    address = f"tcp://127.0.0.1:{port}"
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL, "env": env}
    procs = [subprocess.Popen([str(dask_cmd), "scheduler", "--host", "127.0.0.1", "--port", str(port),
                               "--dashboard-address", ":0"], **quiet)]  # fmt: skip
    try:
        procs.append(subprocess.Popen([str(dask_cmd), "worker", address, "--nthreads", "1", "--no-dashboard"], **quiet))
        out = tmp_path / "out"
        out.mkdir()
        args = ["render", str(scene_dir / "scene" / "s.toml"), "--turntable", "3", "-o", str(out / "t{i}.png")]
        assert main([*args, "--scheduler", address, "--timeout", "60", "--threads", "1"]) == 0
        assert "3 frames (3 rendered)" in capsys.readouterr().err
        for k, rec in enumerate(json.loads(x) for x in (out / "manifest.jsonl").read_text().splitlines()):
            eye, up = rec["values"]["camera.eye"], rec["values"]["camera.up"]
            ref = single_render(tmp_path, scene_dir, tmp_path / f"tt{rec['frame']}.png", eye=eye, up=up)
            assert (out / rec["file"]).read_bytes() == ref.read_bytes(), k
    finally:
        for p in reversed(procs):
            p.terminate()
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
    deadline = time.monotonic() + 20
    while _processes_with(mark) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert _processes_with(mark) == []


def test_geometry_sweeps_are_the_single_renders(scene_dir, tmp_path):
    """Sweeps that rebuild geometry: the tessellation tolerance (the sphere) and an object's transform (the mesh)."""
    out = tmp_path / "out"
    out.mkdir()
    tolerances = [0.25, 2.0]
    moves = [[1.1, -0.3, 0.2], [-1.0, 0.4, 0.0]]
    sweeps = [
        ("image.tessellation_tolerance", tolerances),
        ("objects[1].transform", [{"translate": m} for m in moves]),
    ]
    recs = seq.render_sequence(scene_dir / "scene" / "s.toml", sweeps, str(out / "g{i}.png"), scheduler="sync")
    base = write_scene(tmp_path / "base.toml", scene_dir).read_text()
    i = 0
    for tol in tolerances:
        for m in moves:
            text = base.replace("[image]\n", f"[image]\ntessellation_tolerance = {tol!r}\n", 1)
            text = text.replace("translate = [1.1, -0.3, 0.2]", f"translate = {toml_value([float(x) for x in m])}")
            path = tmp_path / f"geo{i}.toml"
            path.write_text(text)
            assert main(["render", str(path), "-o", str(tmp_path / f"geo{i}.png"), "-q"]) == 0
            assert (out / f"g{i}.png").read_bytes() == (tmp_path / f"geo{i}.png").read_bytes(), i
            i += 1
    assert len(recs) == 4
    # Each edit took effect: another transform, another image.
    assert (out / "g0.png").read_bytes() != (out / "g1.png").read_bytes()
