"""Closed loop on the simulated plant, as fast as possible: plant -> frames -> estimator ->
compensation controller -> joint references, one IMU sample per step."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controller.compensation import CompensationController, CompensationParams
from controller.trajectory import MoveSequence
from estimation.interface import Estimator, Frame
from sensors.plant.plant import FlexiblePlant


@dataclass(frozen=True)
class LoopResult:
    """Streams of a closed-loop run: tracker samples (t, base_p_target), the desired and the
    commanded joint angles at each control step, and the estimator's static deflection."""

    tracker_t_s: np.ndarray
    tracker_m: np.ndarray
    t_s: np.ndarray
    q_desired_rad: np.ndarray
    q_command_rad: np.ndarray
    deflection_rad: np.ndarray
    frozen: np.ndarray


def run_closed_loop(plant: FlexiblePlant, moves: MoveSequence, duration_s: float,
                    estimator: Estimator, compensate: bool = True,
                    params: CompensationParams | None = None) -> LoopResult:
    """Drive ``plant`` along ``moves`` for ``duration_s`` with the correction of ``estimator``
    (``compensate=False``: the same loop without correction). The estimator sees each IMU sample
    with the latest encoder reading and the reference rates, as a live frame source would."""
    n = plant.robot.n_links
    controller = CompensationController(n, params)
    if compensate:
        controller.enable(0.0)
    steps = int(round(duration_s / plant.dt))
    t = np.arange(steps) * plant.dt
    q_des, qd_des, qdd_des = moves(t)
    q_enc = plant.motor_angles
    command = controller.update(0.0, q_des[0], None)
    trk_t, trk, cmd, dq, frozen = [], [], [], [], []
    for k in range(steps):
        s = plant.step(command.q_ref, qd_des[k], qdd_des[k])
        if s.encoders_rad is not None:
            q_enc = s.encoders_rad
        if s.tracker_m is not None:
            trk_t.append(s.t_s)
            trk.append(s.tracker_m)
        estimate = None
        if s.gyro_rad_s is not None:
            frame = Frame(s.t_imu_s, q_enc, qd_des[k], qdd_des[k], s.gyro_rad_s, s.acc_m_s2,
                          s.imu_status == 0)
            estimate = estimator.update(frame)
        command = controller.update(s.t_s, q_des[min(k + 1, steps - 1)], estimate)
        cmd.append(command.q_ref)
        dq.append(command.correction)
        frozen.append(command.frozen)
    return LoopResult(np.array(trk_t), np.array(trk), t + plant.dt, q_des, np.array(cmd),
                      np.array(dq), np.array(frozen))
