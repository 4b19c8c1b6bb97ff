"""Scenarios: the paper's moves as trajectories (eq 3), paired with a sensor model or the
simulated flexible plant."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from controller.trajectory import MoveSequence, quintic
from estimation.robot import paper_rig
from sensors.plant.mechanics import paper_mechanics
from sensors.plant.plant import PlantConfig
from sensors.plant.record import record
from sensors.recording import Recording
from sensors.rigid import rigid_recording

PAPER_Q0_DEG = (90.0, -90.0, -45.0)
"""The paper's start pose q0 [deg]."""
PAPER_QF_DEG = (80.0, -45.0, -90.0)
"""The paper's end pose qf [deg]."""
JOINT3_START_DEG = (90.0, -90.0, -90.0)
"""Joint-3 experiment: joint 3 from -90 deg to 0 deg, the others still (links 1 up, 2 level)."""
JOINT_LIMITS_DEG = ((45.0, 135.0), (-135.0, -30.0), (-120.0, 0.0))
"""Joint ranges used by the random scenario [deg]."""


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


@dataclass(frozen=True)
class Scenario:
    """A named plant run: its trajectory (built from the seed), length and default payload."""

    description: str
    moves: Callable[[int], MoveSequence]
    duration_s: float
    payload_kg: float = 5.0


def _single(start_deg, end_deg, rest_before_s: float, move_s: float) -> Callable[[int], MoveSequence]:
    return lambda seed: MoveSequence(np.radians([start_deg, end_deg]), [rest_before_s], [move_s])


def random_moves(seed: int, count: int = 2, rest_s: tuple[float, float] = (2.0, 3.0),
                 move_s: tuple[float, float] = (3.0, 5.0)) -> MoveSequence:
    """Seeded rest-to-rest moves between random poses inside ``JOINT_LIMITS_DEG``."""
    rng = np.random.default_rng(seed)
    limits = np.radians(JOINT_LIMITS_DEG)
    poses = [np.radians(PAPER_Q0_DEG)] + [rng.uniform(limits[:, 0], limits[:, 1]) for _ in range(count)]
    durations = rng.uniform(*move_s, count)
    rests = rng.uniform(*rest_s, count)
    starts = np.cumsum(rests + np.r_[0.0, durations[:-1]])
    return MoveSequence(np.array(poses), starts, durations)


SCENARIOS: dict[str, Scenario] = {
    "paper-sim-1s": Scenario("the paper's simulation move q0 -> qf in 1 s; 2 s rest before, 12 s after",
                             _single(PAPER_Q0_DEG, PAPER_QF_DEG, 2.0, 1.0), 15.0),
    "paper-exp-5s": Scenario("the paper's experiment move q0 -> qf in 5 s; 5 s rest before, 25 s after",
                             _single(PAPER_Q0_DEG, PAPER_QF_DEG, 5.0, 5.0), 35.0),
    "joint3-2s": Scenario("joint 3 from -90 deg to 0 deg in 2 s, others still; 3 s rest before, 12 s after",
                          _single(JOINT3_START_DEG, (90.0, -90.0, 0.0), 3.0, 2.0), 17.0),
    "fast-joint3": Scenario("joint 3 from -90 deg to 0 deg in 1 s with 8 kg payload: rings for seconds; "
                            "3 s rest before, 18 s after",
                            _single(JOINT3_START_DEG, (90.0, -90.0, 0.0), 3.0, 1.0), 22.0, payload_kg=8.0),
    "random-slow": Scenario("two seeded rest-to-rest moves of 3-5 s within the joint limits, 2-3 s rests, "
                            "12 s rest at the end", random_moves, 0.0),
}


def plant_config(name: str, payload_kg: float | None = None,
                 config: PlantConfig | None = None) -> PlantConfig:
    """The plant of scenario ``name``: the default rig (or ``config``) with the scenario's payload
    (or ``payload_kg``)."""
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; available: {sorted(SCENARIOS)}")
    payload = SCENARIOS[name].payload_kg if payload_kg is None else payload_kg
    if payload < 0:
        raise ValueError(f"payload: expected >= 0 kg, got {payload}")
    config = config or PlantConfig()
    return replace(config, mechanics=config.mechanics.with_payload(payload))


def simulate(name: str, seed: int = 1, payload_kg: float | None = None,
             config: PlantConfig | None = None) -> Recording:
    """Run scenario ``name`` on the flexible plant (default rig, or ``config``)."""
    config = plant_config(name, payload_kg, config)
    payload = config.mechanics.payload_kg
    scenario = SCENARIOS[name]
    moves = scenario.moves(seed)
    duration = scenario.duration_s or moves.end_s + 12.0
    description = (f"{name}: {scenario.description}; flexible plant, default rig, payload "
                   f"{payload:g} kg, seed {seed}")
    return record(config, moves, duration, seed, description)


SHIPPED_SIMULATIONS: dict[str, tuple[str, int, float | None]] = {
    "paper-sim-1s": ("paper-sim-1s", 1, None),
    "paper-exp-5s": ("paper-exp-5s", 1, None),
    "joint3-2s": ("joint3-2s", 1, None),
    "fast-joint3": ("fast-joint3", 1, None),
    "random-slow": ("random-slow", 1, None),
    "paper-sim-1s-payload-10kg": ("paper-sim-1s", 2, 10.0),
}
"""The shipped flexible-plant recordings (``datasets/``): folder -> (scenario, seed, payload
[kg], None for the scenario's own)."""


def simulate_shipped(folder: str, config: PlantConfig | None = None, seed: int | None = None) -> Recording:
    """The shipped recording ``folder`` simulated again (on ``config``, with ``seed`` if given)."""
    if folder not in SHIPPED_SIMULATIONS:
        raise ValueError(f"unknown shipped recording {folder!r}; known: {sorted(SHIPPED_SIMULATIONS)}")
    name, shipped_seed, payload = SHIPPED_SIMULATIONS[folder]
    return simulate(name, seed=shipped_seed if seed is None else seed, payload_kg=payload, config=config)


__all__ = ["PAPER_Q0_DEG", "PAPER_QF_DEG", "SCENARIOS", "SHIPPED_SIMULATIONS", "Scenario", "paper_move",
           "paper_mechanics", "plant_config", "random_moves", "rigid_paper_sim", "simulate",
           "simulate_shipped"]
