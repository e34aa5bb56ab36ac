"""The live viewer: ``raycaster view SCENE`` serves a page that re-renders the scene as its values change.

:mod:`raycaster.viewer.state` holds the scene under edit and its frames (no
web library needed); :mod:`raycaster.viewer.app` is the HTTP API over it
(Starlette), and :mod:`raycaster.viewer.server` serves it (uvicorn). The web
parts are the optional ``viewer`` extra: ``pip install 'raycaster[viewer]'``.
``docs/viewer.md`` describes the page, the API and their guarantees.
"""

from __future__ import annotations

from .state import FrameResult, ViewerClosed, ViewerState

__all__ = ["FrameResult", "ViewerClosed", "ViewerState"]
