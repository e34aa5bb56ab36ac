"""Materials: the lecture's three reflection coefficients and the shininess."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


def _rgb(value=(0.0, 0.0, 0.0)) -> np.ndarray:
    return np.asarray(value, dtype=np.float64).reshape(3)


@dataclass
class Material:
    """Reflection coefficients of the local illumination model.

    Parameters
    ----------
    ambient : (3,) float
        ``rho_a``, each channel in [0, 1].
    diffuse : (3,) float
        ``rho_d``, each channel in [0, 1].
    specular : (3,) float
        ``rho_s``, each channel in [0, 1].
    shininess : float
        The Phong exponent ``alpha`` > 0.
    name : str
        The key under ``[materials]``, used in messages and the probe.
    ambient_map, diffuse_map, specular_map : raycaster.textures.TextureMap or None
        Textures that scale ``rho_a``, ``rho_d``, ``rho_s`` per hit (``rho_d = Kd x
        texel``); a mesh file's materials have them (OBJ ``map_Kd``, glTF
        ``baseColorTexture``).
    """

    ambient: np.ndarray = field(default_factory=_rgb)
    diffuse: np.ndarray = field(default_factory=_rgb)
    specular: np.ndarray = field(default_factory=_rgb)
    shininess: float = 1.0
    name: str = "default"
    ambient_map: object = None
    diffuse_map: object = None
    specular_map: object = None

    def __setattr__(self, name: str, value) -> None:
        # Coerced and checked on every assignment, not only at construction, so
        # that an edit between renders (``m.shininess = 60``) is held to the same rules.
        if name in ("ambient", "diffuse", "specular"):
            value = _rgb(value)
        elif name == "shininess":
            value = float(value)
            if "name" in self.__dict__:  # after construction; __post_init__ checks the first value
                self._check_shininess(value)
        object.__setattr__(self, name, value)

    def __post_init__(self) -> None:
        self._check_shininess(self.shininess)

    def _check_shininess(self, value: float) -> None:
        # max(0, r.v) ** 0 would be 0 ** 0 wherever there is no highlight: the
        # lecture's exponent is positive, and the scene formats all ask for that.
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f"material {self.name!r}: shininess must be a finite number > 0, got {value}")
