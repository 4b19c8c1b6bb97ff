"""The rig a user really has: IMUs not bolted on exactly, mechanics off the data sheet, a laser
tracker in its own frame, turn-on biases of one power-on.

``RigRealism`` says how far the true rig lies from the nominal one a user writes into
``recording.json``; ``RigRealism.draw(rig_seed, ...)`` gives one such ``TrueRig``, the same for
every recording made with the same ``rig_seed`` (the same arm and power-on), while the noise of
each recording comes from its own seed. The truth is kept in ``truth.rig`` of the recording only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial.transform import Rotation

from flexsag.estimation.robot import Mechanics, RobotModel
from flexsag.estimation.specs import STIM300

RIG_STREAM = 14
"""Second word of the rig generator's seed ``[rig_seed, RIG_STREAM]``: keeps the rig's draws apart
from the recording noise drawn from ``default_rng(seed)``."""


@dataclass(frozen=True)
class TrueRig:
    """One drawn rig: per IMU the true ``link_R_imu`` (n, 3, 3) and the mounting rotation
    vector in the link frame (n, 3) [rad] (z about the joint axis); the true mechanics; the
    tracker registration ``base_T_tracker`` (4x4, None for a base-frame tracker); the STIM300
    turn-on biases (n, 6) (gyro [rad/s], accelerometer [m/s^2], IMU frames)."""

    link_R_imu: np.ndarray
    mount_rotvec_rad: np.ndarray
    mechanics: Mechanics
    base_T_tracker: np.ndarray | None
    turn_on_bias: np.ndarray
    rig_seed: int

    @property
    def tracker_frame(self) -> str:
        """``tracker.frame`` of the rig's recordings."""
        return "base" if self.base_T_tracker is None else "tracker"

    def robot(self, nominal: RobotModel) -> RobotModel:
        """The true rig as a robot description (what a perfect calibration would write)."""
        imus = tuple(replace(imu, link_R_imu=R, acc_bias_m_s2=bias)
                     for imu, R, bias in zip(nominal.imus, self.link_R_imu, self.turn_on_bias[:, 3:],
                                             strict=True))
        return replace(nominal, imus=imus, mechanics=self.mechanics,
                       base_T_tracker=self.base_T_tracker)

    def to_json(self, nominal: RobotModel) -> dict:
        """``truth.rig`` of ``recording.json`` (``sensors.recording.TruthStream``)."""
        return {"rig_seed": self.rig_seed, "robot": self.robot(nominal).to_json(),
                "mount_rotvec_rad": self.mount_rotvec_rad.tolist(),
                "gyro_bias_rad_s": self.turn_on_bias[:, :3].tolist()}


def described_robot(rig: TrueRig | None, robot: RobotModel) -> RobotModel:
    """The description a source of the plant hands its estimators: ``robot``, marked as the rig as
    it is for the ideal rig (``rig`` None), as ``Recording.true_robot`` does, so that they take
    its mechanics as known and do not calibrate it online; otherwise as written down."""
    if rig is not None or robot.calibration is not None:
        return robot
    return replace(robot, calibration={"nominal": robot.to_json(), "source": "truth"})


def recorded_truth(rig: TrueRig | None, nominal: RobotModel) -> tuple[str, dict | None]:
    """What a recording of ``rig`` (None: the ideal rig) says of it: its ``tracker.frame`` and
    its ``truth.rig`` (None for the ideal rig)."""
    if rig is None:
        return "base", None
    return rig.tracker_frame, rig.to_json(nominal)


def _factor(rng: np.random.Generator, sigma: float, size: int) -> np.ndarray:
    """Multiplicative errors 1 + sigma z, kept in [0.5, 1.5] (a part is never off by half)."""
    return np.clip(1.0 + sigma * rng.standard_normal(size), 0.5, 1.5)


@dataclass(frozen=True)
class RigRealism:
    """How the true rig is drawn around the nominal one (1-sigma values)."""

    mount_sigma_rad: float = math.radians(0.2)
    """Each IMU's mounting rotation: about the joint axis and two tilts, each N(0, sigma)."""
    EI_sigma: float = 0.15
    """Relative error of each link's bending stiffness."""
    joint_stiffness_sigma: float = 0.15
    """Relative error of each gearbox stiffness."""
    payload_sigma: float = 0.20
    """Relative error of the payload mass."""
    tracker_frame: bool = True
    """The tracker reports in its own frame: z up (levelled to ``tracker_tilt_sigma_rad``),
    a uniformly random azimuth, its origin where it stands (``TrackerModel.base_p_tracker_m``)."""
    tracker_tilt_sigma_rad: float = math.radians(0.01)

    def draw(self, rig_seed: int, robot: RobotModel, mechanics: Mechanics,
             base_p_tracker_m) -> TrueRig:
        rng = np.random.default_rng([rig_seed, RIG_STREAM])
        n = robot.n_links
        rotvec = rng.normal(0.0, self.mount_sigma_rad, (n, 3))
        link_R_imu = Rotation.from_rotvec(rotvec).as_matrix() @ robot.link_R_imus
        EI = np.array([link.EI_N_m2 for link in mechanics.links]) * _factor(rng, self.EI_sigma, n)
        k = (np.array([j.stiffness_N_m_rad for j in mechanics.joints])
             * _factor(rng, self.joint_stiffness_sigma, n))
        true = replace(mechanics,
                       links=tuple(replace(link, EI_N_m2=float(e))
                                   for link, e in zip(mechanics.links, EI, strict=True)),
                       joints=tuple(replace(j, stiffness_N_m_rad=float(kj))
                                    for j, kj in zip(mechanics.joints, k, strict=True)),
                       payload_kg=float(mechanics.payload_kg * _factor(rng, self.payload_sigma, 1)[0]))
        registration = None
        if self.tracker_frame:
            azimuth = rng.uniform(0.0, 2.0 * math.pi)
            z_up = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])  # tracker z -> base y
            tilt = Rotation.from_rotvec([*rng.normal(0.0, self.tracker_tilt_sigma_rad, 2), 0.0])
            registration = np.eye(4)
            registration[:3, :3] = tilt.as_matrix() @ z_up @ Rotation.from_rotvec([0, 0, azimuth]).as_matrix()
            registration[:3, 3] = base_p_tracker_m
        sigma = np.array([STIM300.gyro_bias_run_to_run_rad_s] * 3 + [STIM300.acc_bias_run_to_run_m_s2] * 3)
        turn_on = rng.standard_normal((n, 6)) * sigma
        return TrueRig(link_R_imu, rotvec, true, registration, turn_on, rig_seed)
