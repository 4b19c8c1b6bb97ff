"""Tuning of the factor-graph smoother (``SmootherParams``): the IMU's noise and the link model
shared with the Kalman filter (``estimation.tuning``), and the smoother's own."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from flexsag.estimation.specs import STIM300
from flexsag.estimation.tuning import ImuNoise, LinkModel


@dataclass(frozen=True)
class SmootherParams(LinkModel, ImuNoise):
    """Tuning of the factor-graph smoother: the IMU's noise and the link model it shares with the
    Kalman filter (``estimation.tuning``), and its own."""

    keyframe_hz: float = 40.0
    """Keyframe rate [Hz]: each keyframe is one solve of the fixed-lag smoother, so the rate sets
    what ``update`` costs per frame on average (``benchmarks/scripts/speed_estimator.py``)."""
    lag_s: float = 3.0
    """Fixed-lag window of the online smoother [s]."""
    std_period_s: float = 0.1
    """Online, the marginal covariance of d (a solve of its own per link) is refreshed at this
    period and held in between [s]."""
    acc_bias_instability_m_s2: float = STIM300.acc_bias_instability_m_s2
    """Accelerometer bias instability [m/s^2] (0.04 mg): how far gamma may stray from the
    turn-on bias' projection at each keyframe."""
    vibration_acceleration_s: float = 2.0
    """Accelerometer inclination error per unit bending rate [rad per rad/s]: the vibration
    acceleration at the IMU is about omega_1 r times the bending rate (omega_1 ~ 2 pi 2 Hz,
    r ~ 1.3 m, over g)."""
    disturbance_time_s: float = 0.5
    """Averaging time of the accelerometer's measured disturbance power [s]."""
    disturbance_correlation_s: float = 0.5
    """Correlation time of that disturbance [s]: a keyframe's accelerometer factor weighs
    2 tau / dt times less than the disturbance's variance alone says."""
    ringing_power_s: float = 2.0
    """Averaging time of the bending rate's mean square, the ringing's envelope that the
    vibration terms of the accelerometer and chain factors scale [s]: longer than a period of the
    first mode, so that their weights do not follow the ringing's phase (a keyframe's own mean
    square is zero where the dynamic deflection peaks, and a chain weighted by it is fitted to
    those peaks)."""
    vibration_deflection_s: float = 0.1
    """Dynamic deflection per unit bending rate [rad per rad/s] (1 / omega_1)."""
    inertial_deflection_s2: float = 2e-3
    """Dynamic deflection per unit joint acceleration (norm over the joints) [rad per rad/s^2]."""
    dynamic_rest_rad: float = 2e-4
    """1-sigma of the chain relation at rest, per keyframe [rad]: the dynamic deflection."""
    huber_k: float = 2.0
    """Huber threshold on the whitened accelerometer residual [-]; 0 turns the kernel off."""
    coast_rad_sqrt_s: float = 0.01
    """Inclination noise density while the gyro is invalid and the encoders carry it
    [rad/sqrt(s)]; for a gap inside a keyframe the link's bending rate over it bounds the error
    more tightly (``smoother.graph.coast_variance``)."""
    static_initial_rad: float = 0.01
    """Prior 1-sigma of d beyond the mechanics [rad] (all of it without mechanics)."""
    static_pose_rad_sqrt_s: float = 2e-3
    """Drift density of d per unit joint speed [rad/sqrt(s) per rad/s]: what the pose model
    leaves out changes with the pose, the mechanics' error first (d has no pose-dependent prior,
    so its walk carries that error from one pose to the next; the Kalman filter's prior on its
    pose model's coefficients does, and its walk is ten times smaller)."""
    static_rw_rad_sqrt_s: float = 1e-5
    """Drift density of d at rest [rad/sqrt(s)]."""
    relinearize: bool = False
    """Let ISAM2 relinearize. Every factor is linear but for the Huber kernel's weight, which
    without relinearization stays the one at insertion (the innovation against the gyro's
    prediction, like a filter's gate); on the shipped recordings both give the same errors
    within 0.1 mdeg, and relinearizing costs more per frame."""
    relinearize_threshold: float = 1e-4
    """ISAM2 relinearizes variables whose estimate moved by more than this [rad, rad/s]."""
    factorization: str = "QR"
    """ISAM2's factorization, "QR" or "CHOLESKY" (Cholesky declares the bias chain, a random walk
    of ~1e-8 rad/s per keyframe under a 1e-4 rad/s prior, indeterminate); the batch solve is
    Householder QR (``estimation.smoother.batch``)."""
    online_calibration: bool = True
    """Given a robot without calibration (``RobotModel.calibration`` None) but with mechanics,
    calibrate it from the rests of ordinary motion (``estimation.online_calibration``): online,
    each solve runs in a child process and the smoother continues on its result from the next
    rest (warm-started from its own estimate); ``run`` solves over the recording's rests first.
    ``diagnostics["calibration"]`` reports after how many moves each value was determined."""
    online_background: bool = True
    """Online, solve the calibration in a child process (the stream never waits); False: in
    ``update`` at once (reproducible; a solve takes far longer than a control period, so not for a
    live loop)."""

    POSITIVE: ClassVar[tuple[str, ...]] = ImuNoise.POSITIVE + (
        "keyframe_hz", "lag_s", "ringing_power_s", "static_initial_rad", "dynamic_rest_rad", "coast_hold_s",
        "gap_s", "jump_rad")
