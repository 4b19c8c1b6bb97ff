"""Sensor specifications from the datasheets (values as in reference/stim300-at960.md).

STIM300: Safran "STIM300 Inertia Measurement Unit" datasheet TS1524 rev.30 (hardware F-J),
standard 10 g variant; Leica AT960: MPE of a 3D point per ISO 10360-10 as quoted for the AT960.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

G0_M_S2 = 9.80665
"""Standard gravity the STIM300 uses for its g and m/s units."""


@dataclass(frozen=True)
class Stim300Spec:
    """STIM300 noise and range figures (TS1524 rev.30, 400 deg/s gyro, 10 g accelerometer)."""

    gyro_arw_rad_sqrt_s: float = math.radians(0.15) / 60.0
    """Angular random walk 0.15 deg/sqrt(h) [rad/sqrt(s)]."""
    gyro_bias_instability_rad_s: float = math.radians(0.3) / 3600.0
    """Allan-deviation floor 0.3 deg/h [rad/s]."""
    gyro_bias_run_to_run_rad_s: float = math.radians(4.0) / 3600.0
    """Turn-on bias repeatability 4 deg/h, 1 sigma [rad/s]."""
    gyro_range_rad_s: float = math.radians(400.0)
    """Full scale +-400 deg/s [rad/s]."""
    gyro_saturation_rad_s: float = math.radians(480.0)
    """Output saturates at +-480 deg/s with the overload bit set [rad/s]."""
    gyro_lsb_rad_s: float = math.radians(2.0**-14)
    """Angular-rate LSB 2^-14 deg/s [rad/s]."""
    acc_vrw_m_s_sqrt_s: float = 0.07 / 60.0
    """Velocity random walk 0.07 m/s/sqrt(h) [m/s/sqrt(s)] (10 g, rev.30)."""
    acc_bias_instability_m_s2: float = 0.04e-3 * G0_M_S2
    """Allan-deviation floor 0.04 mg [m/s^2] (10 g, rev.30)."""
    acc_bias_run_to_run_m_s2: float = 0.75e-3 / 2.0 * G0_M_S2
    """Switch-on repeatability +-0.75 mg, read as 2 sigma [m/s^2] (10 g, rev.30)."""
    acc_range_m_s2: float = 10.0 * G0_M_S2
    """Range 10 g [m/s^2]."""
    acc_overload_m_s2: float = 11.0 * G0_M_S2
    """Overload flag at range + 10 % [m/s^2]."""
    acc_lsb_m_s2: float = 2.0**-19 * G0_M_S2
    """Acceleration LSB 2^-19 g on the 10 g range [m/s^2]."""
    internal_rate_hz: float = 2000.0
    """Internal sample rate [Hz]."""

    def white_sigma(self, density: float, rate_hz: float | None = None) -> float:
        """Per-sample sigma of white noise with density N sampled at ``rate_hz``: N sqrt(f)."""
        return density * math.sqrt(rate_hz or self.internal_rate_hz)

    @property
    def gyro_sigma_rad_s(self) -> float:
        """Per-sample gyro white noise at the internal 2 kHz rate [rad/s] (0.112 deg/s)."""
        return self.white_sigma(self.gyro_arw_rad_sqrt_s)

    @property
    def acc_sigma_m_s2(self) -> float:
        """Per-sample accelerometer white noise at 2 kHz [m/s^2] (0.052 m/s^2, 5.3 mg)."""
        return self.white_sigma(self.acc_vrw_m_s_sqrt_s)


STIM300 = Stim300Spec()


def at960_sigma_m(distance_m: float) -> float:
    """Per-axis 1-sigma of an AT960 point at ``distance_m``: typical = MPE / 2 with
    MPE = 15 um + 6 um/m [m]."""
    return (15e-6 + 6e-6 * distance_m) / 2.0
