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
    """

    ambient: np.ndarray = field(default_factory=_rgb)
    diffuse: np.ndarray = field(default_factory=_rgb)
    specular: np.ndarray = field(default_factory=_rgb)
    shininess: float = 1.0
    name: str = "default"

    def __post_init__(self) -> None:
        self.ambient = _rgb(self.ambient)
        self.diffuse = _rgb(self.diffuse)
        self.specular = _rgb(self.specular)
        self.shininess = float(self.shininess)
        # max(0, r.v) ** 0 would be 0 ** 0 wherever there is no highlight: the
        # lecture's exponent is positive, and the scene formats all ask for that.
        if not (np.isfinite(self.shininess) and self.shininess > 0):
            raise ValueError(f"material {self.name!r}: shininess must be a finite number > 0, got {self.shininess}")
