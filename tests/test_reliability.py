"""Hygiene: a scene file is data, the library neither prints nor exits, nothing is fetched.

And ``docs/reliability.md`` stays true: every test it names exists, and the
example counts it gives are the ones the tests run.
"""

from __future__ import annotations

import ast
import re
import socket
from pathlib import Path

import pytest
import test_bad_meshes
import test_fuzz
from conftest import ROOT, SCENES

from raycaster.errors import SceneError
from raycaster.meshes import load_mesh
from raycaster.parser import load_scene
from raycaster.schedule import render

PACKAGE = ROOT / "raycaster"
DOC = ROOT / "docs" / "reliability.md"

#: Calls the library may not make: output and exit belong to the CLI, and
#: nothing read from a file may be run as code or unpickled.
FORBIDDEN_CALLS = {"print", "exit", "quit", "eval", "exec", "compile", "breakpoint", "input", "__import__"}
FORBIDDEN_ATTRIBUTES = {
    ("sys", "exit"), ("os", "_exit"), ("os", "system"), ("os", "popen"), ("os", "execv"), ("os", "execvp"),
    ("pickle", "load"), ("pickle", "loads"), ("marshal", "loads"), ("yaml", "load"), ("shelve", "open"),
}  # fmt: skip
#: Modules that run code from data or reach the network.
FORBIDDEN_MODULES = {"pickle", "marshal", "shelve", "yaml", "subprocess", "socket", "http", "ftplib", "requests"}
FORBIDDEN_MODULES |= {"urllib.request", "dill", "cloudpickle", "joblib"}


def _library_files() -> list[Path]:
    # cli_startup.py is the command's own first step (its stop-signal handler
    # ends the process), a module apart only so that it can run before the
    # library's imports: it is part of the command, as cli.py is; so is
    # cli_sequence.py, the render command's sequence options (its progress bar and summary line).
    # Subpackages too (raycaster/accel/). raycaster/viewer/server.py is the
    # command's too: `raycaster view` binds its socket there and hands it to
    # uvicorn (the viewer's state and HTTP app, beside it, are scanned).
    command = {PACKAGE / name for name in ("cli.py", "cli_startup.py", "cli_sequence.py", "viewer/server.py")}
    return sorted(p for p in PACKAGE.rglob("*.py") if p not in command)


def _problems(tree: ast.AST) -> list[str]:
    """Forbidden calls and imports in ``tree``, one line each."""
    problems = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            f = node.func
            if isinstance(f, ast.Name) and f.id in FORBIDDEN_CALLS:
                problems.append(f"line {node.lineno}: {f.id}()")
            if isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name):
                if (f.value.id, f.attr) in FORBIDDEN_ATTRIBUTES:
                    problems.append(f"line {node.lineno}: {f.value.id}.{f.attr}()")
        if isinstance(node, ast.Import):
            problems += [f"line {node.lineno}: import {a.name}" for a in node.names if _forbidden(a.name)]
        if isinstance(node, ast.ImportFrom) and node.module and _forbidden(node.module):
            problems.append(f"line {node.lineno}: from {node.module} import ...")
    return problems


@pytest.mark.parametrize("path", _library_files(), ids=lambda p: str(p.relative_to(PACKAGE)))
def test_the_library_never_prints_exits_or_runs_data(path):
    problems = _problems(ast.parse(path.read_text(encoding="utf-8"), str(path)))
    assert not problems, f"{path.name}: " + "; ".join(problems)


def _forbidden(module: str) -> bool:
    return any(module == m or module.startswith(m + ".") for m in FORBIDDEN_MODULES)


def test_the_check_finds_what_it_looks_for():
    # The scan above would pass on an empty list of findings for the wrong reason.
    source = "import sys, pickle\nfrom pickle import loads\nprint(1)\nsys.exit(2)\neval('1')\nlen('ok')\n"
    assert _problems(ast.parse(source)) == [
        "line 1: import pickle",
        "line 2: from pickle import ...",
        "line 3: print()",
        "line 4: sys.exit()",
        "line 5: eval()",
    ]
    assert not _forbidden("urllib.parse")


@pytest.fixture
def no_network(monkeypatch):
    """Any attempt to open a connection or resolve a name fails the test."""

    def refuse(*args, **kwargs):
        pytest.fail(f"network access attempted: {args!r}")

    monkeypatch.setattr(socket.socket, "connect", refuse)
    monkeypatch.setattr(socket, "create_connection", refuse)
    monkeypatch.setattr(socket, "getaddrinfo", refuse)


def test_a_scene_file_is_data(tmp_path, no_network):
    """Strings that would be code, shell or paths elsewhere are only names here."""
    marker = tmp_path / "pwned"
    scene = tmp_path / "scene.toml"
    scene.write_text(
        f"""
[materials."__import__('os').system('touch {marker}')"]
diffuse = [0.5, 0.5, 0.5]

[[lights]]
type = "point"
name = "$(touch {marker}); `touch {marker}`"
position = [0, 5, 5]
diffuse = [1, 1, 1]

[[objects]]
shape = "sphere"
radius = 1
name = "{{{{ 7 * 7 }}}} %(x)s {{0.__class__}}"
material = "__import__('os').system('touch {marker}')"
""",
        encoding="utf-8",
    )
    frame = render(load_scene(scene), 8, 6, 1, 1)
    assert frame.color.max() > 0
    assert not marker.exists()


@pytest.mark.parametrize(
    "file", ["http://example.com/bunny.obj", "https://example.com/a.ply", "ftp://host/x.stl", "file:///etc/x.obj"]
)
def test_urls_are_not_followed(tmp_path, file, no_network):
    scene = tmp_path / "scene.toml"
    scene.write_text(f'[[objects]]\nshape = "mesh"\nfile = "{file}"\n')
    with pytest.raises(
        SceneError, match=r"objects\[0\]\.file: expected a local file, got the URL .* \(URLs are not followed\)"
    ):
        load_scene(scene)


def test_files_a_mesh_names_are_not_fetched(tmp_path, no_network):
    # An OBJ's material library and a glTF buffer given as URLs.
    (tmp_path / "tri.obj").write_text("mtllib http://example.com/x.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    try:
        load_mesh(tmp_path / "tri.obj", where="objects[0].file")
    except SceneError as exc:
        assert "tri.obj" in str(exc)
    (tmp_path / "remote.gltf").write_text(
        '{"asset": {"version": "2.0"}, "buffers": [{"uri": "https://example.com/b.bin", "byteLength": 36}],'
        '"bufferViews": [{"buffer": 0, "byteLength": 36}],'
        '"accessors": [{"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3",'
        '"min": [0, 0, 0], "max": [1, 1, 0]}],'
        '"meshes": [{"primitives": [{"attributes": {"POSITION": 0}}]}], "nodes": [{"mesh": 0}],'
        '"scenes": [{"nodes": [0]}]}'
    )
    with pytest.raises(SceneError, match="URLs are not followed"):
        load_mesh(tmp_path / "remote.gltf", where="objects[0].file")


def test_every_project_scene_loads_without_the_network(no_network):
    for path in sorted(SCENES.glob("*.toml")):
        load_scene(path)


def test_mesh_paths_are_relative_to_the_scene_file_and_may_climb(tmp_path, monkeypatch):
    """``..`` is allowed: a local renderer reads what its user could open anyway."""
    (tmp_path / "models").mkdir()
    (tmp_path / "scenes").mkdir()
    (tmp_path / "models" / "tri.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    scene = tmp_path / "scenes" / "s.toml"
    scene.write_text('[[objects]]\nshape = "mesh"\nfile = "../models/tri.obj"\n')
    monkeypatch.chdir(SCENES)  # the working directory plays no part
    assert load_scene(scene).objects[0].shape.path == tmp_path / "scenes" / "../models/tri.obj"


# -- docs/reliability.md stays true -------------------------------------------------


def _test_names() -> set[str]:
    names = set()
    for path in (ROOT / "tests").glob("test_*.py"):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        names |= {f"{path.name}::{n.name}" for n in tree.body if isinstance(n, ast.FunctionDef)}
    return names


def test_the_reliability_report_names_only_real_tests():
    text = DOC.read_text(encoding="utf-8")
    named = set(re.findall(r"`(test_\w+\.py::test_\w+)`", text))
    assert len(named) > 20
    missing = sorted(named - _test_names())
    assert not missing, f"docs/reliability.md names tests that do not exist: {missing}"


def test_the_reliability_report_gives_the_example_counts_run():
    text = DOC.read_text(encoding="utf-8")
    counts = {
        "scene data mutants": f"{test_fuzz.DATA_EXAMPLES} per scene file",
        "scene text mutants": f"{test_fuzz.TEXT_EXAMPLES} per scene file",
        "CLI mutants (in process)": test_fuzz.CLI_EXAMPLES,
        "CLI mutants (subprocess)": test_fuzz.SUBPROCESS_EXAMPLES,
        "damaged mesh files": f"{test_bad_meshes.MESH_FUZZ_EXAMPLES} per file, {len(test_bad_meshes.SOURCES)} files",
        "hostile mesh files": len(test_bad_meshes.CASES),
    }
    for label, n in counts.items():
        row = f"| {label} | {n} |"
        assert row in text, f"docs/reliability.md: expected a row starting {row!r}"
