"""The simulated plant as a live-loop source, stepped in this process."""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from flexsag.estimation.interface import Frame
from flexsag.sensors.plant.drives import JointCommand
from flexsag.sensors.plant.plant import FlexiblePlant
from flexsag.sensors.plant.realism import described_robot, recorded_truth
from flexsag.sensors.plant.record import TruthSampler
from flexsag.sensors.source import SourceBlock, SourceInfo


class SimSource:
    """The simulated plant in this process: ``poll(t)`` steps it to ``t``, the drives
    interpolating along the last command (``JointCommand``); the drives hold the start pose
    until the first command, and the first block carries the encoders' reading at power-on.

    ``qd``/``qdd`` of the frames come from the commanded trajectory (as a live source with a
    reference would), ``q`` from the latest encoder sample.
    """

    streams = ("tracker", "truth")

    def __init__(self, plant: FlexiblePlant, truth_rate_hz: float = 50.0) -> None:
        self.plant = plant
        self.robot = described_robot(plant.rig, replace(plant.robot, mechanics=plant.config.mechanics))
        tracker_frame, truth_rig = recorded_truth(plant.rig, self.robot)
        config = plant.config
        self.info = SourceInfo("simulated", config.encoder.rate_hz, config.tracker.rate_hz, tracker_frame,
                               truth_rig)
        self.truth_base_T_tracker = None if plant.rig is None else plant.rig.base_T_tracker
        """The simulated tracker's registration, for evaluation only (None: base frame)."""
        self._truth = TruthSampler(plant, truth_rate_hz)
        n = self.robot.n_links
        self._command = JointCommand(0.0, plant.motor_angles, np.zeros(n), np.zeros(n))
        self._q_enc = plant.read_encoders()
        self._power_on: list[tuple] = []

    def start(self) -> None:
        self._power_on = [(self.plant.t, self._q_enc)]

    def poll(self, t_s: float) -> SourceBlock:
        n = self.robot.n_links
        block = SourceBlock(imu=[[] for _ in range(n)], encoders=self._power_on)
        self._power_on = []
        while self.plant.t < t_s - 0.5 * self.plant.dt:
            q_ref, qd_ref, qdd_ref = self._command.at(self.plant.t)
            s = self.plant.step(q_ref, qd_ref, qdd_ref)
            if s.encoders_rad is not None:
                self._q_enc = s.encoders_rad
                block.encoders.append((s.t_s, s.encoders_rad))
            if s.tracker_m is not None:
                block.tracker.append((s.t_s, s.tracker_m))
            if (truth := self._truth.sample(s)) is not None:
                block.truth.append(truth)
            if s.gyro_rad_s is not None:
                for k in range(n):
                    block.imu[k].append((s.t_imu_s, s.gyro_rad_s[k], s.acc_m_s2[k], s.imu_status[k]))
                block.frames.append(Frame(s.t_imu_s, self._q_enc, qd_ref, qdd_ref, s.gyro_rad_s,
                                          s.acc_m_s2, s.imu_status == 0))
        return block

    def send(self, t_s: float, q_ref: np.ndarray, qd_ref: np.ndarray, qdd_ref: np.ndarray) -> None:
        self._command = JointCommand(t_s, np.asarray(q_ref, float), np.asarray(qd_ref, float),
                                     np.asarray(qdd_ref, float))

    def idle(self, seconds: float) -> None:
        time.sleep(seconds)

    def hold(self, t_s: float) -> None:
        n = self.robot.n_links
        self._command = JointCommand(t_s, self._q_enc.copy(), np.zeros(n), np.zeros(n))

    def close(self) -> None:
        pass
