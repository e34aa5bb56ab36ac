"""The spot falloff at the axis, inside the penumbra, at the cutoff and beyond."""

from __future__ import annotations

import numpy as np
import pytest

from raycaster import Light
from raycaster.lights import attenuation, spot_factor


def s_at_angle(deg: float) -> np.ndarray:
    """s for a point seen at ``deg`` off a spot axis pointing down -z (s points back up)."""
    th = np.radians(deg)
    return -np.array([[np.sin(th), 0.0, -np.cos(th)]])


def smoothstep_falloff(angle, cutoff, penumbra):
    t = (angle - (cutoff - penumbra)) / penumbra
    t = min(max(t, 0.0), 1.0)
    return 1.0 - (3 * t**2 - 2 * t**3)


SPOT = Light("spot", position=(0, 0, 0), direction=(0, 0, -1), cutoff_deg=30, penumbra_deg=10)


@pytest.mark.parametrize(
    ("angle", "expected"),
    [
        (0.0, 1.0),  # on the axis
        (19.0, 1.0),  # inside, before the penumbra starts at 20
        (25.0, 0.5),  # half way through the penumbra: t = 0.5, 1 - (0.75 - 0.25)
        (27.5, 1.0 - (3 * 0.75**2 - 2 * 0.75**3)),
        (30.0, 0.0),  # at the cutoff the smoothstep reaches 0
        (31.0, 0.0),  # beyond
        (120.0, 0.0),  # behind the light
    ],
)
def test_spot_penumbra(angle, expected):
    assert spot_factor(SPOT, s_at_angle(angle))[0] == pytest.approx(expected, abs=1e-9)
    assert expected == pytest.approx(smoothstep_falloff(angle, 30, 10) if angle <= 30 else 0.0, abs=1e-12)


def test_spot_exponent_is_cos_power():
    spot = Light("spot", direction=(0, 0, -1), cutoff_deg=60, exponent=3)
    for angle in (0.0, 20.0, 45.0, 59.0):
        assert spot_factor(spot, s_at_angle(angle))[0] == pytest.approx(np.cos(np.radians(angle)) ** 3, rel=1e-9)
    assert spot_factor(spot, s_at_angle(61.0))[0] == 0.0


def test_hard_spot_edge_without_penumbra():
    spot = Light("spot", direction=(0, 0, -1), cutoff_deg=30)
    assert spot_factor(spot, s_at_angle(29.9))[0] == 1.0
    assert spot_factor(spot, s_at_angle(30.1))[0] == 0.0


def test_attenuation_formula_and_clamp():
    light = Light("point", attenuation=(0.5, 0.25, 0.125))
    d = np.array([0.0, 1.0, 2.0, 4.0])
    expected = np.minimum(1.0, 1.0 / (0.5 + 0.25 * d + 0.125 * d**2))
    np.testing.assert_allclose(attenuation(light, d), expected)
    zero = Light("point", attenuation=(0, 0, 0))
    np.testing.assert_allclose(attenuation(zero, d), 1.0)  # 1/0 clamped, not inf
