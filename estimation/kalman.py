"""Kalman-filter estimator: gyro bias online, static deflection with its own 1-sigma.

Two stages per link i (IMU i on link i), run for every frame:

1. Inclination EKF, state [theta_i, b_i]: absolute inclination at the IMU [rad] and gyro bias
   [rad/s]. Predict with the gyro as the process input, theta <- theta + (omega - b) dt, b a
   random walk (STIM300 bias instability); without a usable gyro sample the encoders carry
   theta, plus the link's last dynamic rate fading out, and theta's variance grows by the
   bending they miss (``kalman_frames.coast``). Update with the accelerometer's in-plane
   specific force after joint-induced acceleration compensation (eqs 7-11), a 2-vector measured
   where the noise enters: h(theta) = g [sin theta, cos theta]. Its noise is the white noise of the
   datasheet plus what the model leaves out: a fraction of the compensated joint-induced
   acceleration (coloured, ``colored_time_s``) and the innovations' measured excess power
   (vibration; ``ringing_correlation_s``). Innovations outside a chi-square gate (2 dof) are not
   used and are counted.
   With H = g [cos theta, -sin theta]' the update reduces exactly to a scalar one along
   v = [cos theta, -sin theta]; the component across v only enters the gate.
2. Static deflection: S_i = theta_i - (q_1 + .. + q_i) at the static equilibrium is, for small
   deflections, linear in the gravity moments of the pose, so S_i = a_i . phi(q) with features
   phi = [cos Q_1 .. cos Q_n, sin Q_1 .. sin Q_n] (Q_k = q_1 + .. + q_k). ``estimation.statics``
   gives the prior mean of a_i from the robot's mechanics (zero without them); a linear Kalman
   filter refines a_i (a slow random walk) from theta_i (stage 1) - Q_i while the joints rest,
   every link's a_i in one state: what the pose model leaves out drifts per deflection
   dq_j = S_j - S_{j-1} with the pose, so S_i = dq_1 + .. + dq_i shares its drift with the
   links before it (``kalman_frames.walk``), and a measurement on one link corrects the others'
   share;
   averaged over ``static_average_s``, with the ringing as coloured noise of the power the
   residual shows around its slow mean. theta_i - Q_i is not taken in while theta's coasting
   error (from a gap in the gyro) that the accelerometer has not yet corrected exceeds a
   window's noise: that error is common to every window after the gap, no average removes it.
   Meanwhile the accelerometer's own inclination less Q_i is taken in, with its noise, the
   unmodelled accelerations and the ringing as its variance: of the three ways through a long
   IMU outage (the coasted theta taken in, theta waited for alone, the accelerometer meanwhile)
   the last leaves the least error (``test_a_long_imu_outage_while_moving_or_ringing_is_recovered``).
   An outage at rest is bridged instead (``kalman_frames.bridge_offset``): with the joints at
   rest S_i did not change, so theta_i - Q_i after the outage less its value before is theta's
   coasting error, once the ringing, one damped mode continuous through the outage, is fitted
   out of the windows on both sides. That error is taken out of theta when the coast's variance
   explains it (chi-square, 1 dof), and the accelerometer meanwhile leaves theta's coasting
   variance alone, so its updates do not pull theta onto the ringing.
   A block over which the encoders moved (a compensation controller slewing the joints while the
   reference rests) is not used. In motion the dynamic
   deflection dominates theta_i - Q_i and the pose model alone carries S: it does not lag
   behind a move, and what is learned at one pose carries to the next. An accelerometer bias
   shifts theta_i by a function of cos/sin of the link's own angle, so it is absorbed in a_i and
   stays indistinguishable from deflection. The gain is set without it; the 1-sigma is that of
   the actual error, the bias' turn-on spread included (``kalman_frames.error_update``): all of
   it at the poses measured, less at a pose not yet measured, to which the coefficients carry
   only the part of the bias that the poses measured share with it.

Output dq_i = S_i - S_{i-1} (eq 4 at the static equilibrium) with deflection_std from the actual
error covariance of a_i - a_{i-1} at the pose.

Why this form: filterpy's ``KalmanFilter`` implements exactly these predict/update equations
(the tests check one step against it), but its general matrix code costs tens of microseconds
per predict and update per link, and ``run`` must keep pace with VQF's ``updateBatch``; the
closed-form 2x2 algebra above is one compiled loop (``estimation.kalman_frames``, numba) that
``update`` and ``run`` share (``benchmarks/scripts/speed_estimator.py`` times both against VQF).
A UKF gains nothing here: the measurement is smooth and the EKF's linearisation error at
1e-3 rad is ~1e-7 rad.
``run(..., smooth=True)`` adds a Rauch-Tung-Striebel backward pass over the static stage's
blocks (the random walk's transition is the identity and has no control input, so the pass is
the textbook one; the tests check it against filterpy's ``rts_smoother``); its 1-sigma is the
filter model's with the bias' whole floor on each IMU, as once the record's poses are measured
(the backward pass of ``error_update``'s analysis is not done). Stage 1 is not
smoothed: its control input (the gyro) is what filterpy's smoother would drop, and the static
deflection, not the inclination, is the output that matters.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from scipy.stats import chi2

from flexsag.estimation import kalman_frames as F
from flexsag.estimation.interface import Estimate, Estimates, Estimator, Frame, FrameBatch, check_links
from flexsag.estimation.link_signals import geometry
from flexsag.estimation.robot import RobotModel
from flexsag.estimation.statics import sag_matrix, sag_relative_sigma
from flexsag.estimation.tuning import ImuNoise, LinkModel

THETA_INITIAL_VAR = 1.0
"""Variance of theta when a link starts or restarts [rad^2]: its first accelerometer sample sets
it, and nothing the gate could rule out is ruled out."""
DOWNWEIGHTED = 100.0
"""An accelerometer sample whose noise variance is this many times the white noise' (weight
below 1 %) counts as down-weighted in the diagnostics."""


@dataclass(frozen=True)
class KalmanParams(LinkModel, ImuNoise):
    """Tuning of the Kalman estimator: the IMU's noise and the link model it shares with the
    smoother (``estimation.tuning``), and its own."""

    disturbance_time_s: float = 0.05
    """Averaging time of the accelerometer innovations' excess power, the estimate of the
    unmodelled accelerations (vibration, compensation error) [s]."""
    ringing_mean_s: float = 2.0
    """Time constant of the slow mean of the static residual (accelerometer inclination - Q -
    pose model) [s]: what varies around it is ringing and dynamic deflection."""
    ringing_correlation_s: float = 0.02
    """Correlation time of the ringing in the static residual [s]: its samples weigh 2 tau / T_s
    times less than their variance alone says (a mean over T of a mode at f errs by about
    A / (pi f T), not A / sqrt(2 T / T_s))."""
    ringing_power_s: float = 1.0
    """Averaging time of the residual's squared deviation from its slow mean, the envelope of
    the ringing that weights the static measurement [s] (longer than a period of the first
    mode, so the weight does not follow the ringing's phase)."""
    colored_time_s: float = 0.2
    """Correlation time of the unmodelled accelerations and of the dynamic deflection [s]: a
    white-noise filter must weight such samples 2 tau / T_s times less than their variance
    alone says (after a fast move the compensated accelerometer inclination stays off by far more
    than the gyro's drift for seconds)."""
    coast_rad_sqrt_s: float = 0.0
    """A random walk of theta while the gyro sample is invalid and the encoders carry it, beyond
    the bending they miss (``kalman_frames.coast_variance``) [rad/sqrt(s)]; 0: that alone. (A
    walk of the smoother's size opens theta per lost sample as if the gyro were lost for good.)"""
    gate_probability: float = 0.9999
    """Chi-square gate on each accelerometer innovation (2 dof)."""
    static_initial_rad: float = 0.02
    """Prior 1-sigma of each static-deflection coefficient beyond the mechanics [rad], for a robot
    description without a calibration: all of the sag without mechanics; with them, what the
    description may have wrong beyond its sag error, the IMUs' mounts (a tenth of a degree or
    more) first."""
    static_residual_rad: float = 2e-4
    """The same for a calibrated description (``RobotModel.calibration``: ``flexsag calibrate``'s,
    or the rig as it is) [rad], per coefficient of each deflection dq_j, S_i's prior the sum of
    links 1 .. i's as the walk's is (``kalman_frames.walk``): what the small-deflection model
    leaves out at a pose it has not seen, its second-order terms (0.1-0.6 mrad RMS in S over the
    shipped rig's joint ranges, 0.06-0.4 beyond what the features absorb). The accelerometer
    bias, which the coefficients absorb at the poses they are measured at, is not among them: the
    1-sigma carries it (``kalman_frames.error_update``). Looser, the coefficients that the poses
    before a fast move leave open follow the ringing's first windows after it, and the 1-sigma
    says degrees where the estimate is hundredths of a degree off."""
    static_pose_rad_sqrt_s: float = 1e-4
    """Drift density of each deflection's static coefficients per unit joint speed [rad/sqrt(s)
    per rad/s] (``kalman_frames.walk``: S_i sums the drifts of links 1 .. i): what the pose
    model leaves out changes with the pose. Here that is its second-order terms alone, since the
    mechanics' error at a pose not yet seen is in the coefficients' prior
    (``static_model_error``). One joint's 90 deg move in 1 s opens each deflection by about
    0.32 mrad (18 mdeg), S_3 by 0.55 mrad; over the shipped recordings' moves the rig's
    second-order terms change by up to 11 mdeg per deflection and 8-25 mdeg in S_3
    (``statics.static_shape``, order 2 against order 1;
    ``test_the_pose_walk_covers_the_second_order_change_of_the_shipped_moves``). Twice as loose,
    and each S walking on its own, the 1-sigma after ``fast-joint3``'s move was twice the error.
    (The smoother's walk of the same name also carries the mechanics' error.)"""
    static_rw_rad_sqrt_s: float = 1e-6
    """Drift density of the static coefficients at rest (creep, temperature) [rad/sqrt(s)]."""
    static_block_s: float = 0.01
    """Block of the static stage: its random walk and output variance advance once per block [s]."""
    static_average_s: float = 0.5
    """The static stage's measurement is averaged over this window, one update per window [s].
    About one period of the loaded arm's first mode, so that the ringing averages out instead of
    entering the pose model as a signal: in closed loop the joints ring in step with the links
    (the compensation follows the estimate), and a pose model updated every block is fitted to
    that ringing and errs by degrees in the next move (with this window and the encoder rest check
    of ``_close_block``, by millidegrees)."""
    dynamic_rest_rad: float = 1e-4
    """1-sigma of what moves the link at rest beyond the accelerometer's white noise [rad]."""

    POSITIVE: ClassVar[tuple[str, ...]] = ImuNoise.POSITIVE + (
        "static_initial_rad", "ringing_mean_s", "ringing_power_s", "coast_hold_s", "static_block_s",
        "static_average_s", "gap_s", "jump_rad")

    def __post_init__(self) -> None:
        super().__post_init__()
        if not 0.0 < self.gate_probability < 1.0:
            raise ValueError(f"gate_probability: expected in (0, 1), got {self.gate_probability!r}")


@dataclass(frozen=True)
class KalmanState:
    """Snapshot: last time stamp; per link (arrays over links) the started flag, the time since
    it started, theta, gyro bias, the 2x2 covariance as [P_tt, P_tb, P_bb] (n, 3), the static
    residual's slow mean and ringing power, the accelerometer disturbance power; the static
    coefficients (n, 2n), their joint covariance (2n^2, 2n^2; ``kalman_frames``), the last S and
    the variance of the deflection; per link the
    dynamic rate at the last gyro sample, its mean square, the time coasted and theta's coasting
    variance not yet corrected, the outage bridge's phase, samples held, ring head, samples after
    the outage and frequency searched about [Hz] (``kalman_frames.track_bridge``); the open block's
    start time, its speed^2 dt integral, the open window's start time, the time before which the
    estimates are invalid after a break in the stream, the encoder angles at the window's start,
    the last frame's encoder angles, and per link the window's sums [sum w, sum w e,
    sum w phi] (n, 2 + 2n); the bridge's samples (n, 4, N)."""

    t_prev: float
    started: np.ndarray
    running_s: np.ndarray
    theta: np.ndarray
    bias: np.ndarray
    P: np.ndarray
    ringing_mean: np.ndarray
    ringing_power: np.ndarray
    disturbance2: np.ndarray
    coef: np.ndarray
    coef_cov: np.ndarray
    error_cov: np.ndarray
    static: np.ndarray
    deflection_var: np.ndarray
    dynamic_rate: np.ndarray
    dynamic_rate_power: np.ndarray
    coast_s: np.ndarray
    coast_var: np.ndarray
    bridge_phase: np.ndarray
    bridge_samples: np.ndarray
    bridge_head: np.ndarray
    bridge_post: np.ndarray
    bridge_hz: np.ndarray
    block_t0: float
    block_speed2_dt: float
    window_t0: float
    valid_from: float
    window_q0: np.ndarray
    q_prev: np.ndarray
    block_sums: np.ndarray
    bridge: np.ndarray


_LINK_FIELDS = {"started": F.STARTED, "running_s": F.RUNNING_S, "theta": F.THETA, "bias": F.BIAS,
                "ringing_mean": F.RING_MEAN, "ringing_power": F.RING_POWER,
                "disturbance2": F.DIST2, "static": F.STATIC, "deflection_var": F.DEFLECTION_VAR,
                "dynamic_rate": F.RATE_DYN, "dynamic_rate_power": F.RATE_POWER, "coast_s": F.COAST_S,
                "coast_var": F.COAST_VAR, "bridge_phase": F.BRIDGE, "bridge_samples": F.BRIDGE_SAMPLES,
                "bridge_head": F.BRIDGE_HEAD, "bridge_post": F.BRIDGE_POST, "bridge_hz": F.BRIDGE_HZ}
"""KalmanState fields that are one column of the per-link state rows (``kalman_frames``)."""
_P_COLUMNS = [F.P_TT, F.P_TB, F.P_BB]
_CLOCK_FIELDS = {"t_prev": F.T_PREV, "block_t0": F.BLOCK_T0, "block_speed2_dt": F.BLOCK_SPEED2_DT,
                 "window_t0": F.WINDOW_T0, "valid_from": F.VALID_FROM}
_ARRAY_FIELDS = {"coef": "_coef", "coef_cov": "_coef_cov", "error_cov": "_error_cov",
                 "window_q0": "_window_q0",
                 "q_prev": "_q_prev", "block_sums": "_sums", "bridge": "_bridge"}
"""KalmanState fields held as arrays of their own, by attribute."""


class KalmanEstimator(Estimator):
    """Inclination EKF with gyro bias, then the pose-model static stage (module docstring); the
    per-frame recursion is compiled (``estimation.kalman_frames``), one loop for ``update`` and
    ``run``."""

    name = "kalman"
    Params = KalmanParams
    provides_std = True

    def __init__(self, robot: RobotModel, params: KalmanParams | None = None) -> None:
        params = params or KalmanParams()
        super().__init__(robot, params)
        self.n = robot.n_links
        ts = params.sample_period_s or 1.0 / robot.imus[0].rate_hz
        if not (ts > 0 and math.isfinite(ts)):
            raise ValueError(f"sample_period_s: expected a positive period, got {ts!r}")
        self._constants = frame_constants(params, robot.gravity_m_s2, ts)
        self._geometry = geometry(robot, params.compensate)
        self._coef_prior, self._coef_prior_cov = static_prior(robot, params)
        self._bias_var = (params.acc_bias_m_s2 / robot.gravity_m_s2) ** 2
        self._counts = np.zeros((self.n, F.COUNTS), np.int64)
        self._bridge_size = max(2, round(params.static_average_s / ts))
        self._rejected = 0
        self._no_history = self._history(np.zeros(0))
        self.reset()
        self._warm_up()

    def _warm_up(self) -> None:
        """The compiled loop over zero frames: its machine code is compiled or loaded from
        numba's cache here, not in the first control period (0.2 s from the cache)."""
        n = self.n
        empty, readings = np.empty((0, n)), np.empty((0, n, 3))
        self._frames(np.empty(0), np.empty((0, n), bool), empty, empty, empty, readings, readings,
                     np.empty((3, 0, n)), np.empty((0, n), bool))

    # -- state -------------------------------------------------------------------------------

    def reset(self) -> None:
        n = self.n
        self._links = np.zeros((n, F.LINK_COLUMNS))
        self._links[:, F.P_TT] = THETA_INITIAL_VAR
        self._links[:, F.P_BB] = self.params.gyro_bias_initial_rad_s**2
        self._clock = np.array([-math.inf, -math.inf, 0.0, -math.inf, -math.inf])
        self._coef = self._coef_prior.copy()
        self._coef_cov = self._coef_prior_cov.copy()
        self._error_cov = error_prior(self._coef_prior_cov, n, self._bias_var)
        self._window_q0 = np.zeros(n)
        self._q_prev = np.zeros(n)
        self._sums = np.zeros((n, 2 + 2 * n))
        self._bridge = np.zeros((n, 4, self._bridge_size))

    @property
    def state(self) -> KalmanState:
        values = {name: self._links[:, col].copy() for name, col in _LINK_FIELDS.items()}
        values["started"] = values["started"] != 0.0
        values["P"] = self._links[:, _P_COLUMNS]
        values |= {name: float(self._clock[k]) for name, k in _CLOCK_FIELDS.items()}
        values |= {name: getattr(self, attr).copy() for name, attr in _ARRAY_FIELDS.items()}
        return KalmanState(**values)

    @state.setter
    def state(self, value: KalmanState) -> None:
        if not isinstance(value, KalmanState):
            raise TypeError(f"state: expected KalmanState, got {type(value).__name__}")
        current = self.state
        for name in KalmanState.__annotations__:
            expected, got = np.shape(getattr(current, name)), np.shape(getattr(value, name))
            if got != expected:
                raise ValueError(f"state.{name}: expected shape {expected}, got {got}")
        links = np.empty_like(self._links)
        for name, col in _LINK_FIELDS.items():
            links[:, col] = np.asarray(getattr(value, name), float)
        links[:, _P_COLUMNS] = np.asarray(value.P, float)
        self._links = links
        self._clock = np.array([float(getattr(value, name)) for name in _CLOCK_FIELDS])
        for name, attr in _ARRAY_FIELDS.items():
            setattr(self, attr, np.array(getattr(value, name), float))

    @property
    def diagnostics(self) -> dict[str, Any]:
        """Read-only counters per link: ``invalid_samples`` (status, NaN, zero force: the
        accelerometer not used), ``gated_samples`` (innovation outside the chi-square gate),
        ``downweighted_samples`` (used, but with the measured disturbance at least
        ``DOWNWEIGHTED`` times the white noise: a knock's samples after the first, ringing);
        ``bridged_outages`` and ``unbridged_outages`` (gyro outages at rest whose coasting error
        the ringing's continuity measured, or could not, ``kalman_frames.bridge_offset``);
        ``rejected_frames`` (non-increasing time); and the current ``gyro_bias_rad_s``."""
        return {"invalid_samples": self._counts[:, F.INVALID].copy(),
                "gated_samples": self._counts[:, F.GATED].copy(),
                "downweighted_samples": self._counts[:, F.DOWNWEIGHTED_COUNT].copy(),
                "bridged_outages": self._counts[:, F.BRIDGED].copy(),
                "unbridged_outages": self._counts[:, F.UNBRIDGED].copy(),
                "rejected_frames": self._rejected, "gyro_bias_rad_s": self._links[:, F.BIAS].copy()}

    # -- frames ------------------------------------------------------------------------------

    def _frames(self, t, ok, q, qd, qdd, gyro, acc, values, valid, history=None) -> int:
        """The compiled recursion over C-contiguous frames (T,) / (T, n) / (T, n, 3) into
        ``values`` (3, T, n: inclination, deflection, 1-sigma) and ``valid`` (T, n); with a
        ``history`` (``_history``), the static blocks are recorded into it. Returns the number
        of blocks recorded."""
        record = history is not None
        return F.frames(t, ok, q, qd, qdd, gyro, acc, self._geometry, self._links, self._coef,
                        self._coef_cov, self._error_cov, self._sums, self._clock, self._window_q0,
                        self._q_prev, self._counts, self._bridge, self._constants, values, valid, record,
                        *(history if record else self._no_history))

    def _history(self, t: np.ndarray) -> tuple[np.ndarray, ...]:
        """Room for the static blocks' record over frames ``t``: coefficients, covariances and
        predicted covariances per block, each frame's block index and pose features."""
        n, m = self.n, 2 * self.n
        size = n * m
        blocks = int(min(t.size, (t[-1] - t[0]) / self.params.static_block_s + 2)) if t.size else 0
        return (np.empty((blocks, n, m)), np.empty((blocks, size, size)),
                np.empty((blocks, size, size)), np.empty(t.size, np.int64), np.empty((t.size, m)))

    def update(self, frame: Frame) -> Estimate:
        """Process one frame (streaming, causal)."""
        check_links(frame.q.size, self.n)
        values, valid = np.empty((3, 1, self.n)), np.zeros((1, self.n), bool)
        if not frame.t > self._clock[F.T_PREV]:
            self._rejected += 1
            F.output(self._links, valid[0], values, valid, 0, False)
        else:
            self._frames(np.array([frame.t]), *(np.ascontiguousarray(x)[None] for x in (
                frame.valid, frame.q, frame.qd, frame.qdd, frame.gyro, frame.acc)), values, valid)
        incl, deflection, std = values[:, 0]
        return Estimate(frame.t, incl, deflection, std, valid[0])

    @property
    def last_time_s(self) -> float:
        return float(self._clock[F.T_PREV])

    def _run(self, fb: FrameBatch, smooth: bool = False) -> Estimates:
        """Forward filter (``Estimator.run``; equals repeated ``update`` from the current state);
        ``smooth=True`` replaces the static deflection and its 1-sigma by the backward pass over
        the static blocks (``smooth_static``; acausal)."""
        T = len(fb.t)
        values, valid = np.empty((3, T, self.n)), np.empty((T, self.n), bool)
        history = self._history(fb.t) if smooth else None
        # contiguous like update's frames, so that one specialisation of the loop serves both
        arrays = (np.ascontiguousarray(x) for x in (fb.t, fb.valid, fb.q, fb.qd, fb.qdd, fb.gyro, fb.acc))
        blocks = self._frames(*arrays, values, valid, history)
        incl, deflection, std = values
        if smooth and blocks:
            deflection, std = smooth_static(*(h[:blocks] for h in history[:3]), *history[3:],
                                            self._bias_var)
        return Estimates(fb.t, incl, deflection, std, valid)


def frame_constants(params: KalmanParams, g_m_s2: float, sample_period_s: float) -> np.ndarray:
    """The constants the compiled recursion reads, in ``kalman_frames.CONSTANT_NAMES`` order: the
    white accelerometer variance per sample, the coloured-noise factors 2 tau / T_s, the gate and
    the squared noise densities."""
    p = params
    values = {
        "g": g_m_s2, "acc_var": p.acc_vrw_m_s_sqrt_s**2 / sample_period_s,
        "colored": 2.0 * p.colored_time_s / sample_period_s,
        "ringing_colored": 2.0 * p.ringing_correlation_s / sample_period_s,
        "gate": float(chi2.ppf(p.gate_probability, 2)),
        "arw2": p.gyro_arw_rad_sqrt_s**2, "bias_rw2": p.gyro_bias_rw_rad_s_sqrt_s**2,
        "coast2": p.coast_rad_sqrt_s**2, "coast_hold_s": p.coast_hold_s,
        "compensation_error": p.compensation_error,
        "disturbance_time_s": p.disturbance_time_s, "ringing_mean_s": p.ringing_mean_s,
        "ringing_power_s": p.ringing_power_s, "dynamic_rest2": p.dynamic_rest_rad**2,
        "static_rw2": p.static_rw_rad_sqrt_s**2, "static_pose2": p.static_pose_rad_sqrt_s**2,
        "static_rest_speed_rad_s": p.static_rest_speed_rad_s, "static_block_s": p.static_block_s,
        "static_average_s": p.static_average_s, "downweighted": DOWNWEIGHTED,
        "gap_s": p.gap_s, "jump_rad": p.jump_rad, "theta_initial_var": THETA_INITIAL_VAR,
        "bridge_gate": float(chi2.ppf(p.gate_probability, 1)),
    }
    return np.array([values[name] for name in F.CONSTANT_NAMES])


def static_prior(robot: RobotModel, params: KalmanParams) -> tuple[np.ndarray, np.ndarray]:
    """Prior mean (n, 2n) and joint covariance (2n^2, 2n^2) of the static coefficients a_i on
    phi = [cos Q, sin Q]: the closed-form sag of
    ``estimation.statics`` with the relative error its description states
    (``statics.sag_relative_sigma``) when the robot has mechanics; beyond it
    ``static_initial_rad`` on every coefficient, the links uncorrelated, or for a calibrated
    description with mechanics ``static_residual_rad`` per deflection, S_i's the sum of links
    1 .. i's (``kalman_frames.walk``)."""
    n, m = robot.n_links, 2 * robot.n_links
    mean = np.zeros((n, m))
    var = np.full((n, m), params.static_initial_rad**2)
    chain = 0.0
    if robot.mechanics is not None:
        A = sag_matrix(robot)
        mean[:, :n] = A
        if robot.calibration is not None:
            var[:] = 0.0
            chain = params.static_residual_rad**2
        var[:, :n] += (sag_relative_sigma(robot, params.static_model_error) * A) ** 2
    cov = np.diag(var.ravel())
    F.walk(cov, n, m, m, chain, 0.0)
    return mean, cov


def error_prior(coef_cov: np.ndarray, n: int, bias_var: float) -> np.ndarray:
    """The actual error covariance at the start (``kalman_frames.error_update``): the
    coefficients' prior ``coef_cov`` (n m, n m) and, uncorrelated with it, each IMU's
    accelerometer bias over g, ``bias_var`` [rad^2] on each of its two in-plane axes."""
    m = len(coef_cov) // n
    row = m + 2
    out = np.zeros((n * row, n * row))
    index = (np.arange(n)[:, None] * row + np.arange(m)).ravel()
    out[np.ix_(index, index)] = coef_cov
    for i in range(n):
        out[i * row + m, i * row + m] = out[i * row + m + 1, i * row + m + 1] = bias_var
    return out


def rts_random_walk(coef: np.ndarray, cov: np.ndarray,
                    predicted: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rauch-Tung-Striebel backward pass for a random walk (transition I): filtered means (B, m)
    and covariances (B, m, m) and the covariances before each update (B, m, m) ->
    smoothed means and covariances. C_k = P_k P_pred,k+1^-1,
    a_s,k = a_k + C_k (a_s,k+1 - a_k), P_s,k = P_k + C_k (P_s,k+1 - P_pred,k+1) C_k^T."""
    a_s, P_s = coef.copy(), cov.copy()
    for k in range(len(coef) - 2, -1, -1):
        C = np.linalg.solve(predicted[k + 1].T, cov[k].T).T
        a_s[k] = coef[k] + C @ (a_s[k + 1] - coef[k])
        P_s[k] = cov[k] + C @ (P_s[k + 1] - predicted[k + 1]) @ C.T
    return a_s, P_s


def smooth_static(coef: np.ndarray, cov: np.ndarray, predicted: np.ndarray, frame_block: np.ndarray,
                  phi: np.ndarray, floor_var: float) -> tuple[np.ndarray, np.ndarray]:
    """Smoothed deflection dq (T, n) and its 1-sigma from the static blocks' filtered history
    (coef (B, n, m), joint cov and predicted cov (B, n m, n m)), each frame's block index (T,)
    and its pose features phi (T, m): each frame takes the smoothed coefficients of the block it
    was averaged into (the open last block: the last closed one); the 1-sigma is the filter
    model's with the accelerometer bias' whole floor on each IMU."""
    blocks, n, m = coef.shape
    a_s, P_s = rts_random_walk(coef.reshape(blocks, n * m), cov, predicted)
    index = np.minimum(frame_block, blocks - 1)
    static = np.einsum("tm,tim->ti", phi, a_s.reshape(blocks, n, m)[index])
    var = np.einsum("tm,timk,tk->ti", phi, deflection_blocks(P_s, n, m)[index], phi)
    parent = np.concatenate([np.zeros((len(phi), 1)), static[:, :-1]], axis=1)
    floor = np.where(np.arange(n) > 0, 2.0, 1.0) * floor_var
    return static - parent, np.sqrt(var + floor)


def deflection_blocks(cov: np.ndarray, n: int, m: int) -> np.ndarray:
    """Covariances (B, n, m, m) of a_i - a_{i-1} (link 1: a_1) from joint ones (B, n m, n m)."""
    blocks = cov.reshape(len(cov), n, m, n, m)
    own = np.einsum("biaic->biac", blocks)
    out = own.copy()
    below = np.einsum("biaic->biac", blocks[:, 1:, :, :-1, :])  # cov(a_i, a_{i-1})
    out[:, 1:] += own[:, :-1] - below - below.transpose(0, 1, 3, 2)
    return out
