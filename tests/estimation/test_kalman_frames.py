"""The compiled recursion of the Kalman estimator: its equations against filterpy and numerical
derivatives, and the compiled loop against the same functions run as Python."""

import math

import numpy as np
import pytest
from filterpy.kalman import ExtendedKalmanFilter

from flexsag.estimation import kalman_frames as F
from flexsag.estimation.interface import Estimates
from flexsag.estimation.kalman import KalmanEstimator, frame_constants
from flexsag.sensors.faults import imu_outage
from flexsag.sensors.recording import load
from tests.conftest import DATASETS
from tests.estimation.test_complementary import damaged


def test_error_update_is_the_covariance_of_the_errors_it_propagates():
    """``error_update`` against the errors themselves: 200 000 draws of the coefficients' errors
    and the biases from a covariance, put through one update of link 2 with a gain set without
    the bias (e <- e + gain (-h . e_2 + g_b . beta + noise)); their sample covariance matches
    the propagated one within its sampling error."""
    rng = np.random.default_rng(7)
    n, m = 3, 6
    row, size = m + 2, 3 * (m + 2)
    root = rng.normal(size=(size, size)) * 1e-4
    cov = root @ root.T
    gain, h = rng.normal(size=n * m) * 0.3, rng.normal(size=m)
    theta, r = 0.7, 2e-9
    draws = rng.multivariate_normal(np.zeros(size), cov, size=200_000)
    noise = rng.normal(scale=math.sqrt(r), size=len(draws))
    i = 1
    measured = (-draws[:, i * row:i * row + m] @ h + draws[:, i * row + m] * math.cos(theta)
                - draws[:, i * row + m + 1] * math.sin(theta) + noise)
    coefficients = np.concatenate([np.arange(k * row, k * row + m) for k in range(n)])
    after = draws.copy()
    after[:, coefficients] += measured[:, None] * gain[None, :]
    propagated = cov.copy()
    F.error_update(propagated, gain, i, h, math.cos(theta), math.sin(theta), r)
    scale = np.sqrt(np.outer(np.diag(propagated), np.diag(propagated)))
    np.testing.assert_allclose(np.cov(after.T) / scale, propagated / scale, atol=0.02)


def test_one_step_equals_filterpy_ekf(paper_exp):
    """Predict with the gyro as control input, update with the 2-vector specific force: the same
    numbers through filterpy's ExtendedKalmanFilter."""
    est = KalmanEstimator(paper_exp.robot)
    g = paper_exp.robot.gravity_m_s2
    c = frame_constants(est.params, g, 1.0 / paper_exp.robot.imus[0].rate_hz)
    dt, omega, r = 5e-4, 0.03, 0.004
    theta, bias, P = 0.4, 1e-4, np.array([[2e-4, -3e-7], [-3e-7, 1e-8]])
    link = np.zeros(F.LINK_COLUMNS)
    link[[F.THETA, F.BIAS, F.P_TT, F.P_TB, F.P_BB]] = theta, bias, P[0, 0], P[0, 1], P[1, 1]
    fx, fy = g * math.sin(0.41) + 0.02, g * math.cos(0.41) - 0.01
    F.predict(link, c, dt, omega, 0.0)
    hx, hy = F.specific_force_model(link[F.THETA], g)
    jx, jy = F.specific_force_jacobian(link[F.THETA], g)
    assert F.accelerometer_update(link, c, fx - hx, fy - hy, jx, jy, r, True)

    p = est.params
    ekf = ExtendedKalmanFilter(dim_x=2, dim_z=2, dim_u=1)
    ekf.x = np.array([[theta], [bias]])
    ekf.P = P.copy()
    ekf.F = np.array([[1.0, -dt], [0.0, 1.0]])
    ekf.B = np.array([[dt], [0.0]])
    ekf.Q = np.diag([p.gyro_arw_rad_sqrt_s**2 * dt, p.gyro_bias_rw_rad_s_sqrt_s**2 * dt])
    ekf.R = r * np.eye(2)
    ekf.predict(u=np.array([[omega]]))
    ekf.update(np.array([[fx], [fy]]),
               HJacobian=lambda x: np.array([[*F.specific_force_jacobian(x[0, 0], g)], [0.0, 0.0]]).T,
               Hx=lambda x: np.array([[v] for v in F.specific_force_model(x[0, 0], g)]))
    np.testing.assert_allclose(link[[F.THETA, F.BIAS]], ekf.x.ravel(), rtol=1e-10, atol=1e-15)
    np.testing.assert_allclose(link[[F.P_TT, F.P_TB, F.P_BB]], [ekf.P[0, 0], ekf.P[0, 1], ekf.P[1, 1]],
                               rtol=1e-8, atol=1e-18)


@pytest.mark.parametrize("theta", [-2.5, -0.3, 0.0, 0.7, 3.0])
def test_specific_force_jacobian_matches_numerical(theta):
    g, h = 9.81, 1e-6
    plus, minus = F.specific_force_model(theta + h, g), F.specific_force_model(theta - h, g)
    numerical = [(a - b) / (2 * h) for a, b in zip(plus, minus, strict=True)]
    np.testing.assert_allclose(F.specific_force_jacobian(theta, g), numerical, rtol=0, atol=1e-8)


def test_coasting_holds_the_bending_rate_and_charges_what_it_misses(paper_exp):
    """``coast``: theta follows the encoders plus the held bending rate, fading over
    ``coast_hold_s``; ``coast_variance`` is (rate omega t^2 / 2)^2 within the hold (omega^2 the
    rate power over the ringing power), plus (rate (t - hold))^2 past it, capped at twice the
    ringing power, and zero where nothing rings; P_tt and the coasting variance grow by it."""
    est = KalmanEstimator(paper_exp.robot)
    c = frame_constants(est.params, paper_exp.robot.gravity_m_s2, 5e-4)
    hold = est.params.coast_hold_s
    link = np.zeros(F.LINK_COLUMNS)
    ring2, rate2 = 4e-6, 4e-6 * (2 * math.pi * 2.0) ** 2  # 2 mrad ringing at 2 Hz
    link[[F.RING_POWER, F.RATE_POWER, F.RATE_DYN, F.P_TT]] = ring2, rate2, 0.02, 1e-8
    for t, expected in [(0.01, rate2 * rate2 / ring2 * 0.01**4 / 4),
                        (0.03, rate2 * (rate2 / ring2 * 0.03**4 / 4 + (0.03 - hold) ** 2)),
                        (10.0, 2 * ring2)]:
        assert F.coast_variance(link, c, t) == pytest.approx(expected, rel=1e-12)
    quiet = link.copy()
    quiet[F.RING_POWER] = 0.0
    assert F.coast_variance(quiet, c, 0.1) == 0.0
    dt = 5e-4
    F.coast(link, c, dt, 0.1, True)
    F.coast(link, c, dt, 0.1, True)
    turned = 0.1 * 2 * dt + 0.02 * dt * (math.exp(-dt / hold) + math.exp(-2 * dt / hold))
    assert link[F.THETA] == pytest.approx(turned, rel=1e-12) and link[F.COAST_S] == 2 * dt
    assert link[F.P_TT] - 1e-8 == pytest.approx(F.coast_variance(link, c, 2 * dt), rel=1e-9)
    assert link[F.COAST_VAR] == pytest.approx(link[F.P_TT] - 1e-8, rel=1e-9)



def bridge_samples(step_rad: float, amplitude_rad: float, n: int, dt: float = 5e-4) -> np.ndarray:
    """The bridge's buffer (4, n) for theta - Q_i over a window before and one after a 0.5 s
    outage: a 1.94 Hz ringing damped at 1 %, continuous across the outage, 20 urad white noise,
    and the coasting error ``step_rad`` after it."""
    rng = np.random.default_rng(3)
    t_pre = np.arange(n) * dt
    t_post = t_pre + n * dt + 0.5
    w = 2 * math.pi * 1.94

    def ringing(t):
        s = t - t_post[0]
        return amplitude_rad * np.exp(-0.01 * w * s) * np.cos(w * s + 0.7)

    noise = 2e-5 * rng.standard_normal((2, n))
    return np.array([t_pre, 0.3 + ringing(t_pre) + noise[0],
                     t_post, 0.3 + step_rad + ringing(t_post) + noise[1]])


@pytest.mark.parametrize("guess", [0.9, 1.0, 1.1])
def test_the_bridge_measures_a_step_through_a_ringing_it_only_knows_roughly(paper_exp, guess):
    """``bridge_offset``: a 2 mrad coasting error under 3.5 mrad (0.2 deg) of ringing, searched
    from a frequency 10 % off; the step within 4 of its reported sigma, the sigma below 20 urad;
    without ringing the offsets alone (frequency 0) give the same."""
    est = KalmanEstimator(paper_exp.robot)
    c = frame_constants(est.params, paper_exp.robot.gravity_m_s2, 5e-4)
    delta, var = F.bridge_offset(bridge_samples(2e-3, 3.5e-3, 1000), 1.94 * guess, c)
    assert abs(delta - 2e-3) < 4 * math.sqrt(var) and math.sqrt(var) < 2e-5
    delta, var = F.bridge_offset(bridge_samples(2e-3, 0.0, 1000), 0.0, c)
    assert abs(delta - 2e-3) < 4 * math.sqrt(var) and math.sqrt(var) < 2e-5


@pytest.mark.parametrize("step_rad, bridged", [(2e-3, True), (20e-3, False)])
def test_the_bridge_takes_out_only_a_step_its_coast_explains(paper_exp, step_rad, bridged):
    """``resolve_bridge`` after a coast of 1 mrad sigma: a 2 mrad step is taken out of theta and
    its measured variance replaces the coast's; a 20 mrad one fails the chi-square test, theta is
    left alone and the coast's variance goes back to P_tt for the accelerometer."""
    est = KalmanEstimator(paper_exp.robot)
    c = frame_constants(est.params, paper_exp.robot.gravity_m_s2, 5e-4)
    link, count = np.zeros(F.LINK_COLUMNS), np.zeros(F.COUNTS, np.int64)
    link[[F.THETA, F.P_TT, F.COAST_VAR, F.BRIDGE, F.BRIDGE_HZ]] = 0.5, 1e-8, 1e-6, F.COLLECTING, 1.94
    buf = bridge_samples(step_rad, 3.5e-3, 1000)
    F.resolve_bridge(link, buf, count, c)
    delta, var = F.bridge_offset(buf, 1.94, c)
    if bridged:
        assert link[F.THETA] == 0.5 - delta and link[F.COAST_VAR] == var
        assert link[F.P_TT] == pytest.approx(1e-8 + var, rel=1e-12)
        assert link[F.BRIDGE] == F.RESUMING and count[F.BRIDGED] == 1 and count[F.UNBRIDGED] == 0
    else:
        assert link[F.THETA] == 0.5 and link[F.P_TT] == 1e-8 + 1e-6
        assert link[F.BRIDGE] == F.IDLE and count[F.UNBRIDGED] == 1 and count[F.BRIDGED] == 0


@pytest.mark.parametrize("case", ["start-up", "outage"])
def test_compiled_loop_equals_its_python_source(paper_exp, monkeypatch, case):
    """The machine code and the Python it was compiled from give the same numbers on damaged
    frames (NaN, invalid, zero force): through start-up, gating, block closes and smoothing;
    and through an IMU outage at rest on a ringing arm, bridged although 5 % of the samples
    after it are lost too."""
    if case == "start-up":
        recording, fb = paper_exp, damaged(paper_exp.frame_batch().slice(0, 3000))
    else:
        recording = load(DATASETS / "paper-sim-1s")
        fb = damaged(imu_outage(recording.frame_batch().slice(4000, 9000), 2, 3.6, 3.8))
    est = KalmanEstimator(recording.robot)
    compiled = est.run(fb, smooth=True)
    assert est.diagnostics["bridged_outages"].sum() == (case == "outage")
    compiled_functions = [name for name, value in vars(F).items()
                          if getattr(getattr(value, "py_func", None), "__module__", None) == F.__name__]
    for name in compiled_functions:
        monkeypatch.setattr(F, name, getattr(F, name).py_func)
    python = KalmanEstimator(recording.robot).run(fb, smooth=True)
    for field in ("inclination", "deflection", "deflection_std"):
        np.testing.assert_allclose(getattr(compiled, field), getattr(python, field), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(compiled.valid, python.valid)


def test_state_crosses_from_run_to_update_and_back(paper_exp):
    """A batch run, its state handed to a streaming estimator, then a batch again: the numbers
    of one run over all of it (damaged frames included)."""
    fb = damaged(paper_exp.frame_batch().slice(0, 6000))
    whole = KalmanEstimator(paper_exp.robot).run(fb)
    first = KalmanEstimator(paper_exp.robot)
    head = first.run(fb.slice(0, 2500))
    streaming = KalmanEstimator(paper_exp.robot)
    streaming.state = first.state
    middle = Estimates.stack([streaming.update(fb.frame(k)) for k in range(2500, 4000)])
    last = KalmanEstimator(paper_exp.robot)
    last.state = streaming.state
    tail = last.run(fb.slice(4000))
    joined = Estimates.concatenate([head, middle, tail])
    for field in ("inclination", "deflection", "deflection_std"):
        np.testing.assert_allclose(getattr(joined, field), getattr(whole, field), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(joined.valid, whole.valid)
