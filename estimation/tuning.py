"""The parameter blocks the Kalman filter and the smoother share: the IMU's noise figures, drawn
from the datasheet table (``estimation.specs``), and how either models a link between its IMU and
the encoders. ``KalmanParams`` and ``SmootherParams`` start from both, so a field means the same
in both and is checked once; each adds its own tuning.

A part other than the default 10 g STIM300: ``KalmanParams.from_spec(STIM300_BY_RANGE[30])``.
A Gauss-Markov bias of stationary sigma s and correlation time T is modelled as a random walk of
density s sqrt(2 / T) (``bias_random_walk``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from flexsag.estimation.specs import STIM300, Stim300Spec

GYRO_BIAS_TIME_S = 1000.0
"""Correlation time given to the gyro's bias instability [s]."""
GAP_S = 0.05
"""A step between frames longer than this [s] is a gap in the stream (``LinkModel.gap_s``)."""
JUMP_RAD = 0.01
"""A joint that moved by more than its rate explains, plus this [rad], jumped
(``LinkModel.jump_rad``)."""
GYRO_BIAS_INITIAL_RAD_S = 1e-4
"""Prior 1-sigma of a gyro's bias [rad/s]: about 20 deg/h, five times the STIM300's 4 deg/h
turn-on repeatability (a bias the datasheet does not bound must not be ruled out)."""


def bias_random_walk(instability: float, correlation_time_s: float) -> float:
    """The random-walk density [unit/sqrt(s)] of a Gauss-Markov bias of stationary 1-sigma
    ``instability`` [unit] and ``correlation_time_s``."""
    return instability * math.sqrt(2.0 / correlation_time_s)


def check_numbers(params: Any, positive: tuple[str, ...]) -> None:
    """Every float field of ``params`` finite and >= 0, the ``positive`` ones > 0; a
    ``ValueError`` naming the field otherwise."""
    for name, value in vars(params).items():
        if isinstance(value, float) and not (value >= 0 and math.isfinite(value)):
            raise ValueError(f"{name}: expected a finite number >= 0, got {value!r}")
    for name in positive:
        if not getattr(params, name) > 0:
            raise ValueError(f"{name}: expected a positive number, got {getattr(params, name)!r}")


@dataclass(frozen=True)
class ImuNoise:
    """The IMU's noise as an estimator models it; defaults from the STIM300 (10 g) datasheet."""

    gyro_arw_rad_sqrt_s: float = STIM300.gyro_arw_rad_sqrt_s
    """Gyro angle random walk [rad/sqrt(s)]: the inclination's process noise density."""
    gyro_bias_rw_rad_s_sqrt_s: float = bias_random_walk(STIM300.gyro_bias_instability_rad_s,
                                                        GYRO_BIAS_TIME_S)
    """Gyro bias random walk [rad/s/sqrt(s)] (the bias instability, ``GYRO_BIAS_TIME_S``)."""
    gyro_bias_initial_rad_s: float = GYRO_BIAS_INITIAL_RAD_S
    """Prior 1-sigma of the gyro bias [rad/s]."""
    acc_vrw_m_s_sqrt_s: float = STIM300.acc_vrw_m_s_sqrt_s
    """Accelerometer velocity random walk [m/s/sqrt(s)]; per sample VRW / sqrt(T_s)."""
    acc_bias_m_s2: float = STIM300.acc_bias_run_to_run_m_s2
    """Accelerometer turn-on bias 1-sigma per in-plane axis [m/s^2]: at one pose it cannot be told
    from deflection, so it is the floor of ``deflection_std`` at rest."""
    sample_period_s: float | None = None
    """Nominal IMU period for the per-sample accelerometer noise [s]; None: 1 / rate of IMU 1."""

    POSITIVE: ClassVar[tuple[str, ...]] = ("gyro_arw_rad_sqrt_s", "gyro_bias_initial_rad_s",
                                           "acc_vrw_m_s_sqrt_s", "acc_bias_m_s2")
    """The fields that must be > 0 (a subclass adds its own)."""

    @classmethod
    def from_spec(cls, spec: Stim300Spec, **changes: Any):
        """The parameters with ``spec``'s noise figures (another STIM300 part) and ``changes``."""
        noise = {"gyro_arw_rad_sqrt_s": spec.gyro_arw_rad_sqrt_s,
                 "gyro_bias_rw_rad_s_sqrt_s": bias_random_walk(spec.gyro_bias_instability_rad_s,
                                                               GYRO_BIAS_TIME_S),
                 "acc_vrw_m_s_sqrt_s": spec.acc_vrw_m_s_sqrt_s,
                 "acc_bias_m_s2": spec.acc_bias_run_to_run_m_s2}
        if "acc_bias_instability_m_s2" in cls.__dataclass_fields__:
            noise["acc_bias_instability_m_s2"] = spec.acc_bias_instability_m_s2
        return cls(**(noise | changes))

    def __post_init__(self) -> None:
        check_numbers(self, self.POSITIVE)


@dataclass(frozen=True)
class StreamBreaks:
    """What breaks a stream's chain from one frame to the next, and how an invalid sample is
    bridged (every estimator's)."""

    gap_s: float = GAP_S
    """A gap in the stream: frames further apart than this [s] (logging paused, a link lost). The
    gyro cannot carry the inclination across it, so each link restarts from its accelerometer
    and its estimates are invalid until it has settled again; what was learned of the static
    deflection (it depends on the pose, not on the time) is kept."""
    jump_rad: float = JUMP_RAD
    """A pose jump the encoders cannot explain (a joint moved between frames by more than its
    rate times the step plus this [rad]) breaks the chain as a gap does."""
    coast_hold_s: float = 0.02
    """While the gyro sample is invalid, the link's last dynamic rate (gyro minus encoders) is held,
    fading with this time constant [s]: over a few samples a ringing link keeps turning (a 2 Hz
    mode turns its rate's phase by 15 deg in 20 ms), over a long gap the encoders alone carry the
    inclination."""

    def broken(self, dt_s: float, q_rad, q_prev_rad, qd_rad_s) -> bool:
        """Whether the step of ``dt_s`` from a frame at ``q_prev_rad`` into one at ``q_rad`` with
        rates ``qd_rad_s`` breaks the chain (``breaks`` for one frame, on floats: streaming)."""
        return dt_s > self.gap_s or any(abs(q - p) > abs(qd) * dt_s + self.jump_rad
                                        for q, p, qd in zip(q_rad, q_prev_rad, qd_rad_s, strict=True))

    def breaks(self, t_s: np.ndarray, q_rad: np.ndarray, qd_rad_s: np.ndarray, t_prev_s: float,
               q_prev_rad: np.ndarray | None) -> np.ndarray:
        """(T,) bool: where the step into frame k breaks the chain (a gap, or a pose jump), the
        frame before the first being (``t_prev_s``, ``q_prev_rad``; -inf / None: none). ``broken``
        is the same rule for one frame, and the Kalman filter's compiled loop applies it too
        (``kalman_frames.broken_chain``)."""
        t = np.asarray(t_s, float)
        q = np.asarray(q_rad, float)
        prev_t = np.concatenate([[t_prev_s], t[:-1]])
        prev_q = np.concatenate([np.full((1, q.shape[1]), np.nan) if q_prev_rad is None
                                 else np.asarray(q_prev_rad, float)[None], q[:-1]])
        dt = t - prev_t
        with np.errstate(invalid="ignore"):
            jumped = np.any(np.abs(q - prev_q) > np.abs(qd_rad_s) * dt[:, None] + self.jump_rad, axis=1)
        return np.isfinite(prev_t) & ((dt > self.gap_s) | jumped)


@dataclass(frozen=True)
class LinkModel(StreamBreaks):
    """How a link is modelled between its IMU and the encoders."""

    compensate: bool = True
    """Subtract the joint-induced acceleration of eqs (7)-(11) from the accelerometer."""
    compensation_error: float = 0.1
    """Relative error of that compensation [-] (reference against actual joint rates, flexible
    links)."""
    static_model_error: float = 0.1
    """Relative 1-sigma of the mechanics' sag (``estimation.statics``) of a robot description
    that states none [-]; a calibrated robot's own 1-sigma replaces it
    (``statics.sag_relative_sigma``)."""
    static_rest_speed_rad_s: float = 1e-3
    """Joint speed (norm) below which the inclination less the joint angles measures the static
    deflection [rad/s]; in motion the dynamic deflection dominates it and the pose model alone
    carries the static deflection."""

