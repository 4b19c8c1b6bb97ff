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


class MoveSequence:
    """Rest-to-rest quintic moves (eq 3) through ``waypoints`` (K+1, n) [rad]: move k starts
    at ``starts_s[k]`` and lasts ``durations_s[k]``; the arm rests in between and after."""

    def __init__(self, waypoints, starts_s, durations_s) -> None:
        self.waypoints = np.atleast_2d(np.asarray(waypoints, dtype=float))
        self.starts_s = np.asarray(starts_s, dtype=float)
        self.durations_s = np.asarray(durations_s, dtype=float)
        k = self.starts_s.size
        if self.waypoints.shape[0] != k + 1 or self.durations_s.size != k:
            raise ValueError(f"MoveSequence: expected {k + 1} waypoints and {k} durations")
        ends = self.starts_s + self.durations_s
        if np.any(self.durations_s <= 0) or np.any(self.starts_s[1:] < ends[:-1]):
            raise ValueError("MoveSequence: moves must have positive durations and not overlap")

    @property
    def end_s(self) -> float:
        """When the last move ends [s]."""
        return float(self.starts_s[-1] + self.durations_s[-1]) if self.starts_s.size else 0.0

    def __call__(self, t_s):
        """(q, qd, qdd), each (T, n), at times ``t_s`` (T,)."""
        t_s = np.atleast_1d(np.asarray(t_s, dtype=float))
        n = self.waypoints.shape[1]
        q = np.tile(self.waypoints[0], (t_s.size, 1))
        qd, qdd = np.zeros((t_s.size, n)), np.zeros((t_s.size, n))
        for k, (start, tf) in enumerate(zip(self.starts_s, self.durations_s, strict=True)):
            after = t_s >= start
            if not after.any():
                continue
            seg = quintic(self.waypoints[k], self.waypoints[k + 1], tf, t_s[after], t0=start)
            q[after], qd[after], qdd[after] = seg
        return q, qd, qdd
