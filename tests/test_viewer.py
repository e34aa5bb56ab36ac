"""The live viewer's API (``raycaster view``), through Starlette's test client and as a served command.

Expected images and probes come from the CLI itself run on the scene file with
the edited values written in by plain text substitution in the test (not by
the viewer's own TOML writer): the issue's guarantee is that the two agree
pixel for pixel.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
import tomllib
import warnings
from pathlib import Path

import numpy as np
import pytest
from conftest import SCENES, assert_finite, assert_valid_frame

pytest.importorskip("starlette")
pytest.importorskip("httpx")

with warnings.catch_warnings():
    # Newer Starlettes prefer the httpx2 package for their test client; httpx works with every version.
    warnings.simplefilter("ignore")
    from starlette.testclient import TestClient

from raycaster import cli
from raycaster.errors import RaycasterWarning
from raycaster.film import PASSES
from raycaster.geometry import scene_cache
from raycaster.viewer import state as state_module
from raycaster.viewer.app import MAX_BODY_BYTES, create_app
from raycaster.viewer.state import ViewerState

#: The passes offered for an untextured scene (all of the test scenes here but
#: scenes/textured.toml): the uv pass is filled only on the textured path.
UNTEXTURED = [p for p in PASSES if p != "uv"]
LECTURE = SCENES / "lecture.toml"
SPOT = SCENES / "spotlight.toml"

#: Edits of the lecture scene, and the same values written into its text by hand.
EDITS = {
    "materials.shiny_50.shininess": 12,
    "lights[0].position": [2.5, 3, 7],
    "camera.eye": [1, 0.5, 9],
}
SUBSTITUTIONS = [
    ("shininess = 50", "shininess = 12"),
    ("position = [-3, 4, 8]", "position = [2.5, 3, 7]"),
    ("eye = [0, 0, 9]", "eye = [1, 0.5, 9]"),
]


def edited_copy(tmp_path: Path, source: Path = LECTURE, subs=SUBSTITUTIONS) -> Path:
    text = source.read_text()
    for old, new in subs:
        assert text.count(old) == 1, old
        text = text.replace(old, new)
    path = tmp_path / source.name
    path.write_text(text)
    return path


def client(path: Path = LECTURE, **kwargs) -> TestClient:
    return TestClient(create_app(ViewerState.from_file(path), **kwargs))


def run_cli(capsys, *args: str) -> tuple[int, str, str]:
    capsys.readouterr()
    status = cli.main(list(args))
    out, err = capsys.readouterr()
    return status, out, err


def png_pixels(data_or_path) -> np.ndarray:
    import OpenImageIO as oiio

    path = data_or_path
    if isinstance(data_or_path, bytes):
        assert data_or_path[:8] == b"\x89PNG\r\n\x1a\n"
        path = Path(os.environ.get("TMPDIR", "/tmp")) / f"viewer-test-{os.getpid()}-{threading.get_ident()}.png"
        path.write_bytes(data_or_path)
    try:
        inp = oiio.ImageInput.open(str(path))
        assert inp is not None, oiio.geterror()
        spec = inp.spec()
        pixels = np.asarray(inp.read_image(0, 0, 0, spec.nchannels, oiio.UINT8)).reshape(spec.height, spec.width, -1)
        inp.close()
        return pixels
    finally:
        if isinstance(data_or_path, bytes):
            path.unlink(missing_ok=True)


def exr_channels(path: Path) -> tuple[list[str], np.ndarray]:
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(str(path))
    assert inp is not None, oiio.geterror()
    spec = inp.spec()
    data = np.asarray(inp.read_image(0, 0, 0, spec.nchannels, oiio.FLOAT)).reshape(spec.height, spec.width, -1)
    inp.close()
    return list(spec.channelnames), data


def assert_one_line_error(response, status: int = 400, *fragments: str) -> None:
    assert response.status_code == status, response.text
    text = response.text
    assert text.startswith("error: ") and text.endswith("\n") and text.count("\n") == 1, repr(text)
    assert "Traceback" not in text
    for fragment in fragments:
        assert fragment in text, text


# -- the scene as JSON ------------------------------------------------------------


def test_scene_json_has_the_files_key_paths_and_the_values_in_effect(tmp_path):
    path = tmp_path / "partial.toml"
    path.write_text(
        '[materials.m]\ndiffuse = [0.5, 0.5, 0.5]\n\n[[lights]]\ntype = "point"\nposition = [1, 2, 3]\n\n'
        '[[objects]]\nshape = "sphere"\ncenter = [0, 0, 0]\nradius = 1\nmaterial = "m"\n'
    )
    data = client(path).get("/api/scene").json()
    # What the file gives, at its key paths...
    assert data["materials"]["m"]["diffuse"] == [0.5, 0.5, 0.5]
    assert data["lights"][0]["position"] == [1, 2, 3]
    assert data["objects"][0] == {"shape": "sphere", "center": [0, 0, 0], "radius": 1, "material": "m"}
    # ...and the defaults scene-format.md gives for what it leaves out.
    assert data["materials"]["m"]["shininess"] == 1.0
    assert data["materials"]["m"]["specular"] == [0.0, 0.0, 0.0]
    assert data["lights"][0]["attenuation"] == [1.0, 0.0, 0.0]
    assert data["camera"]["eye"] == [0.0, 0.0, 5.0] and data["camera"]["fov"] == 45.0
    assert data["image"]["width"] == 640 and data["image"]["height"] == 480


def test_scene_json_of_the_lecture_holds_every_value_of_the_file():
    data = client().get("/api/scene").json()

    def leaves(node, key=()):
        if isinstance(node, dict):
            for k, v in node.items():
                yield from leaves(v, (*key, k))
        elif isinstance(node, list) and node and isinstance(node[0], dict):
            for i, v in enumerate(node):
                yield from leaves(v, (*key, i))
        else:
            yield key, node

    file = tomllib.loads(LECTURE.read_text())
    for key, value in leaves(file):
        node = data
        for k in key:
            node = node[k]
        assert node == value, key


# -- edits and the CLI's pixels -----------------------------------------------------


def test_render_after_edits_is_the_clis_render_of_the_edited_file(tmp_path, capsys):
    c = client()
    response = c.post("/api/edit", json=EDITS)
    assert response.status_code == 200, response.text
    assert response.json()["materials"]["shiny_50"]["shininess"] == 12
    assert response.json()["lights"][0]["position"] == [2.5, 3, 7]
    edited = edited_copy(tmp_path)
    for pass_name in UNTEXTURED:
        got = c.get(f"/api/render?width=160&height=120&pass={pass_name}&format=png")
        assert got.status_code == 200 and got.headers["content-type"] == "image/png", got.text
        out = tmp_path / f"cli-{pass_name}.png"
        status, _, err = run_cli(
            capsys,
            "render",
            str(edited),
            "-o",
            str(out),
            "--width",
            "160",
            "--height",
            "120",
            "--pass",
            pass_name,
            "-q",
        )
        assert status == 0, err
        mine, theirs = png_pixels(got.content), png_pixels(out)
        assert mine.shape == theirs.shape == (120, 160, 3)
        assert theirs.any(), pass_name  # not a black image on both sides
        np.testing.assert_array_equal(mine, theirs, err_msg=pass_name)


def test_exr_after_edits_is_the_clis_exr_of_the_edited_file(tmp_path, capsys):
    c = client()
    assert c.post("/api/edit", json=EDITS).status_code == 200
    got = c.get("/api/render?width=96&height=72&format=exr")
    assert got.status_code == 200 and got.headers["content-type"] == "image/x-exr"
    assert got.headers["content-disposition"] == 'inline; filename="lecture.exr"'
    mine_path = tmp_path / "viewer.exr"
    mine_path.write_bytes(got.content)
    out = tmp_path / "cli.exr"
    status, _, err = run_cli(
        capsys, "render", str(edited_copy(tmp_path)), "-o", str(out), "--width", "96", "--height", "72", "-q"
    )
    assert status == 0, err
    names, mine = exr_channels(mine_path)
    names_cli, theirs = exr_channels(out)
    assert names == names_cli and "specular.R" in names
    z = names.index("Z")
    finite = [i for i in range(len(names)) if i != z]
    assert_finite(mine[..., finite], theirs[..., finite])
    assert not np.isnan(mine[..., z]).any()
    np.testing.assert_array_equal(mine, theirs)


def test_probe_is_the_clis_probe_of_the_edited_file(tmp_path, capsys):
    c = client()
    assert c.post("/api/edit", json=EDITS).status_code == 200
    edited = edited_copy(tmp_path)
    for col, row in ((80, 60), (0, 0), (120, 61)):
        got = c.get(f"/api/probe?x={col}&y={row}&width=160&height=120")
        assert got.status_code == 200, got.text
        status, out, err = run_cli(
            capsys, "probe", str(edited), str(row), str(col), "--width", "160", "--height", "120", "--json"
        )
        assert status == 0, err
        mine, theirs = got.json(), json.loads(out)
        # The one field that differs by construction: the file the CLI read.
        assert theirs.pop("scene") == str(edited) and mine.pop("scene") == str(LECTURE)
        assert mine == theirs
    assert c.get("/api/probe?x=80&y=60&width=160&height=120").json()["hit"] is True


def test_probe_without_edits_equals_the_cli_whole(capsys):
    got = client().get("/api/probe?x=320&y=120").json()
    status, out, _ = run_cli(capsys, "probe", str(LECTURE), "120", "320", "--json")
    assert status == 0
    assert got == json.loads(out)
    assert got["hit"] and got["object"] and len(got["lights"]) == 1


def test_copy_scene_toml_is_the_edited_file(tmp_path):
    c = client()
    assert c.post("/api/edit", json=EDITS).status_code == 200
    response = c.get("/api/scene?format=toml")
    assert response.status_code == 200
    assert tomllib.loads(response.text) == tomllib.loads(edited_copy(tmp_path).read_text())


def test_an_edit_written_again_replaces_the_first_and_key_spellings_are_one():
    c = client()
    c.post("/api/edit", json={"lights[0].position": [1, 1, 1]})
    c.post("/api/edit", json={"lights[0]": {"type": "point", "position": [5, 5, 5], "diffuse": [1, 1, 1]}})
    data = c.post("/api/edit", json={"lights[ 0 ].position": [2, 2, 2]}).json()
    # The later whole-table edit replaced the light; the position written after it applies over it.
    assert data["lights"][0]["position"] == [2, 2, 2]
    assert data["lights"][0]["specular"] == [0.0, 0.0, 0.0]  # the replaced light's own default
    text = c.get("/api/scene?format=toml").text
    assert tomllib.loads(text)["lights"][0] == {"type": "point", "position": [2, 2, 2], "diffuse": [1, 1, 1]}


def test_light_material_and_camera_edits_rebuild_no_bvh():
    state = ViewerState.from_file(LECTURE)
    state.frame(160, 120)
    before = dict(scene_cache(state.current_scene()).counts)
    for edit in (
        {"materials.shiny_50.shininess": 3},
        {"lights[0].position": [0, 5, 5], "lights[0].diffuse": [0.5, 0.5, 0.5]},
        {"materials.shiny_5.diffuse": [0.1, 0.7, 0.1]},
    ):
        state.edit(edit)
        state.frame(160, 120)
    counts = scene_cache(state.current_scene()).counts
    # (A re-parsed primitive finds its cached triangles by its parameters; its BVH is kept.)
    assert counts["bvh"] == before["bvh"] >= 1


# -- bad requests: 400 and one line, the scene unchanged ---------------------------


@pytest.mark.parametrize(
    ("body", "fragment"),
    [
        ({"materials.shiny_50.shininess": -1}, "materials.shiny_50.shininess: expected a number > 0, got -1"),
        ({"materials.shiny_50.shinyness": 3}, "materials.shiny_50.shinyness: unknown key"),
        ({"lights[7].position": [0, 0, 0]}, "lights[7]: no such entry"),
        ({"materials.nope.shininess": 3}, "materials.nope"),
        ({"lights[0].position": None}, "lights[0].position: null"),
        ({"lights[0].position": [0, "x", 0]}, "lights[0].position"),
        ({"camera.eye": [0, 0, 0]}, "camera"),  # at the look_at point: no view direction
        ({"camera..eye": [0, 0, 1]}, "not a key path"),
        ({"materials.shiny_50.shininess": 5, "lights[0].cutoff": 10}, "lights[0].cutoff"),  # all or nothing
        # Only the scene file's own files are opened (no probing of the server's disk).
        ({"objects[0]": {"shape": "mesh", "file": "/etc/hostname"}}, "objects[0].file: the viewer opens only"),
        ({"objects[1].shape": "mesh", "objects[1].file": "../x.obj"}, "objects[1].file: the viewer opens only"),
    ],
)
def test_a_bad_edit_is_400_one_line_and_changes_nothing(body, fragment):
    c = client()
    before = c.get("/api/scene")
    response = c.post("/api/edit", json=body)
    assert_one_line_error(response, 400, fragment)
    after = c.get("/api/scene")
    assert after.json() == before.json()
    assert after.headers["x-raycaster-version"] == before.headers["x-raycaster-version"] == "0"
    assert c.get("/api/render?width=32&height=24").status_code == 200  # and the server still renders


@pytest.mark.parametrize(
    ("content", "headers", "status", "fragment"),
    [
        (b"{", {"content-type": "application/json"}, 400, "not JSON"),
        (b"[1, 2]", {"content-type": "application/json"}, 400, "expected a JSON object"),
        (b'"text"', {"content-type": "application/json"}, 400, "expected a JSON object"),
        (b"[" * 100_000 + b"]" * 100_000, {"content-type": "application/json"}, 413, "bytes"),
        (b"[" * 20_000 + b"]" * 20_000, {"content-type": "application/json"}, 400, "not JSON"),
        (b'{"camera.eye": [0, 0, 9]}', {"content-type": "text/plain"}, 415, "Content-Type: application/json"),
        (b'{"camera.eye": NaN}', {"content-type": "application/json"}, 400, "camera.eye"),
        (b"\xff\xfe", {"content-type": "application/json"}, 400, "not JSON"),
    ],
)
def test_a_malformed_edit_request_is_refused_in_one_line(content, headers, status, fragment):
    c = client()
    assert_one_line_error(c.post("/api/edit", content=content, headers=headers), status, fragment)
    assert c.get("/api/scene").headers["x-raycaster-version"] == "0"


def test_a_body_over_the_limit_is_refused_without_reading_it_all():
    c = client()
    big = json.dumps({"camera.eye": [0, 0, 9], "pad": "x" * MAX_BODY_BYTES}).encode()
    assert_one_line_error(c.post("/api/edit", content=big, headers={"content-type": "application/json"}), 413)

    def chunks():  # no Content-Length: the limit holds for a streamed body too
        yield b'{"camera.eye": [0, 0, 9], "pad": "'
        for _ in range(MAX_BODY_BYTES // 1024 + 2):
            yield b"x" * 1024
        yield b'"}'

    assert_one_line_error(c.post("/api/edit", content=chunks(), headers={"content-type": "application/json"}), 413)


@pytest.mark.parametrize(
    ("query", "fragment"),
    [
        ("width=0", "width: expected a whole number >= 1, got 0"),
        ("width=abc", "width"),
        ("width=-5", "width"),
        ("width=1e3", "width"),
        ("width=99999999999999999999", "width"),
        ("height=12.5", "height"),
        ("pass=nope", "pass: unknown pass 'nope'"),
        ("format=gif", "format: expected png or exr"),
        ("format=exr&pass=diffuse", "only for PNG"),
        ("widht=10", "unknown parameter 'widht'"),
        ("width=10&width=20", "given twice"),
    ],
)
def test_bad_render_parameters_are_400(query, fragment):
    assert_one_line_error(client().get(f"/api/render?{query}"), 400, fragment)


def test_a_render_too_large_for_memory_is_400_not_an_allocation(monkeypatch):
    monkeypatch.setenv("RAYCASTER_MEMORY_LIMIT", "64M")
    c = client()
    assert_one_line_error(c.get("/api/render?width=4000&height=4000"), 400, "width, height:", "64.0 MiB")
    assert c.get("/api/render?width=64&height=48").status_code == 200


@pytest.mark.parametrize(
    ("query", "fragment"),
    [
        ("", "x=COL&y=ROW"),
        ("x=5", "x=COL&y=ROW"),
        ("x=700&y=5", "outside the 640x240 image"),
        ("x=5&y=5&width=0", "width"),
        ("x=-1&y=5", "x:"),
        ("x=5&y=5&z=1", "unknown parameter 'z'"),
    ],
)
def test_bad_probe_parameters_are_400(query, fragment):
    assert_one_line_error(client().get(f"/api/probe?{query}"), 400, fragment)


# -- only its own page and assets ----------------------------------------------------


def test_the_page_and_its_assets_are_served_with_the_pass_registry():
    c = client()
    page = c.get("/")
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    config = json.loads(page.text.split('<script id="config" type="application/json">')[1].split("</script>")[0])
    assert config["passes"] == UNTEXTURED
    assert c.get("/static/viewer.js").headers["content-type"].startswith("text/javascript")
    assert c.get("/static/viewer.css").status_code == 200


@pytest.mark.parametrize(
    "path",
    [
        "/static/../../pyproject.toml",
        "/static/%2e%2e/%2e%2e/pyproject.toml",
        "/static/..%2f..%2fpyproject.toml",
        "/static/state.py",
        "/static/index.html",
        "/static//etc/passwd",
        "/static/%2fetc%2fpasswd",
        "/scenes/lecture.toml",
        "/raycaster/viewer/app.py",
        "/api/../pyproject.toml",
        "/etc/passwd",
    ],
)
def test_no_file_is_served_from_a_request_path(path):
    response = client().get(path)
    assert response.status_code == 404, (path, response.status_code)
    assert "[project]" not in response.text and "root:" not in response.text and "import" not in response.text


def test_wrong_method_is_one_line():
    c = client()
    assert_one_line_error(c.get("/api/edit"), 405)
    assert_one_line_error(c.delete("/api/scene"), 405)


def test_a_foreign_host_header_is_refused_when_serving_loopback():
    app = create_app(ViewerState.from_file(LECTURE), allowed_hosts=("127.0.0.1", "localhost", "[::1]"))
    assert TestClient(app, base_url="http://127.0.0.1:8765").get("/api/scene").status_code == 200
    assert TestClient(app, base_url="http://localhost:8765").get("/").status_code == 200
    assert TestClient(app, base_url="http://[::1]:8765").get("/").status_code == 200
    assert_one_line_error(TestClient(app, base_url="http://evil.example:8765").get("/api/scene"), 400, "Host")
    assert_one_line_error(TestClient(app, base_url="http://127.0.0.1.evil.example").get("/"), 400, "Host")


# -- concurrency: latest edit wins, edits never interleave --------------------------


def test_an_edit_cancels_the_render_in_progress_and_the_newest_is_rendered(monkeypatch):
    state = ViewerState.from_file(LECTURE)
    real_render = state_module.render
    started = threading.Event()
    calls = []

    def render(scene, *args, cancel=None, **kwargs):
        calls.append(scene.materials["shiny_50"].shininess)
        if len(calls) == 1:
            started.set()
            # Hold the first render until the edit has set its cancel event:
            # the real render then stops before its first band.
            assert cancel.wait(30)
        return real_render(scene, *args, cancel=cancel, **kwargs)

    monkeypatch.setattr(state_module, "render", render)
    results = []
    worker = threading.Thread(target=lambda: results.append(state.frame(64, 48)))
    worker.start()
    assert started.wait(30)
    state.edit({"materials.shiny_50.shininess": 7})
    worker.join(60)
    assert not worker.is_alive()
    (result,) = results
    assert calls == [50.0, 7.0]
    assert result.version == 1 and result.restarts == 1
    # And the frame is that of the edited scene, from an untouched render.
    monkeypatch.setattr(state_module, "render", real_render)
    fresh = ViewerState(state.doc.__class__(state.doc.data, LECTURE))
    fresh.edit({"materials.shiny_50.shininess": 7})
    want = fresh.frame(64, 48).frame
    assert_valid_frame(result.frame)
    assert_valid_frame(want)
    assert want.color.any()
    np.testing.assert_array_equal(result.frame.color, want.color)


def test_concurrent_edits_never_interleave():
    state = ViewerState.from_file(LECTURE)
    app_client = TestClient(create_app(state))
    errors: list = []
    seen: list = []

    def writer(k: int) -> None:
        for j in range(6):
            v = k * 10 + j + 1
            r = app_client.post("/api/edit", json={"materials.shiny_50.shininess": v, "lights[0].position": [v, v, v]})
            if r.status_code != 200 or r.json()["lights"][0]["position"] != [v, v, v]:
                errors.append(r.text)

    def reader() -> None:
        for _ in range(30):
            data = app_client.get("/api/scene").json()
            seen.append((data["materials"]["shiny_50"]["shininess"], data["lights"][0]["position"]))

    threads = [threading.Thread(target=writer, args=(k,)) for k in range(4)] + [threading.Thread(target=reader)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    assert not errors
    assert state.version == 24
    # Never half an edit: a shininess always with its own position.
    for shininess, position in [*seen, (state.scene_json()["materials"]["shiny_50"]["shininess"],
                                        state.scene_json()["lights"][0]["position"])]:  # fmt: skip
        assert position in ([-3, 4, 8], [shininess] * 3), (shininess, position)


def test_renders_from_many_threads_each_see_one_whole_version():
    state = ViewerState.from_file(LECTURE)
    results: list = []

    def ask() -> None:
        for _ in range(3):
            results.append(state.frame(80, 30))

    def edit() -> None:
        for v in (2, 3, 4, 5):
            state.edit({"materials.shiny_50.shininess": v})
            time.sleep(0.01)

    threads = [threading.Thread(target=ask) for _ in range(3)] + [threading.Thread(target=edit)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    assert len(results) == 9
    expected = {}
    for v, shininess in enumerate((50, 2, 3, 4, 5)):
        ref = ViewerState.from_file(LECTURE)
        if v:
            ref.edit({"materials.shiny_50.shininess": shininess})
        want = ref.frame(80, 30).frame
        assert_valid_frame(want)
        assert want.color.any()
        expected[v] = want.color
    for r in results:
        assert_valid_frame(r.frame)
        np.testing.assert_array_equal(r.frame.color, expected[r.version])


# -- the command -------------------------------------------------------------------


def _start_view(*args: str) -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "raycaster.cli", "view", *args, "--no-browser", "--port", "0"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    line = proc.stdout.readline()
    if not line:
        proc.kill()
        raise AssertionError(proc.stderr.read())
    assert line.startswith("raycaster view: http://127.0.0.1:"), line
    return proc, line.split()[2]


def test_view_serves_and_stops_on_ctrl_c_with_130():
    import httpx

    proc, url = _start_view(str(LECTURE))
    try:
        with httpx.Client(base_url=url, timeout=60) as http:
            assert http.get("/").status_code == 200
            assert http.post("/api/edit", json={"materials.shiny_50.shininess": 9}).status_code == 200
            png = http.get("/api/render?width=64&height=48")
            assert png.status_code == 200 and png.content[:4] == b"\x89PNG"
            assert http.get("/api/render?width=0").status_code == 400
            assert http.get("/").status_code == 200  # still serving after a bad request
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            status = proc.wait(30)
        finally:
            proc.kill()
    err = proc.stderr.read()
    assert status == 130, err
    assert "Traceback" not in err
    assert err.strip().splitlines()[-1] == "interrupted: the viewer has stopped"


def test_view_refuses_bad_input_in_one_line(tmp_path):
    gltf = SCENES / "gltf-lights.gltf"
    for args, fragment in (
        ([str(tmp_path / "missing.toml")], "missing.toml"),
        ([str(gltf)], "a glTF file has none"),
        ([str(LECTURE), "--port", "70000"], "--port"),
    ):
        proc = subprocess.run(
            [sys.executable, "-m", "raycaster.cli", "view", *args, "--no-browser"],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert proc.returncode == 2, proc.stderr
        assert proc.stderr.count("\n") == 1 and fragment in proc.stderr, proc.stderr
        assert proc.stdout == ""


def test_view_reports_a_port_in_use_in_one_line():
    import socket

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen(1)
        port = taken.getsockname()[1]
        proc = subprocess.run(
            [sys.executable, "-m", "raycaster.cli", "view", str(LECTURE), "--no-browser", "--port", str(port)],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
    assert proc.returncode == 2
    assert (
        proc.stderr.startswith(f"error: --host 127.0.0.1 --port {port}: cannot listen there")
        and proc.stderr.count("\n") == 1
    )


def test_serving_beyond_loopback_warns(monkeypatch):
    from raycaster.viewer import server

    real = server.is_loopback
    assert real("127.0.0.1") and real("127.3.0.1") and real("::1") and real("[::1]") and real("localhost")
    assert not real("0.0.0.0") and not real("192.168.1.5") and not real("::") and not real("example.com")
    # Bound to loopback all the same: the test exposes nothing, only takes the non-loopback path.
    monkeypatch.setattr(server, "is_loopback", lambda host: False)
    with pytest.warns(RaycasterWarning, match="anyone who can reach this machine"):
        s = server.ViewerServer(ViewerState.from_file(LECTURE), host="127.0.0.1", port=0)
    s.socket.close()
    # Frames for another machine are compressed (stored ones, 900 KiB each, are for loopback).
    assert s.state.png_settings == state_module.PNG_NETWORK


def test_png_settings_change_the_bytes_not_the_pixels(capsys, tmp_path):
    from raycaster.viewer import server

    s = server.ViewerServer(ViewerState.from_file(LECTURE), host="127.0.0.1", port=0)
    s.socket.close()
    assert s.state.png_settings == state_module.PNG_LOOPBACK
    frame = s.state.frame(96, 72).frame
    stored = s.state.encode(frame, "png")
    s.state.png_settings = state_module.PNG_NETWORK
    compressed = s.state.encode(frame, "png")
    assert len(stored) > 96 * 72 * 3 > len(compressed)  # level 0 stores the rows; level 1 compresses them
    out = tmp_path / "cli.png"
    status, _, err = run_cli(capsys, "render", str(LECTURE), "-o", str(out), "--width", "96", "--height", "72", "-q")
    assert status == 0, err
    cli_pixels = png_pixels(out)
    assert np.array_equal(png_pixels(stored), cli_pixels) and np.array_equal(png_pixels(compressed), cli_pixels)
    s.state.cleanup()


def test_spot_controls_are_in_the_scene_json():
    data = client(SPOT).get("/api/scene").json()
    light = data["lights"][0]
    assert light["cutoff"] == 30 and light["exponent"] == 2 and light["penumbra"] == 8
    c = client(SPOT)
    assert c.post("/api/edit", json={"lights[0].cutoff": 20, "lights[0].exponent": 8}).status_code == 200
    assert_one_line_error(c.post("/api/edit", json={"lights[0].cutoff": 5}), 400, "penumbra")


@pytest.mark.slow
def test_the_benchmark_runs_in_its_quick_mode(tmp_path):
    """benchmarks/viewer.py --quick runs to the end and prints finite numbers (no time is asserted)."""
    root = Path(__file__).resolve().parent.parent
    done = subprocess.run(
        [sys.executable, str(root / "benchmarks" / "viewer.py"), "--quick"],
        capture_output=True, text=True, timeout=600, cwd=tmp_path,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    rows = [
        [c.strip() for c in line.strip("|").split("|")]
        for line in done.stdout.splitlines()
        if line.startswith("| lecture") or line.startswith("| bunny")
    ]
    assert [r[1] for r in rows[:2]] == ["shininess (shiny_50)", "light position (a drag)"]
    for row in rows:
        for cell in row[2:7]:
            median, p95 = (float(x) for x in cell.split(" / "))
            assert math.isfinite(median) and math.isfinite(p95) and 0 <= median <= p95, cell
    assert "nan" not in done.stdout.lower() and " inf" not in done.stdout.lower()


def test_view_stops_on_sigterm_with_143():
    proc, url = _start_view(str(LECTURE))
    try:
        import httpx

        assert httpx.get(url + "api/scene", timeout=60).status_code == 200
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            status = proc.wait(30)
        finally:
            proc.kill()
    err = proc.stderr.read()
    assert status == 143, err
    assert "Traceback" not in err and err.strip().splitlines()[-1] == "terminated: the viewer has stopped"


def test_a_fault_of_the_server_is_500_one_line_and_it_keeps_serving(monkeypatch, caplog):
    state = ViewerState.from_file(LECTURE)
    c = TestClient(create_app(state), raise_server_exceptions=False)

    def broken(*args, **kwargs):
        raise RuntimeError("a bug, with\na second line")

    monkeypatch.setattr(state, "versioned_probe", broken)
    response = c.get("/api/probe?x=5&y=5")
    assert_one_line_error(response, 500, "internal error (RuntimeError)")
    assert "a bug" not in response.text  # the details stay in the server's log
    assert any("a bug" in str(r.exc_info[1]) for r in caplog.records if r.exc_info)
    assert c.get("/api/render?width=32&height=24").status_code == 200


def test_a_textured_scene_offers_the_uv_pass():
    state = ViewerState.from_file("scenes/textured.toml")
    try:
        assert state.passes == list(PASSES) and "uv" in state.passes
        uv = png_pixels(state.encode(state.frame(64, 48).frame, "png", "uv"))
        assert uv.any()  # the globe's UVs, not a black picture
    finally:
        state.close()
        state.cleanup()


def test_the_viewers_png_has_write_images_pixels_for_every_pass(tmp_path):
    """The viewer's PNG (written at zlib level 1) has the pixels of write_image's (level 6), pass by pass."""
    from raycaster.film import write_image

    state = ViewerState.from_file(SPOT)
    frame = state.frame(97, 61).frame
    for pass_name in UNTEXTURED:
        out = tmp_path / f"{pass_name}.png"
        write_image(frame, out, pass_name=pass_name)
        expected = png_pixels(out)
        assert expected.any() and expected.shape == (61, 97, 3)
        np.testing.assert_array_equal(png_pixels(state.encode(frame, "png", pass_name)), expected, err_msg=pass_name)


def test_the_command_prints_the_exposure_warning_as_one_line(monkeypatch, capsys):
    from raycaster.viewer import server

    # Bound to loopback all the same, and not served: only the command's printing is under test.
    monkeypatch.setattr(server, "is_loopback", lambda host: False)
    monkeypatch.setattr(server.ViewerServer, "run", lambda self, open_browser=False: self.socket.close())
    status, out, err = run_cli(capsys, "view", str(LECTURE), "--port", "0", "--no-browser")
    assert status == 0
    assert out.startswith("raycaster view: http://127.0.0.1:")
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("warning: serving on 127.0.0.1, not 127.0.0.1: anyone"), err


def test_ctrl_c_during_a_render_stops_it_and_exits_130_at_once():
    import httpx

    proc, url = _start_view(str(LECTURE))
    answers: list = []

    def big_render() -> None:
        try:  # about 12 Mpix: seconds of rendering, far longer than the stop may take
            answers.append(httpx.get(url + "api/render?width=4000&height=3000", timeout=120).status_code)
        except httpx.HTTPError as exc:
            answers.append(type(exc).__name__)

    try:
        assert httpx.get(url + "api/render?width=32&height=24", timeout=60).status_code == 200  # warm
        worker = threading.Thread(target=big_render)
        worker.start()
        time.sleep(0.5)
        start = time.monotonic()
        proc.send_signal(signal.SIGINT)
        status = proc.wait(30)
        stopped_in = time.monotonic() - start
    finally:
        proc.kill()
    worker.join(60)
    err = proc.stderr.read()
    assert status == 130, err
    assert "Traceback" not in err and err.strip().splitlines()[-1] == "interrupted: the viewer has stopped", err
    assert stopped_in < 5, stopped_in  # the render was cancelled, not waited for
    assert answers and answers[0] in (503, "RemoteProtocolError", "ReadError"), answers


def test_view_frames_a_mesh_file_as_render_does(capsys, tmp_path):
    """``raycaster view torus.obj``: the scene the CLI frames for a mesh file, editable at its key paths."""
    import httpx

    mesh = SCENES / "meshes" / "torus.obj"
    proc, url = _start_view(str(mesh), "--width", "96", "--height", "72", "--view", "front")
    try:
        with httpx.Client(base_url=url, timeout=60) as http:
            data = http.get("/api/scene").json()
            assert data["image"]["width"] == 96 and data["image"]["height"] == 72
            assert data["objects"][0]["shape"] == "mesh"
            got = http.get("/api/render")
            assert got.status_code == 200
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(30)
    out = tmp_path / "cli.png"
    args = ["render", str(mesh), "-o", str(out), "--width", "96", "--height", "72", "--view", "front", "-q"]
    status, _, err = run_cli(capsys, *args)
    assert status == 0, err
    theirs = png_pixels(out)
    assert theirs.any()
    np.testing.assert_array_equal(png_pixels(got.content), theirs)
