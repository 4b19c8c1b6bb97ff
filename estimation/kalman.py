"""Kalman-filter estimator: gyro bias online, static deflection with its own 1-sigma.

Two stages per link i (IMU i on link i), run for every frame:

1. Inclination EKF, state [theta_i, b_i]: absolute inclination at the IMU [rad] and gyro bias
   [rad/s]. Predict with the gyro as the process input, theta <- theta + (omega - b) dt, b a
   random walk (STIM300 bias instability). Update with the accelerometer's in-plane specific
   force after joint-induced acceleration compensation (eqs 7-11), a 2-vector measured where the
   noise enters: h(theta) = g [sin theta, cos theta]. Its noise is the white noise of the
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
   averaged over ``static_average_s``, with the ringing as coloured noise of the power the
   residual shows around its slow mean; a block over which the encoders moved (a compensation
   controller slewing the joints while the reference rests) is not used. In motion the dynamic
   deflection dominates theta_i - Q_i
   and the pose model alone carries S: it does not lag behind a move, and what is learned at one
   pose carries to the next. An accelerometer bias shifts theta_i by
   a function of cos/sin of the link's own angle, so it is absorbed in a_i and stays
   indistinguishable from deflection: the output variance carries its turn-on floor.

Output dq_i = S_i - S_{i-1} (eq 4 at the static equilibrium) with deflection_std from var S of
both links plus the accelerometer turn-on floor of both.

Why this form: filterpy's ``KalmanFilter`` implements exactly these predict/update equations
(the tests check one step against it), but costs ~20 us per predict+update per link in this
environment against well under 1 us in plain floats, and ``run`` must reach 20 k frames/s; the
closed-form 2x2 algebra above runs in floats in both ``update`` and ``run``. A UKF gains nothing
here: the measurement is smooth and the EKF's linearisation error at 1e-3 rad is ~1e-7 rad.
``run(..., smooth=True)`` adds a Rauch-Tung-Striebel backward pass over the static stage's
blocks (the random walk's transition is the identity and has no control input, so the pass is
the textbook one; the tests check it against filterpy's ``rts_smoother``). Stage 1 is not
smoothed: its control input (the gyro) is what filterpy's smoother would drop, and the static
deflection, not the inclination, is the output that matters.
"""

from __future__ import annotations

import itertools
import math
import operator
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.stats import chi2

from estimation.interface import Estimate, Estimates, Estimator, Frame, FrameBatch
from estimation.kinematics import LinkSignals
from estimation.robot import RobotModel
from estimation.statics import sag_matrix
from sensors.specs import STIM300

DOWNWEIGHTED = 100.0
"""An accelerometer sample whose noise variance is this many times the white noise' (weight
below 1 %) counts as down-weighted in the diagnostics."""


@dataclass(frozen=True)
class KalmanParams:
    """Tuning of the Kalman estimator; defaults from the STIM300 datasheet where it has them. A
    Gauss-Markov bias of stationary sigma s and correlation time T is modelled as a random walk
    of density s sqrt(2 / T)."""

    gyro_arw_rad_sqrt_s: float = STIM300.gyro_arw_rad_sqrt_s
    """Gyro angle random walk [rad/sqrt(s)]: theta's process noise density."""
    gyro_bias_rw_rad_s_sqrt_s: float = STIM300.gyro_bias_instability_rad_s * math.sqrt(2.0 / 1000.0)
    """Gyro bias random walk [rad/s/sqrt(s)] (bias instability, T = 1000 s)."""
    gyro_bias_initial_rad_s: float = 1e-4
    """Prior 1-sigma of the gyro bias [rad/s] (about 20 deg/h, five times the 4 deg/h
    repeatability)."""
    acc_vrw_m_s_sqrt_s: float = STIM300.acc_vrw_m_s_sqrt_s
    """Accelerometer velocity random walk [m/s/sqrt(s)]; per sample VRW / sqrt(T_s)."""
    acc_bias_m_s2: float = STIM300.acc_bias_run_to_run_m_s2
    """Accelerometer turn-on bias 1-sigma [m/s^2]: the floor of deflection_std at rest."""
    compensation_error: float = 0.1
    """Relative error of the joint-induced acceleration compensation [-] (reference vs actual
    joint rates, flexible links)."""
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
    alone says (measured on the simulated rig: after a 1 s move the compensated accelerometer
    inclination is off by degrees for seconds while the gyro stays within 0.02 deg)."""
    coast_rad_sqrt_s: float = 0.01
    """theta's process noise density while the IMU sample is invalid and the encoders carry it
    [rad/sqrt(s)]."""
    gate_probability: float = 0.9999
    """Chi-square gate on each accelerometer innovation (2 dof)."""
    static_model_error: float = 0.1
    """Relative 1-sigma of the mechanics' sag coefficients (``estimation.statics``) [-]."""
    static_initial_rad: float = 0.02
    """Prior 1-sigma of each static-deflection coefficient beyond the mechanics [rad] (all of it
    without mechanics; with them it covers the sin terms, a base tilt, the accelerometer bias)."""
    static_rw_rad_sqrt_s: float = 1e-6
    """Drift density of the static coefficients at rest (creep, temperature) [rad/sqrt(s)]."""
    static_pose_rad_sqrt_s: float = 2e-3
    """Drift density of the static coefficients per unit joint speed [rad/sqrt(s) per rad/s]:
    what the first-order pose model leaves out fades as the pose changes."""
    static_rest_speed_rad_s: float = 1e-3
    """Joint speed (norm) below which theta - Q measures the static deflection [rad/s]; in
    motion the dynamic deflection dominates it and the pose model alone carries S."""
    static_block_s: float = 0.01
    """Block of the static stage: its random walk and output variance advance once per block [s]."""
    static_average_s: float = 0.5
    """The static stage's measurement is averaged over this window, one update per window [s].
    About one period of the loaded arm's first mode (1.5-2.3 Hz), so that the ringing averages
    out instead of entering the pose model as a signal: in closed loop the joints ring in step
    with the links (the compensation follows the estimate), and updated every 0.01 s the pose
    model was fitted to that, leaving 0.6-1.6 deg of error in joint3-2s's next move (10 mdeg with
    0.5 s and the encoder rest check of ``_close_block``)."""
    dynamic_rest_rad: float = 1e-4
    """1-sigma of what moves the link at rest beyond the accelerometer's white noise [rad]."""
    compensate: bool = True
    """Subtract the joint-induced acceleration of eqs (7)-(11) before the update."""
    sample_period_s: float | None = None
    """Nominal IMU period for the accelerometer noise [s]; None: 1 / rate of IMU 1."""

    def __post_init__(self) -> None:
        for name, value in self.__dict__.items():
            if isinstance(value, float) and not (value >= 0 and math.isfinite(value)):
                raise ValueError(f"{name}: expected a finite number >= 0, got {value!r}")
        for name in ("gyro_arw_rad_sqrt_s", "gyro_bias_initial_rad_s", "acc_vrw_m_s_sqrt_s",
                     "static_initial_rad", "ringing_mean_s", "ringing_power_s",
                     "static_block_s", "static_average_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: expected a positive number, got {getattr(self, name)!r}")
        if not 0.0 < self.gate_probability < 1.0:
            raise ValueError(f"gate_probability: expected in (0, 1), got {self.gate_probability!r}")


@dataclass(frozen=True)
class KalmanState:
    """Snapshot: last time stamp; per link (arrays over links) the started flag, the time since
    it started, theta, gyro
    bias, the 2x2 covariance as [P_tt, P_tb, P_bb] (n, 3), the static residual's slow mean and
    ringing power, the accelerometer disturbance power; the static coefficients (n, 2n), their
    covariance (n, 2n, 2n), the last S and var S; the open block's start time, its speed^2 dt
    integral, the encoder angles at its start and per link its sums [sum w, sum w e, sum w phi]
    (n, 2 + 2n)."""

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
    static: np.ndarray
    static_var: np.ndarray
    block_t0: float
    block_speed2_dt: float
    window_t0: float
    window_q0: np.ndarray
    block_sums: np.ndarray


_LIST_FIELDS = ("started", "running_s", "theta", "bias", "P", "ringing_mean", "ringing_power",
                "disturbance2", "coef", "static", "static_var", "window_q0", "block_sums")
"""State fields kept as Python lists (per-frame arithmetic in floats); the rest are arrays."""


class KalmanEstimator(Estimator):
    """Inclination EKF with gyro bias, then the pose-model static stage (module docstring)."""

    name = "kalman"
    Params = KalmanParams
    provides_std = True

    def __init__(self, robot: RobotModel, params: KalmanParams | None = None) -> None:
        params = params or KalmanParams()
        super().__init__(robot, params)
        self.n = robot.n_links
        self._g = robot.gravity_m_s2
        ts = params.sample_period_s or 1.0 / robot.imus[0].rate_hz
        if not (ts > 0 and math.isfinite(ts)):
            raise ValueError(f"sample_period_s: expected a positive period, got {ts!r}")
        self._acc_var = params.acc_vrw_m_s_sqrt_s**2 / ts
        self._colored = 2.0 * params.colored_time_s / ts
        self._ringing_colored = 2.0 * params.ringing_correlation_s / ts
        self._gate = float(chi2.ppf(params.gate_probability, 2))
        self._floor_var = (params.acc_bias_m_s2 / self._g) ** 2
        self._signals = LinkSignals(robot, params.compensate)
        self._coef_prior, self._coef_prior_cov = static_prior(robot, params)
        self._invalid = [0] * self.n
        self._gated = [0] * self.n
        self._downweighted = [0] * self.n
        self._rejected = 0
        self._history = self._frames = None  # per-block and per-frame records while smoothing
        self.reset()

    # -- state -------------------------------------------------------------------------------

    def reset(self) -> None:
        p, n = self.params, self.n
        self._t_prev = -math.inf
        self._started = [False] * n
        self._running_s = [0.0] * n  # time since each link's filter started
        self._theta = [0.0] * n
        self._bias = [0.0] * n
        self._P = [[1.0, 0.0, p.gyro_bias_initial_rad_s**2] for _ in range(n)]
        self._ringing_mean = [0.0] * n
        self._ringing_power = [0.0] * n
        self._disturbance2 = [0.0] * n
        self._coef = self._coef_prior.tolist()
        self._coef_cov = self._coef_prior_cov.copy()
        self._static = [0.0] * n
        self._static_var = [0.0] * n
        self._block_t0 = -math.inf
        self._block_speed2_dt = 0.0
        self._window_t0 = -math.inf
        self._window_q0 = [0.0] * n
        self._block_sums = [[0.0] * (2 + 2 * n) for _ in range(n)]

    @property
    def state(self) -> KalmanState:
        values = {name: np.array(getattr(self, "_" + name)) for name in KalmanState.__annotations__}
        return KalmanState(**values)

    @state.setter
    def state(self, value: KalmanState) -> None:
        if not isinstance(value, KalmanState):
            raise TypeError(f"state: expected KalmanState, got {type(value).__name__}")
        expected = {name: np.shape(getattr(self, "_" + name)) for name in KalmanState.__annotations__}
        for name, shape in expected.items():
            if np.shape(getattr(value, name)) != shape:
                got = np.shape(getattr(value, name))
                raise ValueError(f"state.{name}: expected shape {shape}, got {got}")
        for name in KalmanState.__annotations__:
            array = np.array(getattr(value, name), dtype=bool if name == "started" else float)
            setattr(self, "_" + name, array.tolist() if name in _LIST_FIELDS
                    else (float(array) if array.ndim == 0 else array))

    @property
    def diagnostics(self) -> dict[str, Any]:
        """Read-only counters per link: ``invalid_samples`` (status, NaN, zero force: the
        accelerometer not used), ``gated_samples`` (innovation outside the chi-square gate),
        ``downweighted_samples`` (used, but with the measured disturbance at least
        ``DOWNWEIGHTED`` times the white noise: a knock's samples after the first, ringing);
        ``rejected_frames`` (non-increasing time); and the current ``gyro_bias_rad_s``."""
        return {"invalid_samples": np.array(self._invalid), "gated_samples": np.array(self._gated),
                "downweighted_samples": np.array(self._downweighted),
                "rejected_frames": self._rejected, "gyro_bias_rad_s": np.array(self._bias)}

    # -- one link, one frame -----------------------------------------------------------------

    def _predict(self, i: int, dt: float, omega: float | None, rate_encoders: float) -> None:
        """theta <- theta + (omega - b) dt (F = [[1, -dt], [0, 1]]); without a usable gyro the
        encoders' rate carries theta (F = I) with the coasting noise."""
        p = self.params
        P = self._P[i]
        b_noise = p.gyro_bias_rw_rad_s_sqrt_s**2 * dt
        if omega is None:
            self._theta[i] += rate_encoders * dt
            P[0] += p.coast_rad_sqrt_s**2 * dt
        else:
            self._theta[i] += (omega - self._bias[i]) * dt
            P[0] += dt * (dt * P[2] - 2.0 * P[1]) + p.gyro_arw_rad_sqrt_s**2 * dt
            P[1] -= dt * P[2]
        P[2] += b_noise

    def _accelerometer_update(self, i: int, fx: float, fy: float, r: float) -> bool:
        """EKF update with f = (fx, fy) = h(theta) + noise of variance r per axis
        (``specific_force_model``); False when gated out. With H = dh/dtheta = g v,
        v = [cos theta, -sin theta], the update is exactly a scalar one along v; the component
        across v only enters the gate."""
        g = self._g
        P = self._P[i]
        th = self._theta[i]
        hx, hy = specific_force_model(th, g)
        ex, ey = fx - hx, fy - hy
        jx, jy = specific_force_jacobian(th, g)
        along = (jx * ex + jy * ey) / g
        across2 = ex * ex + ey * ey - along * along
        d = r + P[0] * g * g
        if along * along / d + across2 / r > self._gate:
            return False
        k = g / d
        self._theta[i] = th + P[0] * k * along
        self._bias[i] += P[1] * k * along
        gk = g * k
        P[0], P[1], P[2] = P[0] - P[0] * P[0] * gk, P[1] - P[0] * P[1] * gk, P[2] - P[1] * P[1] * gk
        return True

    def _track_ringing(self, i: int, dt: float, residual: float) -> float:
        """Slow mean of the static residual and the mean square of the deviation from it beyond
        the accelerometer's white noise: the ringing's power [rad^2]."""
        p = self.params
        self._ringing_mean[i] += min(1.0, dt / p.ringing_mean_s) * (residual - self._ringing_mean[i])
        deviation = residual - self._ringing_mean[i]
        self._ringing_power[i] += min(1.0, dt / p.ringing_power_s) * (deviation * deviation
                                                                        - self._ringing_power[i])
        return self._ringing_power[i]

    def _track_disturbance(self, i: int, dt: float, fx: float, fy: float) -> None:
        """Excess power of the accelerometer innovation over its white noise, per axis, averaged
        over ``disturbance_time_s``: what the model leaves out, seen where it enters."""
        hx, hy = specific_force_model(self._theta[i], self._g)
        ex, ey = fx - hx, fy - hy
        excess = max(0.0, 0.5 * (ex * ex + ey * ey) - self._acc_var)
        w = min(1.0, dt / self.params.disturbance_time_s)
        self._disturbance2[i] += w * (excess - self._disturbance2[i])

    def _accumulate_static(self, i: int, residual: float, r: float, phi: list[float]) -> None:
        """Add one frame's static residual (accelerometer inclination - Q_i - a_i . phi, of
        variance r) to the open block's weighted sums."""
        w = 1.0 / r
        sums = self._block_sums[i]
        sums[0] += w
        sums[1] += w * residual
        for k, f in enumerate(phi):
            sums[2 + k] += w * f

    def _link(self, i: int, dt: float, ok: bool, omega: float, fx: float, fy: float,
              a_joint: float, q_cum: float, qd_cum: float, phi: list[float],
              at_rest: bool) -> bool:
        """Both stages of link i for one frame; returns whether the accelerometer was used."""
        p = self.params
        acc_ok = ok and math.isfinite(fx) and math.isfinite(fy) and (fx != 0.0 or fy != 0.0)
        gyro_ok = ok and math.isfinite(omega)
        self._invalid[i] += not acc_ok
        if not self._started[i]:
            if not acc_ok:
                self._theta[i] = q_cum
                return False
            self._started[i] = True
            self._theta[i] = math.atan2(fx, fy)
            return True
        self._running_s[i] += dt
        self._predict(i, dt, omega if gyro_ok else None, qd_cum)
        used = False
        if acc_ok:
            r = (self._acc_var + self._ringing_colored * self._disturbance2[i]
                 + self._colored * (p.compensation_error * a_joint) ** 2)
            self._track_disturbance(i, dt, fx, fy)
            used = self._accelerometer_update(i, fx, fy, r)
            self._gated[i] += not used
            self._downweighted[i] += used and r >= DOWNWEIGHTED * self._acc_var
            residual = self._theta[i] - q_cum - _dot(self._coef[i], phi)
            ringing2 = self._track_ringing(i, dt, residual)
            # theta - Q measures S once the filter has settled from its first sample: one
            # averaging window after its start (the window before is its own start-up transient)
            if at_rest and self._running_s[i] >= p.static_average_s:
                r_static = self._P[i][0] + self._ringing_colored * (p.dynamic_rest_rad**2 + ringing2)
                self._accumulate_static(i, residual, r_static, phi)
        return used

    def _close_block(self, t: float, phi: list[float], q: list[float]) -> None:
        """Predict the static stage per link (random walk over the block, faster while the joints
        move); once the averaging window is full, the linear Kalman update with its averaged
        measurement; refresh the output variance at the current pose.

        A window over which the encoders moved faster than ``static_rest_speed_rad_s`` is not
        used even if the reference rested (a compensation controller slewing the joints): the
        pose model would otherwise be fitted to pose changes of a fraction of a degree, in
        directions that a later move of tens of degrees extrapolates many times over."""
        p = self.params
        full = t - self._window_t0 >= p.static_average_s - 0.5 * p.static_block_s
        moved = max(abs(a - b) for a, b in zip(q, self._window_q0, strict=True))
        resting = moved <= p.static_rest_speed_rad_s * (t - self._window_t0)
        q_rw = (p.static_rw_rad_sqrt_s**2 * (t - self._block_t0)
                + p.static_pose_rad_sqrt_s**2 * self._block_speed2_dt)
        phi_now = np.array(phi)
        blocks = []
        for i in range(self.n):
            cov = self._coef_cov[i]
            cov[np.diag_indices_from(cov)] += q_rw
            predicted = cov.copy()
            sums = self._block_sums[i]
            if not full:
                self._static_var[i] = float(phi_now @ cov @ phi_now)
                blocks.append(predicted)
                continue
            if sums[0] > 0.0 and resting:
                h = np.array(sums[2:]) / sums[0]
                ph = cov @ h
                gain = ph / (h @ ph + 1.0 / sums[0])
                coef = np.array(self._coef[i]) + gain * (sums[1] / sums[0])
                cov -= np.outer(gain, ph)
                self._coef[i] = coef.tolist()
            self._block_sums[i] = [0.0] * len(sums)
            self._static_var[i] = float(phi_now @ cov @ phi_now)
            blocks.append(predicted)
        if self._history is not None:
            self._history.append((np.array(self._coef), self._coef_cov.copy(), np.array(blocks)))
        self._block_t0 = t
        self._block_speed2_dt = 0.0
        if full:
            self._window_t0 = t
            self._window_q0 = list(q)

    def _output(self, t: float, used: list[bool], static: list[float]) -> Estimate:
        """dq_i = S_i - S_{i-1}; variance of both S plus the accelerometer-bias floor of both."""
        V = self._static_var
        dq, std = [], []
        for i in range(self.n):
            parent, parent_var = (static[i - 1], V[i - 1] + self._floor_var) if i else (0.0, 0.0)
            dq.append(static[i] - parent)
            std.append(math.sqrt(V[i] + self._floor_var + parent_var))
        valid = [u and s for u, s in zip(used, self._started, strict=True)]
        return Estimate(t, np.array(self._theta), np.array(dq), np.array(std), np.array(valid))

    def _step(self, t: float, ok, omega, fx, fy, a_joint, q, qd, qdd) -> Estimate:
        first = not math.isfinite(self._t_prev)
        dt = 0.0 if first else t - self._t_prev
        self._t_prev = t
        speed2 = sum(x * x for x in qd)
        self._block_speed2_dt += dt * speed2
        at_rest = speed2 <= self.params.static_rest_speed_rad_s**2
        Q = list(itertools.accumulate(q))
        phi = [math.cos(x) for x in Q] + [math.sin(x) for x in Q]
        if first:
            self._block_t0 = self._window_t0 = t
            self._window_q0 = list(q)
            self._static_var = [float(np.asarray(phi) @ c @ np.asarray(phi)) for c in self._coef_cov]
        used = []
        qd_cum = 0.0
        for i in range(self.n):
            qd_cum += qd[i]
            used.append(self._link(i, dt, ok[i], omega[i], fx[i], fy[i], a_joint[i], Q[i], qd_cum,
                                   phi, at_rest))
        static = self._static = [_dot(c, phi) for c in self._coef]
        if self._history is not None:
            self._frames.append((len(self._history), phi))
        if t - self._block_t0 >= self.params.static_block_s:
            self._close_block(t, phi, q)
        return self._output(t, used, static)

    # -- frames ------------------------------------------------------------------------------

    def update(self, frame: Frame) -> Estimate:
        """Process one frame (streaming, causal)."""
        if not frame.t > self._t_prev:
            self._rejected += 1
            return self._output(frame.t, [False] * self.n, self._static)
        q, qd, qdd = frame.q.tolist(), frame.qd.tolist(), frame.qdd.tolist()
        signals = self._signals.frame(q, qd, qdd, frame.gyro.tolist(), frame.acc.tolist())
        return self._step(frame.t, frame.valid.tolist(), *signals, q, qd, qdd)

    @property
    def last_time_s(self) -> float:
        return self._t_prev

    def _run(self, fb: FrameBatch, smooth: bool = False) -> Estimates:
        """Forward filter (``Estimator.run``; equals repeated ``update`` from the current state);
        ``smooth=True`` replaces the static deflection and its 1-sigma by the backward pass over
        the static blocks (``smooth_static``; acausal)."""
        columns = [fb.valid.tolist(), *(x.tolist() for x in self._signals.batch(fb)),
                   fb.q.tolist(), fb.qd.tolist(), fb.qdd.tolist()]
        self._history, self._frames = ([], []) if smooth else (None, None)
        try:
            out = [self._step(float(fb.t[k]), *row) for k, row in enumerate(zip(*columns, strict=True))]
            history, frames = self._history, self._frames
        finally:
            self._history = self._frames = None
        if not out:
            z = np.zeros((0, self.n))
            return Estimates(np.zeros(0), z, z.copy(), z.copy(), np.zeros((0, self.n), bool))
        estimates = Estimates.stack(out)
        if not smooth or not history:
            return estimates
        deflection, std = smooth_static(history, frames, self._floor_var)
        return Estimates(estimates.t, estimates.inclination, deflection, std, estimates.valid)


def specific_force_model(theta_rad: float, g_m_s2: float) -> tuple[float, float]:
    """h(theta): the in-plane specific force at rest in the link's (x along, y normal) frame
    after eqs (7)-(11), g [sin theta, cos theta] [m/s^2] (the inclination of eq 5 inverted)."""
    return g_m_s2 * math.sin(theta_rad), g_m_s2 * math.cos(theta_rad)


def specific_force_jacobian(theta_rad: float, g_m_s2: float) -> tuple[float, float]:
    """H = dh/dtheta = g [cos theta, -sin theta] [m/s^2 per rad]."""
    return g_m_s2 * math.cos(theta_rad), -g_m_s2 * math.sin(theta_rad)


def static_prior(robot: RobotModel, params: KalmanParams) -> tuple[np.ndarray, np.ndarray]:
    """Prior mean (n, 2n) and covariance (n, 2n, 2n) of the static coefficients a_i on
    phi = [cos Q, sin Q]: the closed-form sag of ``estimation.statics`` with its relative error
    when the robot has mechanics, plus ``static_initial_rad`` on every coefficient."""
    n = robot.n_links
    mean = np.zeros((n, 2 * n))
    var = np.full((n, 2 * n), params.static_initial_rad**2)
    if robot.mechanics is not None:
        A = sag_matrix(robot)
        mean[:, :n] = A
        var[:, :n] += (params.static_model_error * A) ** 2
    return mean, np.array([np.diag(v) for v in var])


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


def smooth_static(history: list, frames: list, floor_var: float) -> tuple[np.ndarray, np.ndarray]:
    """Smoothed deflection dq (T, n) and its 1-sigma from the static blocks' filtered history
    [(coef (n, m), cov (n, m, m), predicted cov (n, m, m)) per block] and the frames'
    [(block index, phi)]: each frame takes the smoothed coefficients of the block it was
    averaged into (the open last block: the last closed one)."""
    coef = np.array([h[0] for h in history])
    cov = np.array([h[1] for h in history])
    predicted = np.array([h[2] for h in history])
    n = coef.shape[1]
    a_s, P_s = np.empty_like(coef), np.empty_like(cov)
    for i in range(n):
        a_s[:, i], P_s[:, i] = rts_random_walk(coef[:, i], cov[:, i], predicted[:, i])
    index = np.minimum([f[0] for f in frames], len(history) - 1)
    phi = np.array([f[1] for f in frames])
    static = np.einsum("tm,tim->ti", phi, a_s[index])
    var = np.einsum("tm,timk,tk->ti", phi, P_s[index], phi) + floor_var
    parent = np.concatenate([np.zeros((len(phi), 1)), static[:, :-1]], axis=1)
    parent_var = np.concatenate([np.zeros((len(phi), 1)), var[:, :-1]], axis=1)
    return static - parent, np.sqrt(var + parent_var)


def _dot(u: list[float], v: list[float]) -> float:
    """Dot product of two equally long lists of floats."""
    return sum(map(operator.mul, u, v))
