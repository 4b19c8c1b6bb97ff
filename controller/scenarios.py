"""Scenarios: the paper's moves as trajectories (eq 3), paired with a plant or sensor model."""

from __future__ import annotations

import numpy as np

from controller.trajectory import quintic
from estimation.robot import paper_rig
from sensors.recording import Recording
from sensors.rigid import rigid_recording

PAPER_Q0_DEG = (90.0, -90.0, -45.0)
"""The paper's start pose q0 [deg]."""
PAPER_QF_DEG = (80.0, -45.0, -90.0)
"""The paper's end pose qf [deg]."""


def paper_move(t_s: np.ndarray, tf_s: float, t_start_s: float):
    """The paper's rest-to-rest quintic q0 -> qf in ``tf_s`` starting at ``t_start_s``:
    (q, qd, qdd), each (T, 3)."""
    return quintic(np.radians(PAPER_Q0_DEG), np.radians(PAPER_QF_DEG), tf_s, t_s, t0=t_start_s)


def rigid_paper_sim(noisy: bool, seed: int = 1, rest_before_s: float = 1.0,
                    rest_after_s: float = 3.0) -> Recording:
    """The paper's rigid-link simulation: q0 -> qf in 1 s with rest before and after, at 2 kHz;
    exact, or with STIM300 white noise and AT960 noise (seeded)."""
    robot = paper_rig()
    rate = robot.imus[0].rate_hz
    n_samples = int(round((rest_before_s + 1.0 + rest_after_s) * rate)) + 1
    t = np.arange(n_samples) / rate
    q, qd, qdd = paper_move(t, 1.0, rest_before_s)
    rng = np.random.default_rng(seed) if noisy else None
    kind = "STIM300 white noise (ARW, VRW) and AT960 noise" if noisy else "noise-free"
    return rigid_recording(
        robot, t, q, qd, qdd, rng,
        description=(f"Rigid links, the paper's simulation move q0 = {list(PAPER_Q0_DEG)} deg -> "
                     f"qf = {list(PAPER_QF_DEG)} deg in 1 s, {rest_before_s} s rest before and "
                     f"{rest_after_s} s after; {kind}" + (f", seed {seed}" if noisy else "")))
