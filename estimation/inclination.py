"""Eq (5): absolute link inclination from the in-plane specific force."""

from __future__ import annotations

import math

import numpy as np


def inclination(a_y: np.ndarray | float, a_z: np.ndarray | float) -> np.ndarray:
    """Eq (5): theta = atan2(a_y, a_z) in the paper's half-angle form [rad], in (-pi, pi].

    ``a_y`` is the specific-force component along the link and ``a_z`` the one perpendicular to
    it in the plane of motion (the IMU's y and z axes on the paper's mount) [m/s^2]:

        theta = 2 atan(a_y / (sqrt(a_z^2 + a_y^2) + a_z))   if a_z > 0 or a_y != 0
        theta = pi                                           if a_z < 0 and a_y == 0
        invalid                                              if a_z = a_y = 0

    (The source's eq 5 misprints the first denominator as sqrt(a_z^2 + a_y^2 + a_z).) For
    a_z < 0 the identity 2 atan(a_y / (r + a_z)) = sign(a_y) pi - 2 atan(a_y / (r - a_z)) is used,
    which avoids the cancellation in r + a_z, so the denominator is r + |a_z| in both branches and
    the second case is the limit a_y -> +0. The undefined zero vector, and non-finite input,
    give NaN: callers treat NaN as an invalid sample, never as an angle.
    """
    a_y = np.asarray(a_y, dtype=float)
    a_z = np.asarray(a_z, dtype=float)
    denominator = np.hypot(a_y, a_z) + np.abs(a_z)
    ratio = np.divide(a_y, denominator, out=np.full(np.shape(denominator), np.nan),
                      where=denominator > 0.0)
    half_angle = 2.0 * np.arctan(ratio)
    return np.where(a_z >= 0.0, half_angle, np.copysign(np.pi, a_y) - half_angle)


def inclination_scalar(a_y: float, a_z: float) -> float:
    """Eq (5) for one sample in plain floats (the streaming path); equals ``inclination``."""
    denominator = math.hypot(a_y, a_z) + abs(a_z)
    if not denominator > 0.0:
        return math.nan
    half_angle = 2.0 * math.atan(a_y / denominator)
    return half_angle if a_z >= 0.0 else math.copysign(math.pi, a_y) - half_angle
