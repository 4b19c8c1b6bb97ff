"""The smoother as an estimator (``FactorGraphSmoother``): the keyframes' graph solved online by
``gtsam.IncrementalFixedLagSmoother`` (``update``) or at once over a recording (``run``, the
batch solve of ``estimation.smoother.batch``), and the state that restarts it exactly.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import Any

import gtsam
import numpy as np

from flexsag.estimation.calibration import find_rests
from flexsag.estimation.interface import (
    Estimate,
    Estimates,
    Estimator,
    Frame,
    FrameBatch,
    as_frame_batch,
    check_links,
)
from flexsag.estimation.link_signals import LinkSignals
from flexsag.estimation.online_calibration import OnlineCalibration
from flexsag.estimation.robot import RobotModel
from flexsag.estimation.smoother.batch import solve
from flexsag.estimation.smoother.graph import (
    BIAS,
    DEFLECTION,
    THETA,
    GraphBuilder,
    acc_bias_key,
    key,
    keyframe_of,
)
from flexsag.estimation.smoother.keyframes import Keyframe, Keyframer, Keyframes
from flexsag.estimation.smoother.params import SmootherParams


@dataclass(frozen=True)
class SmootherState:
    """Snapshot for a restart: the online smoother's window as a serialized GTSAM
    ``GaussianFactorGraph`` (every factor, the marginal ones included, linearised at the
    linearisation point, as Jacobian factors) with that point {key: value} and the keyframe
    times {index: t}; the next keyframe index, the newest estimate and its 1-sigma, the open
    keyframe interval, the last frame's time and joint angles, the accelerometer
    disturbance tracker and the ringing's envelope, per link the held bending rate and the time
    coasted, and the bending tracker. Empty
    (``graph`` None) before the first frame."""

    t_prev: float
    q_prev: tuple
    graph: str | None
    linearization: dict[int, float]
    times: dict[int, float]
    next_keyframe: int
    estimate: tuple | None
    std: tuple
    std_t: float
    interval: Any
    z_prev: tuple
    disturbance: tuple
    ringing: tuple | None
    held_rate: tuple
    coasted_s: tuple
    bending_prev: tuple | None
    online: Any = None
    """The online calibration (``OnlineCalibration.snapshot``) and the solution in use."""
    valid_from: float = -math.inf
    """Estimates are invalid before this time after a break in the stream [s]."""


RESTART_SETTLE_S = 1.0
"""After a break in the stream the estimates are invalid for this long [s]: the new chain's first
keyframes rest on the accelerometer alone and its first rests' static deflection."""


class FactorGraphSmoother(Estimator):
    """The factor-graph estimator (module docstring)."""

    name = "smoother"
    Params = SmootherParams
    blocking_update = True  # a keyframe's fixed-lag update takes 5-50 ms
    provides_std = True

    def __init__(self, robot: RobotModel, params: SmootherParams | None = None) -> None:
        params = params or SmootherParams()
        super().__init__(robot, params)
        self.n = robot.n_links
        self._g = robot.gravity_m_s2
        ts = params.sample_period_s or 1.0 / robot.imus[0].rate_hz
        self._keyframer = Keyframer(self.n, params, self._g, ts)
        self.nominal = robot
        """The robot given; ``robot`` is the one in use (its online calibration, once adopted)."""
        self._calibrates = (params.online_calibration and robot.calibration is None
                            and robot.mechanics is not None)
        self._rejected = 0
        self._unsettled = 0  # batch solves whose reweighting did not settle
        self._online: OnlineCalibration | None = None
        self.reset()

    def _use_robot(self, robot: RobotModel) -> None:
        """Read frames and build the graph with ``robot`` (``GraphBuilder``: its pose model, the
        prior of the turn-on bias beta narrowed to a calibration's 1-sigma)."""
        self.robot = robot
        self._signals = LinkSignals(robot, self.params.compensate)
        self.graph_builder = GraphBuilder(robot, self.params)
        """The factors of keyframes for the robot in use."""

    def model_deflection(self, q: np.ndarray) -> np.ndarray:
        """m(q): the mechanics' static deflection dq (..., n) [rad] of the robot in use."""
        return self.graph_builder.model_deflection(q)

    # -- state ---------------------------------------------------------------------------------

    def reset(self) -> None:
        """Forget the stream, and an online calibration with it (back to the robot given)."""
        self._keyframer.t_prev = -math.inf
        self._q_prev: list[float] = [0.0] * self.n
        self._k = 0  # index of the next keyframe
        self._estimate: list[list[float]] | None = None
        self._std = [math.nan] * self.n
        self._std_t = -math.inf
        self._use_robot(self.nominal)
        self._replace_online(OnlineCalibration(self.nominal, background=self.params.online_background)
                             if self._calibrates else None)
        self._adopted_version = 0  # the online calibration's version in use (0: the nominal)
        self._adopted_moves: int | None = None
        self._in_use = None  # the online solution in use (None: the nominal description)
        self._pose_checked: tuple | None = None  # (version, rest) whose pose test failed
        self._valid_from = -math.inf  # estimates are invalid before this after a break
        self._restart()

    def _replace_online(self, online: OnlineCalibration | None) -> None:
        """Use ``online`` from now on; the one before ends its solver process."""
        if self._online is not None:
            self._online.close()
        self._online = online

    def _restart(self) -> None:
        """Start the graph again at the next frame (its first keyframe's priors)."""
        self._warm: list | None = None  # that keyframe's priors, if not the defaults
        self._keyframer.restart()
        self._times: dict[int, float] = {}  # keyframe index -> time, inside the lag window
        self._smoother = None

    def _new_smoother(self) -> gtsam.IncrementalFixedLagSmoother:
        isam = gtsam.ISAM2Params()
        isam.setOptimizationParams(gtsam.ISAM2GaussNewtonParams(0.0))
        isam.setFactorization(self.params.factorization)
        isam.enableRelinearization = self.params.relinearize
        isam.setRelinearizeThreshold(self.params.relinearize_threshold)
        return gtsam.IncrementalFixedLagSmoother(self.params.lag_s, isam)

    @property
    def state(self) -> SmootherState:
        graph, linearization = None, {}
        if self._smoother is not None:
            factors, point = self._smoother.getFactors(), self._smoother.getLinearizationPoint()
            linear = gtsam.GaussianFactorGraph()
            for j in range(factors.size()):
                factor = factors.at(j)
                if factor is not None:
                    linear.push_back(gtsam.JacobianFactor(factor.linearize(point)))
            graph = linear.serialize()
            linearization = {int(k_): point.atDouble(k_) for k_ in point.keys()}
        kfr = self._keyframer
        return SmootherState(kfr.t_prev, tuple(self._q_prev), graph, linearization, dict(self._times),
                             self._k,
                             None if self._estimate is None else tuple(map(tuple, self._estimate)),
                             tuple(self._std), self._std_t, copy.deepcopy(kfr.interval),
                             tuple(kfr.z_prev), tuple(kfr.disturbance),
                             None if kfr.ringing is None else tuple(kfr.ringing), tuple(kfr.held_rate),
                             tuple(kfr.coasted_s), copy.deepcopy(kfr.bending_prev),
                             None if self._online is None else (
                                 self._online.snapshot(), self._adopted_version, self._adopted_moves,
                                 self._in_use, self._pose_checked, self.robot),
                             self._valid_from)

    @state.setter
    def state(self, value: SmootherState) -> None:
        if not isinstance(value, SmootherState):
            raise TypeError(f"state: expected SmootherState, got {type(value).__name__}")
        self.reset()
        if value.graph is not None:
            linear = gtsam.GaussianFactorGraph()
            linear.deserialize(value.graph)
            point = gtsam.Values()
            for k_, x in value.linearization.items():
                point.insert(k_, x)
            graph = gtsam.NonlinearFactorGraph()
            for j in range(linear.size()):
                factor = linear.at(j)
                at = gtsam.Values()
                for k_ in factor.keys():
                    at.insert(k_, value.linearization[k_])
                graph.add(gtsam.LinearContainerFactor(factor, at))
            newest = max(value.times.values())
            stamps = {}
            for k_ in value.linearization:
                keyframe = keyframe_of(k_, self.n)
                stamps[k_] = newest if keyframe is None else value.times[keyframe]
            self._smoother = self._new_smoother()
            self._smoother.update(graph, point, stamps)
        kfr = self._keyframer
        kfr.t_prev = value.t_prev
        self._q_prev = list(value.q_prev)
        self._times = dict(value.times)
        self._k = value.next_keyframe
        self._estimate = None if value.estimate is None else [list(e) for e in value.estimate]
        self._std = list(value.std)
        self._std_t = value.std_t
        kfr.interval = copy.deepcopy(value.interval)
        kfr.z_prev = list(value.z_prev)
        kfr.disturbance = list(value.disturbance)
        kfr.ringing = None if value.ringing is None else list(value.ringing)
        kfr.held_rate = list(value.held_rate)
        kfr.coasted_s = list(value.coasted_s)
        kfr.bending_prev = copy.deepcopy(value.bending_prev)
        self._valid_from = value.valid_from
        if value.online is not None:
            (online, self._adopted_version, self._adopted_moves, self._in_use, self._pose_checked,
             robot) = value.online
            self._replace_online(copy.deepcopy(online))
            self._use_robot(robot)

    @property
    def diagnostics(self) -> dict[str, Any]:
        """Read-only: ``invalid_samples`` per link (status, NaN, zero force: the accelerometer
        not used), ``rejected_frames`` (non-increasing time), the newest keyframe's
        ``gyro_bias_rad_s`` per link and the keyframe count, ``unsettled_solves`` (batch solves
        whose Huber reweighting had not settled after its last solve, ``batch.solve``); with an
        online calibration its ``OnlineCalibration.report`` as ``calibration``, with
        ``in_use_after_moves`` (the moves of the solution the smoother runs on, None before one)."""
        bias = [e[BIAS] for e in self._estimate] if self._estimate else [math.nan] * self.n
        out = {"invalid_samples": np.array(self._keyframer.invalid), "rejected_frames": self._rejected,
               "gyro_bias_rad_s": np.array(bias), "keyframes": self._k, "unsettled_solves": self._unsettled}
        if self._online is not None:
            out["calibration"] = {**self._online.report(), "in_use_after_moves": self._adopted_moves}
        return out

    def window(self) -> dict[int, float]:
        """The keyframes in the fixed-lag window: index -> time [s], oldest first (empty before
        the first keyframe; the window holds those no older than ``lag_s`` before the newest)."""
        if not self._times:
            return {}
        newest = max(self._times.values())
        return {k: t for k, t in sorted(self._times.items()) if t >= newest - self.params.lag_s}

    def window_estimate(self, k: int) -> np.ndarray:
        """The fixed-lag smoother's current estimate of keyframe ``k``'s variables, (n, 4) per
        link: theta [rad], gyro bias [rad/s], deflection beyond the pose model [rad] and gamma,
        the accelerometer bias as an angle [rad] (columns THETA, BIAS, DEFLECTION, ACC_BIAS).
        KeyError for a keyframe not in ``window()``."""
        if k not in self.window():
            raise KeyError(f"keyframe {k} is not in the fixed-lag window {list(self.window())}")
        return np.array([[self._smoother.calculateEstimateDouble(key(k, i, kind, self.n))
                          for kind in range(4)] for i in range(self.n)])

    # -- online ----------------------------------------------------------------------------------

    def _online_keyframe(self, kf: Keyframe) -> None:
        """Add a keyframe to the fixed-lag smoother and read back its newest estimate."""
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        k = self._k
        if self._smoother is None:
            self._smoother = self._new_smoother()
            self.graph_builder.prior_factors(kf, graph, values, k, self._warm)
            self._warm = None
        else:
            self.graph_builder.factors(kf, k, self._estimate, graph, values)
        stamps = {int(key_): kf.t for key_ in values.keys()}
        stamps.update({acc_bias_key(i, axis): kf.t for i in range(self.n) for axis in (0, 1)})
        self._smoother.update(graph, values, stamps)
        self._k += 1
        self._times[k] = kf.t
        self._times = {j: t for j, t in self._times.items() if t >= kf.t - self.params.lag_s - 1.0}
        n = self.n
        self._estimate = [[self._smoother.calculateEstimateDouble(key(k, i, kind, n)) for kind in range(4)]
                          for i in range(n)]
        if kf.t - self._std_t >= self.params.std_period_s:
            self._std_t = kf.t
            self._std = [math.sqrt(self._smoother.marginalCovariance(key(k, i, DEFLECTION, n))[0, 0])
                         for i in range(n)]

    def update(self, frame: Frame) -> Estimate:
        """Process one frame: the newest keyframe's estimate carried to the frame by the gyro."""
        check_links(frame.q.size, self.n)  # before the online calibration buffers the frame
        # a frame not after the last is counted and answered with the last estimate, flagged invalid
        if not frame.t > self._keyframer.t_prev:
            self._rejected += 1
            return self._last_estimate(frame.t)
        t_prev = self._keyframer.t_prev
        if math.isfinite(t_prev) and self.params.broken(frame.t - t_prev, frame.q.tolist(), self._q_prev,
                                                        frame.qd.tolist()):
            self._break_stream(frame.t)
        if self._online is not None:
            self._calibrate_online(frame)
        q, qd, qdd = frame.q.tolist(), frame.qd.tolist(), frame.qdd.tolist()
        signals = self._signals.frame(frame.q, frame.qd, frame.qdd, frame.gyro, frame.acc)
        kf = self._keyframer.feed(frame.t, frame.valid.tolist(), *signals, q, qd, qdd)
        if kf is not None:
            self._online_keyframe(kf)
        self._q_prev = q
        return self._newest(frame.t, np.asarray(frame.valid, bool) & (frame.t >= self._valid_from))

    def _break_stream(self, t_s: float) -> None:
        """A break in the stream at ``t_s`` (``StreamBreaks``): the keyframe chain starts again
        (the gyro cannot carry the inclinations across), the online calibration's rests end
        there, and the estimates are invalid for ``RESTART_SETTLE_S``."""
        self._restart()
        self._valid_from = t_s + RESTART_SETTLE_S
        if self._online is not None:
            self._online.break_stream()

    def _calibrate_online(self, frame: Frame) -> None:
        """Feed the online calibration; once the arm has stood still for ``settle_s``, a change
        of its solution in use is taken: a new one if it is determined at this pose
        (``OnlineCalibration.usable_at``, tried once per rest), the nominal description after a
        withdrawal."""
        online = self._online
        online.add(frame)
        if online.version == self._adopted_version or online.collector.still_for_s < online.params.settle_s:
            return
        if online.latest is not None:
            attempt = (online.version, online.collector.still_since_s)
            if attempt == self._pose_checked:
                return
            self._pose_checked = attempt
            if online.usable_at(frame.q) is not None:
                return
        self._adopt(frame)

    def _adopt(self, frame: Frame | None = None) -> None:
        """Run on the online calibration's solution in use (the MAP estimate: what the rests
        leave undetermined stays near its prior, the nominal value), or on the nominal
        description when it has none (a withdrawal). The graph starts again; with a ``frame``
        (online) from the current estimate read with the new robot (``_warm_start``: the change's
        1-sigma is the solution's, or the withdrawn one's prior), so that the estimate continues
        without a transient."""
        calibration = self._online.latest
        before = None
        if frame is not None and self._smoother is not None:
            before = self._current(frame)
        change = calibration.sigma if calibration is not None else (
            self._in_use.prior_sigma if self._in_use is not None else None)
        self._adopted_version = self._online.version
        self._adopted_moves = None if calibration is None else self._online.latest_moves
        self._in_use = calibration
        self._use_robot(self.nominal if calibration is None else calibration.robot)
        self._restart()
        if before is not None and change is not None:
            self._warm = self._warm_start(frame, change, *before)

    def _acc_inclinations(self, frame: Frame) -> list[float]:
        """The accelerometers' inclination per link in ``frame`` as the robot in use reads it
        (eq 5 of the compensated specific force) [rad]."""
        _, fx, fy, _ = self._signals.frame(frame.q, frame.qd, frame.qdd, frame.gyro, frame.acc)
        return [math.atan2(x, y) for x, y in zip(fx, fy, strict=True)]

    def _current(self, frame: Frame):
        """At ``frame``: the accelerometer's inclination per link as the robot in use reads it,
        the estimate (theta, b, d) carried to the frame and its marginal 1-sigma."""
        estimate = self._newest(frame.t, np.ones(self.n, bool))
        k, n = self._k - 1, self.n
        mean = [[float(estimate.inclination[i]), self._estimate[i][BIAS], self._estimate[i][DEFLECTION]]
                for i in range(n)]
        sd = [[math.sqrt(self._smoother.marginalCovariance(key(k, i, kind, n))[0, 0])
               for kind in (THETA, BIAS, DEFLECTION)] for i in range(n)]
        return self._acc_inclinations(frame), mean, sd

    def _warm_start(self, frame: Frame, sigma: dict[str, float], z_before: list[float], mean, sd):
        """Per link (mean, 1-sigma) of theta, b and d for the first keyframe of the graph on the
        robot now in use: theta shifted by how much it reads ``frame``'s inclination differently
        (its mount and bias), that change's 1-sigma (``sigma`` per calibration value) added to
        the marginal; d from the shifted chain less q and the new pose model."""
        q = frame.q.tolist()
        model = self.graph_builder.model_floats(q)
        z_after = self._acc_inclinations(frame)
        n = self.n
        theta, offset_sd = [], []
        for i in range(n):
            theta.append(mean[i][THETA] + z_after[i] - z_before[i])
            bias_sd = math.hypot(sigma[f"imu{i + 1}.acc_bias_x_m_s2"], sigma[f"imu{i + 1}.acc_bias_y_m_s2"])
            offset_sd.append(math.hypot(sigma[f"imu{i + 1}.mount_rad"], bias_sd / self._g))
        out = []
        for i in range(n):
            d = theta[i] - (theta[i - 1] if i else 0.0) - q[i] - model[i]
            d_sd = math.hypot(sd[i][DEFLECTION], offset_sd[i], offset_sd[i - 1] if i else 0.0)
            out.append([(theta[i], math.hypot(sd[i][THETA], offset_sd[i])),
                        (mean[i][BIAS], sd[i][BIAS]), (d, d_sd)])
        return out

    def _newest(self, t: float, valid: np.ndarray) -> Estimate:
        """The newest keyframe's estimate carried to the last frame (at the last joint angles) by
        the gyro, stamped ``t``."""
        model = self.graph_builder.model_floats(self._q_prev)
        iv = self._keyframer.interval
        theta = [e[THETA] + iv.gyro[i] - e[BIAS] * (self._keyframer.t_prev - iv.t0)
                 for i, e in enumerate(self._estimate)]
        deflection = [model[i] + e[DEFLECTION] for i, e in enumerate(self._estimate)]
        return Estimate(t, np.array(theta), np.array(deflection), np.array(self._std), valid)

    def _last_estimate(self, t: float) -> Estimate:
        """The answer to a rejected frame: the last estimate, all links flagged invalid (before
        any frame: rigid links, zero deflection, unbounded 1-sigma)."""
        invalid = np.zeros(self.n, dtype=bool)
        if self._estimate is None:
            return Estimate(t, np.zeros(self.n), np.zeros(self.n), np.full(self.n, math.inf), invalid)
        return self._newest(t, invalid)

    # -- batch -----------------------------------------------------------------------------------

    def keyframes(self, source: Any) -> Keyframes:
        """The keyframes of a recording, a new graph's (``Keyframer.batch``)."""
        fb = as_frame_batch(source)
        self._restart()
        return self._keyframer.batch(fb.t, fb.valid, *self._signals.batch(fb), fb.q, fb.qd, fb.qdd)

    @property
    def last_time_s(self) -> float:
        return self._keyframer.t_prev

    def _run(self, fb: FrameBatch) -> Estimates:
        """Full batch solve over the recording (``estimation.smoother.batch``), acausal: per frame the
        keyframe estimates interpolated in time, the inclination carried by the gyro. From a
        fresh state only (``Estimator.run``); afterwards the state is fresh again but for the
        last frame's stamp (``update`` continues after it, starting a new window). A break in the
        stream (``StreamBreaks``) splits the recording: each part a graph of its own (no gyro
        factor across the break), the rests of each another recording's for the online
        calibration, and the estimates invalid for ``RESTART_SETTLE_S`` after it, as streamed."""
        if math.isfinite(self.last_time_s):
            raise ValueError(f"run: the smoother's batch solve is acausal and starts from a fresh "
                             f"state, this one has seen frames up to t = {self.last_time_s!r} s: reset() "
                             "first, or continue with update")
        if not len(fb):
            z = np.zeros((0, self.n))
            return Estimates(np.zeros(0), z, z.copy(), z.copy(), np.zeros((0, self.n), bool))
        self.reset()
        breaks = np.flatnonzero(self.params.breaks(fb.t, fb.q, fb.qd, -math.inf, None))
        segments = [fb.slice(a, b) for a, b in zip(np.r_[0, breaks], np.r_[breaks, len(fb)], strict=True)]
        if self._online is not None:  # acausal: the whole recording's rests reviewed, then its solution
            online = OnlineCalibration(self.nominal)
            self._replace_online(online)
            for k, segment in enumerate(segments):  # no gyro factor across a break
                online.add_rests(find_rests(segment, self.nominal, k, params=online.params))
            still = [r for r in online.collector.rests if not r.rings(online.params, self._g)]
            if online.latest is not None and all(online.usable_at(r.q_rad) is None for r in still):
                self._adopt()
            # a stream that continues after this batch integrates its gyro from its own start:
            # its rests are those of another recording of the same arm (no gyro factor across)
            self._online.collector.recording += len(segments)
            self._online.background = self.params.online_background
        parts = [self._run_segment(segment) for segment in segments]
        valid = fb.valid.copy()
        for b in breaks:  # after a break, as streaming says
            valid[(fb.t >= fb.t[b]) & (fb.t < fb.t[b] + RESTART_SETTLE_S)] = False
        estimates = Estimates.concatenate(parts)
        return Estimates(fb.t.copy(), estimates.inclination, estimates.deflection, estimates.deflection_std,
                         valid)

    def _run_segment(self, fb: FrameBatch) -> Estimates:
        """The batch solve over frames with no break in them: a graph of their own."""
        keyframes = self.keyframes(fb)
        solution = solve(self.graph_builder.batch_system(keyframes))
        self._unsettled += not solution.settled
        n = self.n
        interp = lambda a: np.stack([np.interp(fb.t, keyframes.t, a[:, i]) for i in range(n)], axis=1)  # noqa: E731
        deflection = self.model_deflection(fb.q) + interp(solution.x[:, :, DEFLECTION])
        inclination = interp(solution.x[:, :, THETA])
        std = interp(solution.deflection_std)
        return Estimates(fb.t.copy(), inclination, deflection, std, fb.valid.copy())
