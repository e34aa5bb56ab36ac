"""The viewer's HTTP layer: a Starlette app over a :class:`~raycaster.viewer.state.ViewerState`.

The JSON API, spelt as the issue spells it so that scripts can use it too:

==========================  ===================================================
``GET /``                   the page
``GET /api/scene``          the current scene as JSON, with the scene file's key
                            paths (``?format=toml``: the edited scene file)
``POST /api/edit``          ``{"KEY": VALUE, ...}`` with ``--sweep``'s key paths;
                            200 and the new scene, or 400 and one line, the
                            scene unchanged
``GET /api/render``         ``?width=W&height=H&pass=NAME&format=png|exr``: the
                            current frame
``GET /api/probe``          ``?x=COL&y=ROW[&width=W&height=H]``: what
                            ``raycaster probe --json`` prints for that pixel
==========================  ===================================================

An error is one line of text, ``error: <what is wrong>``, with status 400 for
a bad request (413 for a body over :data:`MAX_BODY_BYTES`, 404 for a path that
is not one of the above, 503 while shutting down); the server keeps running,
and a fault of its own (500) is logged on the server's side, never sent as a
traceback. Only the package's own page and assets are served, from a table
read at start-up: no path of a request is ever opened as a file.
"""

from __future__ import annotations

import contextlib
import json
import logging
import time
from collections.abc import Callable, Iterable
from importlib import resources
from pathlib import Path

from starlette.applications import Starlette
from starlette.concurrency import run_in_threadpool
from starlette.requests import Request
from starlette.responses import JSONResponse, PlainTextResponse, Response
from starlette.routing import Route

from ..errors import SceneError
from ..film import PASSES
from .state import ViewerClosed, ViewerState

__all__ = ["MAX_BODY_BYTES", "MAX_DIGITS", "create_app"]

log = logging.getLogger("raycaster.viewer")

#: The largest request body taken (an edit is a few hundred bytes; a whole
#: scene's worth of edits at once is still far below this).
MAX_BODY_BYTES = 64 * 2**10
#: Digits a whole number in a query may have: enough for any image size, and
#: an absurd one is refused before Python's int() spends time on it.
MAX_DIGITS = 9
#: The page's assets: name -> content type. Only these are ever served.
ASSETS = {"index.html": "text/html; charset=utf-8", "viewer.js": "text/javascript", "viewer.css": "text/css"}

_MEDIA = {"png": "image/png", "exr": "image/x-exr"}


class BadRequest(Exception):
    """A request the API cannot take: 400 (or ``status``) with one line."""

    def __init__(self, message: str, status: int = 400) -> None:
        super().__init__(message)
        self.status = status


def _error(message: str, status: int = 400) -> PlainTextResponse:
    # One line, whatever the message held.
    line = " ".join(str(message).split())
    return PlainTextResponse(f"error: {line}\n", status_code=status, headers={"Cache-Control": "no-store"})


def _load_assets() -> dict[str, bytes]:
    static = resources.files("raycaster.viewer") / "static"
    return {name: (static / name).read_bytes() for name in ASSETS}


def _params(request: Request, allowed: Iterable[str]) -> dict[str, str]:
    """The query's parameters, each once, each one this endpoint takes."""
    allowed = tuple(allowed)
    out: dict[str, str] = {}
    for key, value in request.query_params.multi_items():
        if key not in allowed:
            raise BadRequest(
                f"{request.url.path}: unknown parameter {key[:40]!r} (expected one of: {', '.join(allowed)})"
            )
        if key in out:
            raise BadRequest(f"{request.url.path}: parameter {key!r} given twice")
        out[key] = value
    return out


def _whole(params: dict[str, str], key: str, *, lo: int) -> int | None:
    """``params[key]`` as a whole number >= ``lo``, or None if absent."""
    text = params.get(key)
    if text is None:
        return None
    s = text.strip()
    if not (s.isdigit() and s.isascii()) or len(s) > MAX_DIGITS:
        raise BadRequest(f"{key}: expected a whole number >= {lo}, got {text[:40]!r}")
    value = int(s)
    if value < lo:
        raise BadRequest(f"{key}: expected a whole number >= {lo}, got {value}")
    return value


async def _body(request: Request) -> bytes:
    """The request body, refused with 413 past :data:`MAX_BODY_BYTES` (read no further than that)."""
    declared = request.headers.get("content-length")
    if declared is not None and declared.strip().isdigit() and int(declared) > MAX_BODY_BYTES:
        raise BadRequest(f"request body: {declared} bytes, more than the {MAX_BODY_BYTES} allowed", 413)
    chunks, size = [], 0
    async for chunk in request.stream():
        size += len(chunk)
        if size > MAX_BODY_BYTES:
            raise BadRequest(f"request body: more than the {MAX_BODY_BYTES} bytes allowed", 413)
        chunks.append(chunk)
    return b"".join(chunks)


def _server_timing(**seconds: float) -> str:
    """A ``Server-Timing`` header (W3C): each step's milliseconds, for the page's status line and the benchmark."""
    return ", ".join(f"{name};dur={1000 * s:.3f}" for name, s in seconds.items())


def create_app(
    state: ViewerState,
    *,
    allowed_hosts: Iterable[str] | None = None,
    on_shutdown: Callable[[], None] | None = None,
) -> Starlette:
    """The viewer's ASGI app.

    Parameters
    ----------
    state : ViewerState
        The scene under edit.
    allowed_hosts : iterable of str, optional
        Host names (no port) a request's ``Host`` header may give; None takes
        any. A server bound to loopback gives its loopback names, so that a web
        page elsewhere cannot reach it by rebinding a DNS name to 127.0.0.1.
    on_shutdown : callable, optional
        Called when the app shuts down (after the state is closed).
    """
    assets = _load_assets()
    stem = Path(state.doc.path).stem if state.doc.path is not None else "scene"
    config = {"passes": state.passes, "scene": state.label.rstrip(": ") or "scene", "stem": stem}
    # </ cannot close the script element that holds it.
    page = assets["index.html"].replace(b"{{CONFIG}}", json.dumps(config).replace("</", "<\\/").encode("utf-8"))
    hosts = None if allowed_hosts is None else {h.lower() for h in allowed_hosts}

    async def index(request: Request) -> Response:
        _params(request, ())
        return Response(page, media_type=ASSETS["index.html"], headers={"Cache-Control": "no-store"})

    async def asset(request: Request) -> Response:
        name = request.path_params["name"]
        if name not in ASSETS or name == "index.html":  # a table look-up: no path is opened
            return _error(f"{request.url.path}: not found", 404)
        return Response(assets[name], media_type=ASSETS[name], headers={"Cache-Control": "no-store"})

    async def scene(request: Request) -> Response:
        params = _params(request, ("format",))
        fmt = params.get("format", "json")
        if fmt == "toml":
            text, version = await run_in_threadpool(state.versioned_toml)
            return PlainTextResponse(text, media_type="application/toml", headers=_version_header(version))
        if fmt != "json":
            raise BadRequest(f"format: expected json or toml, got {fmt[:40]!r}")
        data, version = await run_in_threadpool(state.versioned_scene_json)
        return JSONResponse(data, headers=_version_header(version))

    async def edit(request: Request) -> Response:
        kind = request.headers.get("content-type", "").split(";")[0].strip().lower()
        if kind != "application/json":
            # Also what keeps another site's form from posting here: a form
            # cannot send this type without the browser asking first (CORS).
            raise BadRequest(
                f"/api/edit: expected a JSON body (Content-Type: application/json), got {kind or 'none'}", 415
            )
        raw = await _body(request)
        try:
            changes = json.loads(raw)
        except (ValueError, RecursionError) as exc:
            raise BadRequest(f"/api/edit: the body is not JSON ({exc})") from None
        if not isinstance(changes, dict):
            raise BadRequest('/api/edit: expected a JSON object of key paths and values, as {"camera.eye": [0, 0, 9]}')
        data, version = await run_in_threadpool(state.versioned_edit, changes)
        return JSONResponse(data, headers=_version_header(version))

    async def render_(request: Request) -> Response:
        params = _params(request, ("width", "height", "pass", "format"))
        width, height = _whole(params, "width", lo=1), _whole(params, "height", lo=1)
        pass_name = params.get("pass", "beauty")
        fmt = params.get("format", "png")
        if fmt not in _MEDIA:
            raise BadRequest(f"format: expected png or exr, got {fmt[:40]!r}")
        if pass_name not in PASSES:
            raise BadRequest(f"pass: unknown pass {pass_name[:40]!r}; use one of {', '.join(PASSES)}")
        if fmt == "exr" and pass_name != "beauty":
            raise BadRequest(f"pass: {pass_name}: only for PNG; an EXR holds every pass as a layer")

        def frame_and_encode():
            # One trip to the thread pool, not two: each costs a hand-over of the request.
            result = state.frame(width, height)
            start = time.perf_counter()
            data = state.encode(result.frame, fmt, pass_name)
            return result, data, time.perf_counter() - start

        result, data, encode = await run_in_threadpool(frame_and_encode)
        headers = {
            **_version_header(result.version),
            "Server-Timing": _server_timing(render=result.seconds, encode=encode),
            "X-Raycaster-Restarts": str(result.restarts),
            "Content-Disposition": f'inline; filename="{stem}.{fmt}"',
        }
        return Response(data, media_type=_MEDIA[fmt], headers=headers)

    async def probe(request: Request) -> Response:
        params = _params(request, ("x", "y", "width", "height"))
        col, row = _whole(params, "x", lo=0), _whole(params, "y", lo=0)
        if col is None or row is None:
            raise BadRequest("/api/probe: give the pixel as x=COL&y=ROW")
        width, height = _whole(params, "width", lo=1), _whole(params, "height", lo=1)
        data, version = await run_in_threadpool(state.versioned_probe, row, col, width, height)
        return JSONResponse(data, headers=_version_header(version))

    @contextlib.asynccontextmanager
    async def lifespan(app):
        yield
        state.close()
        if on_shutdown is not None:
            on_shutdown()

    routes = [
        Route("/", index, methods=["GET"]),
        Route("/static/{name}", asset, methods=["GET"]),
        Route("/api/scene", scene, methods=["GET"]),
        Route("/api/edit", edit, methods=["POST"]),
        Route("/api/render", render_, methods=["GET"]),
        Route("/api/probe", probe, methods=["GET"]),
    ]
    app = Starlette(
        routes=routes,
        exception_handlers={
            BadRequest: lambda request, exc: _error(str(exc), exc.status),
            SceneError: lambda request, exc: _error(str(exc), 400),
            ViewerClosed: lambda request, exc: _error(str(exc), 503),
            404: lambda request, exc: _error(f"{request.url.path[:80]}: not found", 404),
            405: lambda request, exc: _error(f"{request.method} {request.url.path[:80]}: method not allowed", 405),
            500: _internal_error,
        },
        lifespan=lifespan,
    )
    if hosts is not None:
        return _HostCheck(app, hosts)
    return app


def _internal_error(request: Request, exc: Exception) -> Response:
    # Logged with its traceback on the server's side (uvicorn's log); the client gets one line.
    log.error("%s %s failed", request.method, request.url.path, exc_info=exc)
    return _error(f"internal error ({type(exc).__name__}); the server's log has the details", 500)


def _version_header(version: int) -> dict[str, str]:
    return {"X-Raycaster-Version": str(version), "Cache-Control": "no-store"}


class _HostCheck:
    """ASGI middleware: 400 for a request whose ``Host`` header names another host (DNS rebinding)."""

    def __init__(self, app, hosts: set[str]) -> None:
        self.app = app
        self.hosts = hosts

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] == "http":
            host = ""
            for name, value in scope.get("headers", ()):
                if name == b"host":
                    host = value.decode("latin-1").strip().lower()
                    break
            name = _host_name(host)
            if name not in self.hosts:
                response = _error(f"Host {host[:80]!r}: not a name of this server", 400)
                await response(scope, receive, send)
                return
        await self.app(scope, receive, send)


def _host_name(host: str) -> str:
    """A ``Host`` header without its port: ``[::1]:8765`` -> ``[::1]``, ``127.0.0.1:8765`` -> ``127.0.0.1``."""
    if host.startswith("["):
        end = host.find("]")
        return host[: end + 1] if end >= 0 else host
    return host.split(":", 1)[0]
