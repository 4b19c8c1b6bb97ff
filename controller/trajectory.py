"""Eq (3): quintic point-to-point joint trajectories."""

from __future__ import annotations

import numpy as np


def quintic_coefficients(q0, qf, tf: float, v0=0.0, vf=0.0, a0=0.0, af=0.0) -> np.ndarray:
    """Coefficients a_0..a_5 of eq (3), q(t) = sum a_k t^k, meeting position, velocity and
    acceleration at t = 0 and t = tf. Arrays broadcast; result (6, ...)."""
    if not tf > 0:
        raise ValueError(f"tf: expected a positive duration, got {tf!r}")
    q0, qf, v0, vf, a0, af = np.broadcast_arrays(*(np.asarray(x, dtype=float)
                                                   for x in (q0, qf, v0, vf, a0, af)))
    h = qf - q0
    return np.stack([
        q0,
        v0,
        a0 / 2.0,
        (20.0 * h - (8.0 * vf + 12.0 * v0) * tf - (3.0 * a0 - af) * tf**2) / (2.0 * tf**3),
        (-30.0 * h + (14.0 * vf + 16.0 * v0) * tf + (3.0 * a0 - 2.0 * af) * tf**2) / (2.0 * tf**4),
        (12.0 * h - 6.0 * (vf + v0) * tf - (a0 - af) * tf**2) / (2.0 * tf**5),
    ])


def quintic(q0, qf, tf: float, t, v0=0.0, vf=0.0, a0=0.0, af=0.0, t0: float = 0.0):
    """Eq (3): joint position, velocity and acceleration of a quintic move from ``q0`` at ``t0``
    to ``qf`` at ``t0 + tf`` [rad, rad/s, rad/s^2].

    ``q0``, ``qf`` (and the boundary rates) are (n,) or scalars, ``t`` (T,) [s]; the result is
    three (T, n) arrays (or (T,) for scalar joints). Outside [t0, t0 + tf] the boundary state is
    held (exact for rest-to-rest moves).
    """
    a = quintic_coefficients(q0, qf, tf, v0, vf, a0, af)
    s = np.clip(np.asarray(t, dtype=float) - t0, 0.0, tf)[..., None]
    powers = s ** np.arange(6)
    q = powers @ a.reshape(6, -1)
    qd = (powers[..., :5] * np.arange(1, 6)) @ a[1:].reshape(5, -1)
    qdd = (powers[..., :4] * np.array([2.0, 6.0, 12.0, 20.0])) @ a[2:].reshape(4, -1)
    shape = np.shape(t) + a.shape[1:]
    return q.reshape(shape), qd.reshape(shape), qdd.reshape(shape)
