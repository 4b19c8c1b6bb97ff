"""Active damping (controller.damping): the linearised closed loop, the measurement, faults and
rest, on the simulated rig."""

import math
from dataclasses import replace

import numpy as np
import pytest
import scipy.signal

from flexsag.controller.compensation import CompensationParams
from flexsag.controller.damping import (
    DampingController,
    DampingParams,
    closed_loop_matrix,
    design,
    highpass_sections,
    inertial_deflection,
    modal_damping,
    modal_gains,
)
from flexsag.controller.loop import LoopConfig, LoopTrace, loop_estimator, run_loop
from flexsag.controller.motion import TrajectoryMotion
from flexsag.controller.scenarios import SCENARIOS
from flexsag.estimation.interface import Frame
from flexsag.estimation.modal import linear_arm
from flexsag.estimation.robot import paper_rig
from flexsag.estimation.specs import stim300_spec
from flexsag.sensors.faults import FaultySource, ImuFault
from flexsag.sensors.plant.plant import FlexiblePlant
from flexsag.sensors.plant.sim_source import SimSource
from flexsag.simulation import plant_config
from tests.conftest import process_pool

PARAMS = DampingParams()
POSES_DEG = [(90.0, -90.0, 0.0), (90.0, -90.0, -90.0), (80.0, -45.0, -90.0)]


def nominal_robot(payload_kg=8.0):
    return paper_rig(plant_config("fast-joint3", payload_kg).mechanics)


@pytest.mark.parametrize("q_deg", POSES_DEG)
def test_the_closed_loop_is_stable_over_payload_and_stiffness_errors(q_deg):
    """Designed on the nominal arm, the loop stays stable, and its first mode damped, on arms with
    the payload -50 %..+50 % and links and gearboxes -30 %..+30 % (the first frequency then
    moves by about 30 %), and with any one IMU's measurement faded out."""
    robot, q = nominal_robot(), np.radians(q_deg)
    gains = modal_gains(linear_arm(robot, q), PARAMS.target_damping_ratio)
    for payload in (0.5, 1.0, 1.5):
        for stiffness in (0.7, 1.0, 1.3):
            arm = linear_arm(robot, q, payload_scale=payload, stiffness_scale=stiffness)
            for dropped in (None, 0, 1, 2):
                g = gains.copy()
                if dropped is not None:
                    g[:, dropped] = 0.0
                largest, hz, zeta = modal_damping(closed_loop_matrix(arm, g, PARAMS), 30.0)
                assert largest < 0.0, (payload, stiffness, dropped)
            _, hz, zeta = modal_damping(closed_loop_matrix(arm, gains, PARAMS), 30.0)
            first = zeta[hz > 2 * PARAMS.highpass_hz][0]
            assert first > 0.15, (payload, stiffness, first)


def test_the_design_adds_the_target_damping_with_a_gain_margin():
    d = design(nominal_robot(), np.radians(POSES_DEG[0]), margin=True)
    assert np.all(d.open_damping < 0.15)
    np.testing.assert_allclose(d.closed_damping - d.open_damping, PARAMS.target_damping_ratio, atol=0.05)
    assert d.gain_margin >= 3.0


def plant_run(scenario, duration_s, seed=3, **config):
    moves = SCENARIOS[scenario].moves(seed)
    cfg = replace(plant_config(scenario), **config)
    return FlexiblePlant(cfg, moves(np.zeros(1))[0][0], np.random.default_rng(seed)), moves


def test_the_measured_deflection_is_the_true_dynamic_deflection():
    """Open loop through a fast move: the gyro-minus-encoder deflection equals the plant's true
    one (inclination at the IMU minus the motor chain) through the same filter, to a few % of
    its swing."""
    plant, moves = plant_run("paper-sim-1s", 4.0)
    robot = replace(plant.robot, mechanics=plant.config.mechanics)
    damping = DampingController(robot, period_s=plant.dt)
    measured, truth = [], []
    q_enc = plant.motor_angles
    while plant.t < 4.0:
        q, qd, qdd = (x[0] for x in moves(np.array([plant.t])))
        s = plant.step(q, qd, qdd)
        q_enc = s.encoders_rad if s.encoders_rad is not None else q_enc
        if s.gyro_rad_s is None:
            continue
        damping.update(s.t_s, [Frame(s.t_imu_s, q_enc, qd, qdd, s.gyro_rad_s, s.acc_m_s2, s.imu_status == 0)])
        measured.append(damping.deflection_rad)
        truth.append(s.true_inclination_rad - np.cumsum(s.true_motor_rad)
                     - inertial_deflection(linear_arm(robot, damping.design_q)) @ qdd)
    b, a = highpass_sections(PARAMS.highpass_hz, damping.frame_rate_hz)
    truth = np.array(truth)
    expected = scipy.signal.lfilter(b, a, truth - truth[0], axis=0)
    measured = np.array(measured)
    swing = np.abs(expected).max(axis=0)
    assert np.all(swing > math.radians(0.05))
    assert np.all(np.abs(measured - expected).max(axis=0) < 0.05 * swing)


def closed_loop(scenario, duration_s, damping, faults=(), seed=3, **config):
    plant, moves = plant_run(scenario, duration_s, seed, **config)
    source = SimSource(plant)
    if faults:
        source = FaultySource(source, list(faults))
    estimator = loop_estimator("complementary", source.robot)
    trace = LoopTrace()
    controller = None if damping is None else DampingController(source.robot, damping)
    report = run_loop(source, estimator, TrajectoryMotion(moves), LoopConfig(duration_s), trace=trace,
                      damping=controller)
    return trace.arrays(), report, controller


def largest_step_rad(trace):
    """The largest change of the command's offset from the desired angles in one period."""
    return np.abs(np.diff(trace["q_command_rad"] - trace["q_desired_rad"], axis=0)).max()


def slew_per_period_rad(trace):
    period = np.diff(trace["t_s"]).max()
    return (CompensationParams().max_rate_rad_s + PARAMS.max_rate_rad_s) * period


def test_an_imu_dropout_fades_its_link_out_without_a_step():
    fault = ImuFault(link=3, start_s=2.6, stop_s=3.6, kind="silent")  # mid-move, ringing
    trace, report, damping = closed_loop("paper-sim-1s", 5.0, PARAMS, [fault])
    faded = report.damping_diagnostics["damping_faded_periods"]
    fade_in = int(round(PARAMS.fade_s / 1e-3))
    assert faded[2] > 1000 and faded[0] == faded[1] == fade_in
    assert report.freeze_count[2] > 900  # the static compensation of the link held meanwhile
    assert largest_step_rad(trace) <= slew_per_period_rad(trace)


def test_a_saturating_imu_is_flagged_and_its_link_fades_out():
    """An accelerometer whose range the move exceeds (overload flag above 1.15 g) flags its
    samples; the links fade out while flagged, and the command never steps."""
    spec = replace(stim300_spec(5), acc_overload_m_s2=1.15 * 9.80665)
    config = plant_config("paper-sim-1s")
    errors = replace(config.imu_errors, spec=spec)
    trace, report, damping = closed_loop("paper-sim-1s", 5.0, PARAMS, imu_errors=errors)
    faded = np.array(report.damping_diagnostics["damping_faded_periods"])
    assert faded.max() > int(round(PARAMS.fade_s / 1e-3)) + 50
    assert largest_step_rad(trace) <= slew_per_period_rad(trace)


def rest_rms_m(damping):
    """The reflector's RMS about its mean over 60 s at rest [m] (tracker noise included)."""
    trace, _, _ = closed_loop("rest", 60.0, damping, midpoint_passes=1)
    p = trace["tracker_m"]
    return float(np.sqrt(np.mean(np.sum((p - p.mean(axis=0)) ** 2, axis=1))))


def test_at_rest_with_noise_and_quantisation_the_damping_adds_no_limit_cycle():
    """60 s at rest (both runs at once, one per core): the reflector moves no more with damping
    than without."""
    with process_pool() as pool:
        without, damped = pool.map(rest_rms_m, (None, PARAMS))
    assert damped <= without * 1.05
