"""Hardware in the loop: the simulated arm started as a rig process (``sensors.plant.hil``), then
the hardware source on its ports (``sensors.rig.RigSource``: the STIM300 emulators' pseudo-
terminals read by the real driver, encoders and commands over the rig link on 127.0.0.1). One
code path for the simulated arm and a real one; what only a simulation has (the true rig) goes
into the recording's ``SourceInfo``. The rig sends its tracker in the base frame."""

from __future__ import annotations

import json
import os
import subprocess
from dataclasses import replace

import numpy as np

from flexsag.processes import set_process_affinity, usable_cores
from flexsag.sensors.plant.hil import ACCEPT_TIMEOUT_S, RigOptions, start_process
from flexsag.sensors.plant.plant import PlantConfig, true_rig
from flexsag.sensors.plant.realism import described_robot, recorded_truth
from flexsag.sensors.rig import RigSource
from flexsag.sensors.source import SourceBlock, SourceInfo


class HilSource:
    """``LoopSource`` over the simulated arm in its own process (module docstring). Start it
    within ``ACCEPT_TIMEOUT_S`` of construction: the rig process waits that long for the loop,
    then exits; it ends when the loop's link closes.

    ``midpoint_passes`` of the plant (default 1, see ``PlantConfig``): the plant stands in for
    hardware and must keep up with the wall clock; a one-pass step costs about a fifth less.
    ``options`` are the rig's (``RigOptions``: its clock, link loss and delay).
    """

    def __init__(self, config: PlantConfig, q0_rad: np.ndarray, seed: int, duration_s: float,
                 baudrate: int = 1843200, midpoint_passes: int = 1,
                 options: RigOptions | None = None) -> None:
        config = replace(config, midpoint_passes=midpoint_passes)
        rig = true_rig(config, np.random.default_rng(seed))  # the plant process draws the same
        robot = described_robot(rig, replace(config.robot, mechanics=config.mechanics))
        _, truth_rig = recorded_truth(rig, robot)
        options = replace(options or RigOptions(), duration_s=duration_s + 30.0, end_with_client=True,
                          accept_timeout_s=ACCEPT_TIMEOUT_S)
        self.process, self.ready = start_process(config, q0_rad, seed, options)
        self.ports = self.ready["imus"]
        self._affinity = _separate_cores(self.process.pid)
        self.report: dict | None = None
        """The rig process's counters, once it has ended (``close``)."""
        try:
            self.rig = RigSource(robot, self.ready["rig"], self.ports, baudrate=baudrate,
                                 info=SourceInfo("simulated", config.encoder.rate_hz,
                                                 config.tracker.rate_hz, "base", truth_rig))
        except Exception:
            self.process.kill()
            self.process.wait()
            raise
        self.robot, self.streams, self.info = robot, self.rig.streams, self.rig.info

    @property
    def drivers(self):
        return self.rig.drivers

    def start(self) -> None:
        if self.process.poll() is not None:
            raise RuntimeError(f"simulated rig process exited (status {self.process.returncode}) before "
                               f"start: it waits {ACCEPT_TIMEOUT_S:g} s for the loop")
        self.rig.start()

    def poll(self, t_s: float) -> SourceBlock:
        return self.rig.poll(t_s)

    def send(self, t_s: float, q_ref: np.ndarray, qd_ref: np.ndarray, qdd_ref: np.ndarray) -> None:
        self.rig.send(t_s, q_ref, qd_ref, qdd_ref)

    def hold(self, t_s: float) -> None:
        self.rig.hold(t_s)

    def idle(self, seconds: float) -> None:
        self.rig.idle(seconds)

    def close(self) -> None:
        self.rig.close()
        try:
            self.process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
        out = self.process.stdout.read()  # two short lines: the pipe never filled
        self.process.stdout.close()
        lines = [line for line in out.decode().splitlines() if line.startswith("{")]
        self.report = json.loads(lines[-1]) if lines else None
        if self._affinity is not None:
            set_process_affinity(self._affinity)

    @property
    def imu_stats(self) -> dict:
        """``RigSource.imu_stats``."""
        return self.rig.imu_stats


def _separate_cores(plant_pid: int) -> set[int] | None:
    """Give the plant process a core of its own and keep this process off it (machines with
    >= 2 usable cores); returns this process's previous affinity to restore. The plant stands
    in for hardware that never waits for the controller: sharing a core, the two Python
    processes slowed each other and the emulated STIM300s fell behind real time."""
    cores = usable_cores()
    if cores is None or len(cores) < 2:
        return None
    os.sched_setaffinity(plant_pid, {cores[-1]})
    set_process_affinity(set(cores[:-1]))
    return set(cores)
