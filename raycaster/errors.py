"""The one exception type a user of the library needs to catch."""

from __future__ import annotations


class SceneError(ValueError):
    """An invalid scene, mesh file, camera or output request.

    The message names where the problem is: the file (when there is one), the key
    path inside it, and what is wrong, e.g.
    ``scenes/x.toml: lights[1].cutoff: expected a number in (0, 90], got 120``.
    The CLI prints it as one line and exits with status 2.
    """


class RaycasterWarning(UserWarning):
    """Something a user should know that does not stop the render.

    A texture that cannot be read (the material falls back to its colour), or an
    image that will come out black or blown out and why. The library raises these
    through :mod:`warnings`, so a notebook shows them, and never prints; the CLI
    prints each as one line, ``warning: <message>``, and still exits 0.
    """
