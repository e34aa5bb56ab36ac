"""Serving the viewer: uvicorn on a socket bound before it starts, stopped by a signal as the CLI expects.

The socket is bound here, not by uvicorn, so that a port in use is an error the
CLI can report in one line before anything starts, and so that ``--port 0``
(any free port) gives a URL to print. uvicorn's own signal handling re-raises
the signal once it has shut down; :class:`_Server` records it instead, for the
CLI to answer with 128 + its number (130 for Ctrl-C), and also stops a render
in progress at the first signal, so that the shutdown does not wait for it.
"""

from __future__ import annotations

import contextlib
import ipaddress
import signal
import socket
import threading
import warnings
import webbrowser
from collections.abc import Iterator

import uvicorn

from ..cli_startup import STOP_SIGNALS
from ..errors import RaycasterWarning, SceneError
from .app import create_app
from .state import PNG_LOOPBACK, PNG_NETWORK, ViewerState

__all__ = ["DEFAULT_PORT", "ViewerServer", "is_loopback"]

#: The port ``raycaster view`` listens on unless ``--port`` says otherwise.
DEFAULT_PORT = 8765
#: Names a browser may give in the Host header of a request to a loopback server.
LOOPBACK_NAMES = ("127.0.0.1", "localhost", "[::1]")


def is_loopback(host: str) -> bool:
    """Whether ``host`` names this machine only (127.0.0.0/8, ::1 or localhost)."""
    name = host.strip("[]")
    if name.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(name).is_loopback
    except ValueError:
        return False


class _Server(uvicorn.Server):
    """uvicorn's server, stopped by any of the CLI's stop signals, with the signal kept rather than re-raised."""

    def __init__(self, config: uvicorn.Config, state: ViewerState) -> None:
        super().__init__(config)
        self.state = state

    @contextlib.contextmanager
    def capture_signals(self) -> Iterator[None]:
        if threading.current_thread() is not threading.main_thread():
            yield
            return
        previous = {}
        try:
            for sig in STOP_SIGNALS:
                previous[sig] = signal.signal(sig, self.handle_exit)
            yield
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)

    def handle_exit(self, sig: int, frame) -> None:
        # A render in progress would hold the shutdown until it ended.
        self.state.close()
        super().handle_exit(sig, frame)

    @property
    def signals(self) -> list[int]:
        return list(self._captured_signals)


class ViewerServer:
    """The viewer of one scene, bound to ``host:port``, ready to :meth:`run`.

    Parameters
    ----------
    state : ViewerState
    host : str
        Address to bind; a non-loopback one warns (:class:`RaycasterWarning`):
        anyone who can reach it can see and edit the scene and make it render.
    port : int
        0 takes any free port (:attr:`url` says which).

    Raises
    ------
    SceneError
        If the address cannot be bound (``--host``/``--port`` named in the message).
    """

    def __init__(self, state: ViewerState, host: str = "127.0.0.1", port: int = DEFAULT_PORT) -> None:
        self.state = state
        self.host = host
        name = host.strip("[]")
        try:
            infos = socket.getaddrinfo(name, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
        except (socket.gaierror, UnicodeError) as exc:
            raise SceneError(f"--host {host}: cannot be resolved ({exc})") from None
        family, kind, proto, _, address = infos[0]
        sock = socket.socket(family, kind, proto)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.bind(address)
            sock.listen(128)
        except OSError as exc:
            sock.close()
            raise SceneError(f"--host {host} --port {port}: cannot listen there: {exc.strerror or exc}") from None
        sock.set_inheritable(True)
        self.socket = sock
        self.port = sock.getsockname()[1]
        self.loopback = is_loopback(name)
        # Stored PNGs cost loopback nothing to carry; a network, 900 KiB a frame.
        state.png_settings = PNG_LOOPBACK if self.loopback else PNG_NETWORK
        if not self.loopback:
            warnings.warn(
                f"serving on {host}, not 127.0.0.1: anyone who can reach this machine can see and edit the "
                "scene and make it render; stop it unless that is meant",
                RaycasterWarning,
                stacklevel=2,
            )
        url_host = f"[{name}]" if ":" in name else name
        if not self.loopback and name in ("0.0.0.0", "::"):
            url_host = "127.0.0.1" if name == "0.0.0.0" else "[::1]"  # a URL this machine can open
        self.url = f"http://{url_host}:{self.port}/"
        allowed = None if not self.loopback else (*LOOPBACK_NAMES, url_host.lower())
        self.app = create_app(state, allowed_hosts=allowed)
        config = uvicorn.Config(
            self.app,
            log_level="warning",
            access_log=False,
            lifespan="on",
            timeout_graceful_shutdown=2,
        )
        self.server = _Server(config, state)

    def run(self, *, open_browser: bool = False) -> int | None:
        """Serve until stopped; the stop signal's number, or None if it ended otherwise.

        With ``open_browser``, the page opens in the default browser once the
        server is accepting connections.
        """
        if open_browser:
            threading.Thread(target=self._open_when_started, name="raycaster-browser", daemon=True).start()
        try:
            self.server.run(sockets=[self.socket])
        finally:
            self.state.close()
            self.socket.close()
            self.state.cleanup()
        return self.server.signals[0] if self.server.signals else None

    def _open_when_started(self) -> None:
        while not self.server.started and not self.server.should_exit:
            threading.Event().wait(0.05)
        if self.server.started:
            with contextlib.suppress(Exception):  # no browser is not an error: the URL is printed
                webbrowser.open(self.url)

    def stop(self) -> None:
        """Ask the server to stop (from another thread)."""
        self.state.close()
        self.server.should_exit = True
