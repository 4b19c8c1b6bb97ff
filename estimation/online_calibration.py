"""Calibration from ordinary motion, while a stream runs (docs/calibration.md).

The same IMU-only problem as ``flexsag calibrate`` (``estimation.calibration``: per IMU the
in-plane accelerometer bias, the mount about the joint axis and the gyro bias; the compliance
scales and the payload), over the rests a stream passes through on its own: every stretch where
the joints stand still long enough is a rest, every stretch between two is a move whose gyro
integral ties the rests' inclinations together. ``RestCollector`` finds the rests of a stream as
``find_rests`` finds them in the whole recording.

``OnlineCalibration`` reviews each new rest (``review``): a rest where the arm still rings is left
out (``Rest.rings``); a still one tests the solution in use and the newest solution on it (a rest
they were not solved on: ``calibration_checks.prediction_test``), and joins the rests of the next
solve, at most ``max_rests`` of them (``prune``), so that a solve's cost is bounded however long
the stream runs. A solution is adopted only once it passed the fit and prior tests and a later
rest confirmed it; the solution in use is withdrawn (back to the nominal description, the solves
starting again from that rest) when a later rest contradicts it; the user of a solution checks
it at its pose first (``usable_at``). The report says after how many moves each value was first
determined (``Calibration.undetermined``: its data-only 1-sigma below half its prior's) and why
the solution in use is in use, or none is.

A review's solve is the batch problem of ``calibrate_rests`` (a few hundred ms for a dozen rests
here), so online it runs in a child process (``background=True``, ``SolverProcess``), never in
the caller's control period.
"""

from __future__ import annotations

import concurrent.futures
import copy
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from flexsag.estimation import calibration_checks as checks
from flexsag.estimation.calibration import (
    Calibration,
    CalibrationParams,
    Rest,
    calibrate_rests,
    is_still,
    rest_length,
    rest_of_window,
    rest_signals,
)
from flexsag.estimation.interface import Frame
from flexsag.estimation.robot import RobotModel
from flexsag.processes import ChildProcess, serve


@dataclass
class _Stretch:
    """The still stretch the stream is in: its first stamp and its frames' columns so far
    (stamps, encoder angles, in-plane force in the link frames, gyro angle, validity), and
    whether it passed ``max_rest_s`` (its rest is out; the rest of it is not kept)."""

    t0_s: float
    columns: list[tuple[np.ndarray, ...]] = field(default_factory=list)
    full: bool = False

    def arrays(self) -> tuple[np.ndarray, ...]:
        return tuple(np.concatenate(c) for c in zip(*self.columns, strict=True))


class RestCollector:
    """The rests of a frame stream: ``add`` frames in time order, ``flush`` at the end. Frames
    are processed ``chunk`` at a time (vectorised); a still stretch's frames are kept until it
    ends or reaches ``max_rest_s``. The rests equal ``find_rests`` on the whole recording."""

    def __init__(self, robot: RobotModel, params: CalibrationParams | None = None,
                 recording: int = 0, chunk: int = 64) -> None:
        self.robot, self.recording, self.chunk = robot, recording, chunk
        self.params = params or CalibrationParams()
        self.rests: list[Rest] = []
        self._pending: list[Frame] = []
        self._carry: tuple[float, np.ndarray, np.ndarray] | None = None
        self._stretch: _Stretch | None = None
        self._t_last = -np.inf

    @property
    def still_since_s(self) -> float | None:
        """When the still stretch the stream is in began [s] (None in motion)."""
        return None if self._stretch is None else self._stretch.t0_s

    @property
    def still_for_s(self) -> float:
        """How long the arm had stood still at the newest processed frame [s] (0 in motion)."""
        return 0.0 if self._stretch is None else self._t_last - self._stretch.t0_s

    def add(self, frame: Frame) -> list[Rest]:
        """Take one frame; the rests it completes (usually none)."""
        self._pending.append(frame)
        return self._process() if len(self._pending) >= self.chunk else []

    def flush(self) -> list[Rest]:
        """Process what is buffered and end the open still stretch (the stream's end)."""
        new = self._process()
        closed = self._close()
        self.rests += closed
        return new + closed

    def break_stream(self) -> list[Rest]:
        """A break in the stream (``StreamBreaks``: a gap, a pose jump): what is buffered is
        processed and the open still stretch ends; what follows counts as another recording (its
        gyro angle does not carry across, so no gyro factor joins rests across the break)."""
        new = self.flush()
        self._carry = None
        self.recording += 1
        return new

    def _process(self) -> list[Rest]:
        frames, self._pending = self._pending, []
        if not frames:
            return []
        t = np.array([f.t for f in frames])
        q = np.stack([f.q for f in frames])
        qd = np.stack([f.qd for f in frames])
        angle, force, valid, self._carry = rest_signals(
            self.robot, t, qd, np.stack([f.gyro for f in frames]), np.stack([f.acc for f in frames]),
            np.stack([f.valid for f in frames]), self._carry)
        still = is_still(qd, self.params)
        self._t_last = float(t[-1])
        changes = np.flatnonzero(np.diff(still.astype(int))) + 1
        new: list[Rest] = []
        for a, b in zip(np.r_[0, changes], np.r_[changes, len(t)], strict=True):
            if not still[a]:
                new += self._close()
                continue
            if self._stretch is None:
                self._stretch = _Stretch(float(t[a]))
            if not self._stretch.full:
                self._stretch.columns.append((t[a:b], q[a:b], force[a:b], angle[a:b], valid[a:b]))
                if t[b - 1] > self._stretch.t0_s + self.params.max_rest_s:
                    new += self._emit()
                    self._stretch.full = True
        self.rests += new
        return new

    def _close(self) -> list[Rest]:
        """End the still stretch (motion or the stream's end): its rest, if it is one."""
        if self._stretch is None:
            return []
        out = [] if self._stretch.full else self._emit()
        self._stretch = None
        return out

    def _emit(self) -> list[Rest]:
        t, q, force, angle, valid = self._stretch.arrays()
        length = rest_length(t, self.params)
        if length is None:
            return []
        inside = slice(0, length)
        rest = rest_of_window(self.recording, t[inside], q[inside], force[inside], angle[inside],
                              valid[inside], t[0] + self.params.settle_s, self.params)
        return [] if rest is None else [rest]


class SolverProcess:
    """``review`` in a child Python (``flexsag.processes``, ``python -m
    estimation.online_calibration``), one request at a time: the caller's process (its GIL, its
    control period) never runs a solve. The child ends with this object (``close``)."""

    def __init__(self) -> None:
        self._child = ChildProcess("flexsag.estimation.online_calibration")
        self._lock = threading.Lock()

    def submit(self, *args) -> concurrent.futures.Future:
        """Start ``review(*args)`` in the child; its result arrives in the future."""
        future: concurrent.futures.Future = concurrent.futures.Future()

        def exchange() -> None:
            try:
                with self._lock:
                    future.set_result(self._child.exchange(args))
            except Exception as error:  # the solve's own error, or the child's death
                future.set_exception(error)
        threading.Thread(target=exchange, name="online-calibration", daemon=True).start()
        return future

    def close(self) -> None:
        self._child.close()


def prune(rests: Sequence[Rest], max_rests: int) -> list[Rest]:
    """At most ``max_rests`` of ``rests`` (time order): the newest stays, and while there are too
    many, the rest whose encoder-chain inclinations (sum of q up to each link) lie nearest to
    another's (the largest link difference) goes, the older of a pair: it adds least to what the
    spread of inclinations separates (biases from mounts)."""
    rests = list(rests)
    while len(rests) > max_rests:
        chain = np.cumsum([r.q_rad for r in rests], axis=1)
        gap = np.abs(chain[:, None] - chain[None]).max(axis=2)
        np.fill_diagonal(gap, np.inf)
        nearest = gap.min(axis=1)
        nearest[-1] = np.inf
        rests.pop(int(np.argmin(nearest)))
    return rests


@dataclass
class Review:
    """What a still rest does (``review``): the solve on the rests to use (None with fewer than
    two, or when it raised: ``error``), the fit and prior tests' reason against that solve
    (None: it passed), and the prediction test's verdict at the rest on each solution judged."""

    calibration: Calibration | None
    error: str | None
    refused: str | None
    verdicts: list[str | None]


def review(robot: RobotModel, rests: Sequence[Rest], params: CalibrationParams,
           judged: Sequence[Calibration]) -> Review:
    """The work of one still rest, the newest of ``rests``: test each solution of ``judged``
    (solved without it) on it, and solve on ``rests`` (``calibrate_rests``, then
    ``calibration_checks.fit_test`` and ``prior_test``)."""
    verdicts = [checks.prediction_test(c, robot, rests[-1], params) for c in judged]
    if len(rests) < 2:
        return Review(None, None, None, verdicts)
    try:
        calibration = calibrate_rests(robot, rests, params)
    except (RuntimeError, ValueError, ArithmeticError) as error:
        return Review(None, f"{type(error).__name__}: {error}", None, verdicts)
    refused = checks.fit_test(calibration, params) or checks.prior_test(calibration, robot, params)
    return Review(calibration, None, refused, verdicts)


@dataclass
class _Job:
    rest: Rest
    moves: int
    """The stream's moves up to the rest (its rests seen less one)."""
    judged: list[str] = field(default_factory=list)
    """Which solutions ``review`` tests: "latest", "candidate" (those there as it starts)."""


class OnlineCalibration:
    """Calibration of the nominal ``robot`` from the rests a stream passes through (module
    docstring). ``latest`` is the solution in use (None: the nominal description), ``candidate``
    the newest solve waiting for a rest to confirm it; ``report()`` what they determine and why a
    solution is or is not in use. ``background``: the reviews run in a child process, ``poll``
    picks their results up (rests that arrive meanwhile wait their turn); else at once."""

    def __init__(self, robot: RobotModel, params: CalibrationParams | None = None,
                 background: bool = False) -> None:
        self.robot, self.background = robot, background
        self.params = params or CalibrationParams()
        self.collector = RestCollector(robot, self.params)
        self.used: list[Rest] = []
        """The still rests the next solve uses (``prune``: at most ``max_rests``)."""
        self.latest: Calibration | None = None
        self.latest_moves = 0
        """Moves (rests - 1) in the stream when ``latest`` was solved."""
        self.version = 0
        """Counts the changes of ``latest`` (adopted, withdrawn)."""
        self.candidate: Calibration | None = None
        self.candidate_moves = 0
        self.solves = 0
        self.failures: list[str] = []
        """Solves that raised (a degenerate set of rests, a dead child process): their errors."""
        self.determined_after: dict[str, int] = {}
        """Per value, the moves after which a solve first determined it."""
        self.state = "waiting"
        """"waiting" (for rests, or for one that confirms a solution), "adopted", "refused" or
        "withdrawn": the last decision; ``reason`` says why, in words."""
        self.reason = "no still rest yet"
        self.counts = {"ringing_rests": 0, "refused": 0, "adopted": 0, "withdrawn": 0}
        self._queue: list[_Job] = []
        self._solver: SolverProcess | None = None
        self._future: concurrent.futures.Future | None = None
        self._running: _Job | None = None

    def add(self, frame: Frame) -> None:
        """Take one frame (a new rest is reviewed), and pick up a finished review."""
        self._take(self.collector.add(frame))
        if self._future is not None:
            self.poll()

    def break_stream(self) -> None:
        """A break in the stream (``RestCollector.break_stream``)."""
        self._take(self.collector.break_stream())

    def add_rests(self, rests: Sequence[Rest]) -> None:
        """Take rests found elsewhere (``find_rests`` on a recording), one by one, as if they had
        arrived in a stream."""
        for rest in rests:
            self.collector.rests.append(rest)
            self._take([rest])

    def finish(self) -> Calibration | None:
        """End of the stream: the last rest closed and every review waited for."""
        self._take(self.collector.flush())
        self._wait()
        return self.latest

    def poll(self) -> bool:
        """Pick up a finished background review (and start the next); True if ``latest``
        changed."""
        if self._future is None or not self._future.done():
            return False
        future, job, self._future, self._running = self._future, self._running, None, None
        version = self.version
        try:
            result = future.result()
        except Exception as error:  # the child's death: the rest's review is lost
            result = Review(None, f"{type(error).__name__}: {error}", None, [None] * len(job.judged))
        self._apply(job, result)
        self._pump()
        return self.version != version

    def usable_at(self, q_rad: np.ndarray) -> str | None:
        """Why ``latest`` may not be used at the encoder angles ``q_rad``
        (``calibration_checks.pose_test``); None if it may. Also kept as the ``reason``."""
        reason = checks.pose_test(self.latest, self.robot, np.asarray(q_rad, float), self.params)
        if reason is not None:
            self.reason = f"the solution after {self.latest_moves} moves is not used: {reason}"
        return reason

    def report(self) -> dict:
        """The decision (``state``, ``reason``: why the solution in use is in use or none is),
        rests and moves seen, rests in the next solve, ``counts`` (ringing rests left out,
        solutions refused, adopted and withdrawn), solves; the values of the solution in use
        (else of the newest solve) and their 1-sigma (``sigma``), those it determines and leaves
        undetermined, and ``determined_after_moves`` per value (None: not yet)."""
        shown = self.latest or self.candidate
        undetermined = [] if shown is None else list(shown.undetermined)
        names = [] if shown is None else list(shown.values)
        return {"state": self.state, "reason": self.reason, "in_use": self.latest is not None,
                "rests": len(self.collector.rests), "moves": max(len(self.collector.rests) - 1, 0),
                "rests_in_solve": len(self.used), **self.counts,
                "solves": self.solves, "failed_solves": len(self.failures),
                "values": {} if shown is None else dict(shown.values),
                "sigma": {} if shown is None else dict(shown.sigma),
                "determined": [n for n in names if n not in undetermined],
                "undetermined": undetermined,
                "determined_after_moves": {n: self.determined_after.get(n) for n in names}}

    def close(self) -> None:
        """End the solver's child process, if one runs (waiting for its review first)."""
        self._wait()
        if self._solver is not None:
            self._solver.close()
            self._solver = None

    def snapshot(self) -> OnlineCalibration:
        """A copy for ``Estimator.state`` (running reviews are waited for first)."""
        self._wait()
        solver, self._solver = self._solver, None
        try:
            return copy.deepcopy(self)
        finally:
            self._solver = solver

    def _wait(self) -> None:
        """Until no review is running or waiting."""
        while self._future is not None:
            concurrent.futures.wait([self._future])
            self.poll()

    def _take(self, rests: Sequence[Rest]) -> None:
        """New rests: a ringing one is left out (``Rest.rings``), a still one queued for review."""
        for rest in rests:
            if rest.rings(self.params, self.robot.gravity_m_s2):
                self.counts["ringing_rests"] += 1
                if self.latest is None:
                    self.state = "waiting"
                self.reason = (f"the rest at t = {rest.t0_s:.1f}-{rest.t1_s:.1f} s is left out: the arm "
                               f"still rang there ({np.degrees(rest.ringing_rad):.2f} deg at "
                               f"{rest.ringing_hz:.2f} Hz)")
                continue
            self._queue.append(_Job(rest, len(self.collector.rests) - 1))
        self._pump()

    def _pump(self) -> None:
        """Review the queued rests: at once, or the next in the child if none runs there."""
        while self._queue and self._future is None:
            job = self._queue.pop(0)
            job.judged = [name for name in ("latest", "candidate") if getattr(self, name) is not None]
            self.used = prune([*self.used, job.rest], self.params.max_rests)
            args = (self.robot, list(self.used), self.params, [getattr(self, n) for n in job.judged])
            if not self.background:
                self._apply(job, review(*args))
                continue
            if self._solver is None:
                self._solver = SolverProcess()
            self._running, self._future = job, self._solver.submit(*args)

    def _apply(self, job: _Job, result: Review) -> None:
        """A rest's review: withdraw the solution in use if the rest contradicts it (its rests
        described the arm before a change: the solves start again from this rest); else adopt
        the candidate if the rest confirms it; then the new solve is the candidate, unless the
        fit or prior test refuses it."""
        verdicts = dict(zip(job.judged, result.verdicts, strict=True))
        if verdicts.get("latest") is not None:
            self._decide("withdrawn", f"the solution after {self.latest_moves} moves is withdrawn: "
                         f"{verdicts['latest']}")
            self.latest, self.candidate, self.used = None, None, [job.rest]
            self.version += 1
            return
        if "candidate" in verdicts:
            if verdicts["candidate"] is None:
                self.latest, self.latest_moves = self.candidate, self.candidate_moves
                self.version += 1
                self._decide("adopted", f"the solution after {self.latest_moves} moves predicted the "
                             f"rest at t = {job.rest.t0_s:.1f}-{job.rest.t1_s:.1f} s")
            else:
                self._decide("refused", f"the solution after {self.candidate_moves} moves: "
                             f"{verdicts['candidate']}")
            self.candidate = None
        if result.error is not None:
            self.failures.append(f"after {job.moves} moves: {result.error}")
            return
        if result.calibration is None:
            return
        self.solves += 1
        for name in result.calibration.values:
            if name not in result.calibration.undetermined:
                self.determined_after.setdefault(name, job.moves)
        if result.refused is not None:
            self._decide("refused", f"the solution after {job.moves} moves: {result.refused}")
            return
        self.candidate, self.candidate_moves = result.calibration, job.moves
        if self.latest is None:
            self._decide("waiting", f"the solution after {job.moves} moves waits for a rest it was "
                         "not solved on to confirm it")

    def _decide(self, state: str, reason: str) -> None:
        """Record a decision; one about a newer solution leaves an adopted one in use."""
        if state != "waiting":
            self.counts[state] += 1
        if self.latest is not None and state in ("refused", "waiting"):
            self.reason = f"{reason}; the solution after {self.latest_moves} moves stays in use"
            return
        self.state, self.reason = state, reason


__all__ = ["OnlineCalibration", "RestCollector", "Review", "SolverProcess", "prune", "review"]


if __name__ == "__main__":
    from flexsag.estimation import online_calibration  # its Review pickles under the module's name

    serve(lambda args: online_calibration.review(*args))
