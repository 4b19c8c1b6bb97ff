"""The thin compensation controller of the paper (Fig. 3): q_ref = q_desired - dq_hat per joint.

The static deflection estimate enters at the position level of the joint cascade. The
correction is shaped before it reaches the drives: magnitude clamp, slew-rate limit, a smooth
enable/disable ramp, and freeze — the last good correction is held, and flagged, while the
estimate of a joint is invalid, not finite, or less certain than ``max_std_rad``.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

from estimation.interface import Estimate
from estimation.robot import RobotModel
from sensors.plant.arm import FlexibleArm
from sensors.plant.mechanics import ArmMechanics


class ResonanceWarning(UserWarning):
    """The static low-pass cut-off is not below the arm's lowest resonance."""


@dataclass(frozen=True)
class CompensationParams:
    """Shaping of the correction (joint units)."""

    max_correction_rad: float = math.radians(3.0)
    """Largest correction magnitude per joint [rad]."""
    max_rate_rad_s: float = math.radians(2.0)
    """Largest change of the correction per second [rad/s] (slew-rate limit)."""
    ramp_s: float = 2.0
    """Duration of the smooth (raised-cosine) enable and disable ramps [s]."""
    max_std_rad: float | None = math.radians(0.5)
    """Freeze a joint's correction while its estimate's 1-sigma exceeds this [rad]; None: never."""

    def __post_init__(self) -> None:
        for name in ("max_correction_rad", "max_rate_rad_s", "ramp_s"):
            value = getattr(self, name)
            if not (value > 0 and math.isfinite(value)):
                raise ValueError(f"{name}: expected a positive number, got {value!r}")
        if self.max_std_rad is not None and not self.max_std_rad > 0:
            raise ValueError(f"max_std_rad: expected a positive number or None, got {self.max_std_rad!r}")


@dataclass(frozen=True)
class Command:
    """One controller output: ``q_ref`` (n,) for the drives [rad], the ``correction`` applied
    (n,) [rad], per joint ``frozen`` flags, and the ramp ``level`` in [0, 1]."""

    t: float
    q_ref: np.ndarray
    correction: np.ndarray
    frozen: np.ndarray
    level: float


def check_cutoff(cutoff_hz: float, lowest_resonance_hz: float | None,
                 damping_ratio: float | None = None, stages: int = 1) -> None:
    """Warn (``ResonanceWarning``) when the static low-pass is not below the lowest resonance:
    the compensation would then feed vibration back into the joints (the paper's caution).

    With the mode's ``damping_ratio`` known, also warn when the low-pass (``stages`` first-order
    sections, gain ~ (f_c / f_1)^stages) still passes more of the resonance than twice the damping
    ratio, the mode's peak being 1 / (2 zeta): measured on the simulated rig, one 0.1 Hz section
    against a 2.1 Hz, 1.5 %-damped mode (5 % > 3 %) rings the arm up in closed loop; 0.02 Hz or
    two 0.1 Hz sections do not.
    """
    if lowest_resonance_hz is None:
        return
    if cutoff_hz >= lowest_resonance_hz:
        warnings.warn(f"static low-pass cut-off {cutoff_hz:g} Hz is not below the arm's lowest "
                      f"resonance {lowest_resonance_hz:.3g} Hz", ResonanceWarning, stacklevel=2)
        return
    gain = (cutoff_hz / lowest_resonance_hz) ** stages
    if damping_ratio is not None and gain >= 2.0 * damping_ratio:
        warnings.warn(f"static low-pass cut-off {cutoff_hz:g} Hz ({stages} section(s)) passes "
                      f"{gain:.1%} of the {lowest_resonance_hz:.3g} Hz resonance, more than twice "
                      f"its damping ratio {damping_ratio:.1%}: the closed loop may ring up",
                      ResonanceWarning, stacklevel=2)


def lowest_resonance_hz(robot: RobotModel, q_rad: np.ndarray | None = None) -> float | None:
    """The arm's first natural frequency with the motors held [Hz], from the robot model's
    mechanics (None without them); at ``q_rad`` (default: stretched out, typically the lowest)."""
    if robot.mechanics is None:
        return None
    arm = FlexibleArm(ArmMechanics.from_robot(robot))
    q = np.zeros(robot.n_links) if q_rad is None else np.asarray(q_rad, dtype=float)
    return float(arm.natural_frequencies_rad_s(q)[0] / (2.0 * math.pi))


class CompensationController:
    """q_ref = q_desired - slew_limited(level * shaped(dq_hat)); ``update`` once per period."""

    def __init__(self, n_joints: int, params: CompensationParams | None = None,
                 cutoff_hz: float | None = None, lowest_resonance_hz: float | None = None,
                 damping_ratio: float | None = None, lowpass_stages: int = 1) -> None:
        self.params = params or CompensationParams()
        self.n = n_joints
        if cutoff_hz is not None:
            check_cutoff(cutoff_hz, lowest_resonance_hz, damping_ratio, lowpass_stages)
        self._correction = np.zeros(n_joints)
        self._held = np.zeros(n_joints)
        self._level = 0.0
        self._target_level = 0.0
        self._ramp_from = 0.0
        self._ramp_start: float | None = None
        self._t_prev: float | None = None
        self.freeze_count = np.zeros(n_joints, dtype=np.int64)
        """Per joint: control periods spent frozen."""

    def enable(self, t: float) -> None:
        """Ramp the compensation in from time ``t``."""
        self._start_ramp(t, 1.0)

    def disable(self, t: float) -> None:
        """Ramp the compensation out from time ``t``."""
        self._start_ramp(t, 0.0)

    def _start_ramp(self, t: float, target: float) -> None:
        self._ramp_from, self._target_level, self._ramp_start = self._level, target, t

    def _ramp_level(self, t: float) -> float:
        """Raised-cosine ramp from the level at the ramp start to the target."""
        if self._ramp_start is None:
            return self._level
        s = min(1.0, max(0.0, (t - self._ramp_start) / self.params.ramp_s))
        shape = 0.5 - 0.5 * math.cos(math.pi * s)
        return self._ramp_from + (self._target_level - self._ramp_from) * shape

    def update(self, t: float, q_desired: np.ndarray, estimate: Estimate | None) -> Command:
        """Joint references for the drives at time ``t`` from the desired joint angles and the
        newest estimate (None: nothing new, hold)."""
        p = self.params
        dt = 0.0 if self._t_prev is None else max(0.0, t - self._t_prev)
        self._t_prev = t
        frozen = np.ones(self.n, dtype=bool)
        if estimate is not None:
            deflection = np.asarray(estimate.deflection, dtype=float)
            good = np.asarray(estimate.valid, bool) & np.isfinite(deflection)
            if p.max_std_rad is not None and estimate.deflection_std is not None:
                std = np.asarray(estimate.deflection_std, dtype=float)
                good &= np.isfinite(std) & (std <= p.max_std_rad)
            self._held = np.where(good, np.clip(deflection, -p.max_correction_rad,
                                                p.max_correction_rad), self._held)
            frozen = ~good
        self.freeze_count += frozen
        self._level = self._ramp_level(t)
        # the slew limit acts on what reaches the drives, ramp included
        target = self._level * self._held
        step = np.clip(target - self._correction, -p.max_rate_rad_s * dt, p.max_rate_rad_s * dt)
        self._correction = self._correction + step
        q_ref = np.asarray(q_desired, dtype=float) - self._correction
        return Command(t, q_ref, self._correction.copy(), frozen, self._level)
