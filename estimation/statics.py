"""Static shape of a planar serial arm of Euler-Bernoulli links on torsional joints under gravity.

Geometry (the simulated plant's, ``docs/design.md``, "From deflection to the tool"): joint j's spring turns
link j by ``joint_rad`` beyond its encoder angle; link j then bends as a cantilever clamped at its
root, its points displaced transversely in the root-tangent frame, w_j(x) for 0 <= x <= L_j; link
j + 1 starts at link j's tip displacement and along its tip slope. The absolute angle of link j's
root tangent is

    phi_j = sum_{k<=j} (q_k + joint_k) + sum_{k<j} w_k'(L_k).

Loads (gravity along -y, moments counter-clockwise positive): on link j a transverse distributed
load p_j = -mu_j g cos phi_j, a transverse tip force F_j = -W_j g cos phi_j (W_j: everything
beyond the tip: the next joints' motors, the distal links, the payload) and a tip moment M_j, the
moment about the tip of everything distal. The moment about joint j of everything from link j on,
taken on the deflected pose, is

    tau_j = -g [mu_j (cos phi_j L_j^2 / 2 - sin phi_j A_j) + W_j (cos phi_j L_j - sin phi_j w_j(L_j))]
            + M_j,      M_j = tau_{j+1},  M_n = 0,

with A_j = int_0^L w_j the link's deflection area; the spring turns the link by joint_j =
tau_j / k_j. *First order* takes the loads on the undeformed pose (phi = Q = q_1 + .. + q_j,
w = 0): everything is then linear in cos Q (``sag_matrix``). ``order=2`` evaluates them on the
deflected pose by fixed-point iteration (each pass gains a factor of about the sag in rad).

The per-link *deflection* every estimator outputs is eq (4) at the IMUs, theta_i - theta_{i-1}
- q_i with theta_i = phi_i + w_i'(x_i) at IMU station x_i = L_i + r_x:

    dq_i = joint_i + w_i'(x_i) + w_{i-1}'(L_{i-1}) - w_{i-1}'(x_{i-1})          (``imu_deflection``)

A *shape fit* (``fit_shape``) makes a model shape agree with a measured dq. Mass layout as in
``Mechanics``: a joint's motor at the root of its link, the payload a point mass at the last tip.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from flexsag.estimation.robot import RobotModel

SHAPE_FITS = ("joint", "moment", "scale")
"""The shape fits of ``fit_shape`` (its docstring says what each assumes)."""
DEFAULT_FIT = "moment"
"""The fit used unless told otherwise. Compared by ``benchmarks/scripts/shape_fits.py`` on the shipped
recordings (settled reflector prediction): all three agree where the model is the plant's
(the residual is then the estimator's small error); with a wrong model (links 15 % softer,
joints 15 % stiffer, payload 20 % heavier) ``moment`` is the best or within 0.05 mm of it on
every recording (paper-exp-5s, true deflection: joint 1.17, moment 0.76, scale 0.82 mm), as
a payload or mass error is a tip moment; ``scale`` is ill posed where a link's own deflection
vanishes."""
MAX_SCALE_CHANGE = 1.0
"""The ``scale`` fit changes a link's compliance by at most this fraction (0 .. 2x the model)."""


# -- Euler-Bernoulli cantilever under a uniform load p, a tip force F and a tip moment M ---------

def beam_slope_rad(EI_N_m2, L_m, p_N_m, F_N, M_N_m, x_m) -> np.ndarray:
    """w'(x) = [p (L^3 - (L - x)^3) / 6 + F (L^2 - (L - x)^2) / 2 + M x] / EI, the integral of the
    bending moment M(s) = p (L - s)^2 / 2 + F (L - s) + M from the clamped root (0 <= x <= L)."""
    r = L_m - x_m
    return (p_N_m * (L_m**3 - r**3) / 6.0 + F_N * (L_m**2 - r**2) / 2.0 + M_N_m * x_m) / EI_N_m2


def beam_displacement_m(EI_N_m2, L_m, p_N_m, F_N, M_N_m, x_m) -> np.ndarray:
    """w(x) = [p (L^3 x / 6 - (L^4 - (L - x)^4) / 24) + F (L^2 x / 2 - (L^3 - (L - x)^3) / 6)
    + M x^2 / 2] / EI; at the tip p L^4 / 8EI, F L^3 / 3EI, M L^2 / 2EI (the textbook cases)."""
    r = L_m - x_m
    return (p_N_m * (L_m**3 * x_m / 6.0 - (L_m**4 - r**4) / 24.0)
            + F_N * (L_m**2 * x_m / 2.0 - (L_m**3 - r**3) / 6.0) + M_N_m * x_m**2 / 2.0) / EI_N_m2


def beam_area_m2(EI_N_m2, L_m, p_N_m, F_N, M_N_m) -> np.ndarray:
    """A = int_0^L w dx = (p L^5 / 20 + F L^4 / 8 + M L^3 / 6) / EI."""
    return (p_N_m * L_m**5 / 20.0 + F_N * L_m**4 / 8.0 + M_N_m * L_m**3 / 6.0) / EI_N_m2


@dataclass(frozen=True)
class StaticShape:
    """The arm's static shape: per link (..., n) the joint-spring rotation [rad] and the loads of
    its cantilever (distributed transverse load [N/m], tip force [N], tip moment [N m]), with the
    links' bending stiffness and length (n,). Displacement and slope follow in closed form."""

    joint_rad: np.ndarray
    load_N_m: np.ndarray
    tip_force_N: np.ndarray
    tip_moment_N_m: np.ndarray
    EI_N_m2: np.ndarray
    length_m: np.ndarray

    def _loads(self):
        return self.EI_N_m2, self.length_m, self.load_N_m, self.tip_force_N, self.tip_moment_N_m

    def displacement_m(self, x_m) -> np.ndarray:
        """Transverse displacement w_j(x_j) (..., n) [m] at distance x (n,) from each link's root."""
        return beam_displacement_m(*self._loads(), np.clip(x_m, 0.0, self.length_m))

    def slope_rad(self, x_m) -> np.ndarray:
        """Slope w_j'(x_j) (..., n) [rad] at distance x (n,) from each link's root."""
        return beam_slope_rad(*self._loads(), np.clip(x_m, 0.0, self.length_m))

    def area_m2(self) -> np.ndarray:
        """Deflection area A_j = int_0^L w_j (..., n) [m^2]."""
        return beam_area_m2(*self._loads())

    def tip_slope_rad(self) -> np.ndarray:
        """w_j'(L_j) (..., n) [rad]."""
        return beam_slope_rad(*self._loads(), self.length_m)

    def tip_displacement_m(self) -> np.ndarray:
        """w_j(L_j) (..., n) [m]."""
        return beam_displacement_m(*self._loads(), self.length_m)

    def root_angles_rad(self, q_rad: np.ndarray) -> np.ndarray:
        """phi_j (..., n) [rad]: absolute angle of each link's root tangent (module docstring)."""
        turn = np.asarray(q_rad, dtype=float) + self.joint_rad
        previous_tips = np.concatenate([np.zeros_like(turn[..., :1]), self.tip_slope_rad()[..., :-1]],
                                       axis=-1)
        return np.cumsum(turn + previous_tips, axis=-1)

    def scaled(self, joint_scale, bending_scale) -> StaticShape:
        """The shape with each link's spring rotation and beam loads scaled (..., n)."""
        return replace(self, joint_rad=self.joint_rad * joint_scale,
                       load_N_m=self.load_N_m * bending_scale,
                       tip_force_N=self.tip_force_N * bending_scale,
                       tip_moment_N_m=self.tip_moment_N_m * bending_scale)

    def plus(self, joint_rad=0.0, tip_moment_N_m=0.0) -> StaticShape:
        """The shape with per-link spring rotations and tip moments (..., n) added."""
        return replace(self, joint_rad=self.joint_rad + joint_rad,
                       tip_moment_N_m=self.tip_moment_N_m + tip_moment_N_m)


def _mechanics(robot: RobotModel):
    """(EI, mass per length, joint stiffness, distal masses W), arrays (n,), computed once per
    robot model (the model is immutable)."""
    cached = robot.__dict__.get("_statics_arrays")
    if cached is not None:
        return cached
    if robot.mechanics is None:
        raise ValueError("the robot model has no mechanics: the static shape needs EI, masses "
                         "and joint stiffness (recording.json 'mechanics')")
    mech = robot.mechanics
    EI = np.array([m.EI_N_m2 for m in mech.links])
    mu = np.array([m.mass_per_length_kg_m for m in mech.links])
    k = np.array([j.stiffness_N_m_rad for j in mech.joints])
    arrays = (EI, mu, k, distal_masses_kg(robot))
    robot.__dict__["_statics_arrays"] = arrays  # as functools.cached_property stores its value
    return arrays


def distal_masses_kg(robot: RobotModel) -> np.ndarray:
    """W_j: mass beyond the tip of each link [kg] (n,)."""
    mech = robot.mechanics
    n = robot.n_links
    link_mass = np.array([m.mass_per_length_kg_m for m in mech.links]) * robot.link_lengths_m
    tip = np.array([mech.joints[j + 1].mass_kg for j in range(n - 1)] + [mech.payload_kg])
    carried = tip + link_mass
    return tip + np.concatenate([np.cumsum(carried[::-1])[::-1][1:], [0.0]])


def imu_stations_m(robot: RobotModel) -> np.ndarray:
    """x_i = L_i + r_x: each IMU's distance from its link's root along the link (n,) [m]."""
    return robot.link_lengths_m + robot.imu_positions_m[:, 0]


def joint_torques_N_m(robot: RobotModel, cos_phi: np.ndarray, sin_phi: np.ndarray,
                      tip_displacement_m: np.ndarray, area_m2: np.ndarray) -> np.ndarray:
    """tau_j (..., n) [N m]: moment about joint j of everything from link j on, by the backward
    recursion of the module docstring from the root-tangent angles and the links' tip
    displacement and deflection area (zero for first order)."""
    _, mu, _, W = _mechanics(robot)
    g, L = robot.gravity_m_s2, robot.link_lengths_m
    own = -g * (mu * (cos_phi * L**2 / 2.0 - sin_phi * area_m2)
                + W * (cos_phi * L - sin_phi * tip_displacement_m))
    tau = np.empty_like(own)
    distal = np.zeros_like(own[..., 0])
    for j in range(robot.n_links - 1, -1, -1):
        distal = own[..., j] + distal
        tau[..., j] = distal
    return tau


def shape_from_pose(robot: RobotModel, cos_phi: np.ndarray, sin_phi: np.ndarray,
                    previous: StaticShape | None = None) -> StaticShape:
    """The shape whose loads are gravity's on links at root-tangent angles phi, with the
    displacement terms of ``previous`` (None: first order, w = 0)."""
    EI, mu, k, W = _mechanics(robot)
    g, L = robot.gravity_m_s2, robot.link_lengths_m
    zeros = np.zeros_like(cos_phi)
    tip_w = zeros if previous is None else previous.tip_displacement_m()
    area = zeros if previous is None else previous.area_m2()
    tau = joint_torques_N_m(robot, cos_phi, sin_phi, tip_w, area)
    tip_moment = np.concatenate([tau[..., 1:], zeros[..., :1]], axis=-1)
    return StaticShape(joint_rad=tau / k, load_N_m=-mu * g * cos_phi, tip_force_N=-W * g * cos_phi,
                       tip_moment_N_m=tip_moment, EI_N_m2=EI, length_m=L)


def static_shape(robot: RobotModel, q_rad: np.ndarray, order: int = 1, tol_rad: float = 1e-12,
                 max_iter: int = 30, start: StaticShape | None = None,
                 passes: int | None = None) -> StaticShape:
    """The static shape at encoder angles q (..., n): first order (loads on the undeformed pose),
    or ``order=2``: loads on the deflected pose, iterated until the root angles move less than
    ``tol_rad`` (each pass gains a factor of about ten on the paper's arm), from the first-order
    shape or from ``start``, a shape at a nearby pose. ``passes``: exactly that many passes and
    no convergence test, for a controller that tracks the fixed point from its last shape."""
    if order not in (1, 2):
        raise ValueError(f"order: expected 1 or 2, got {order!r}")
    q_rad = joint_array(robot, q_rad, "q_rad")
    Q = np.cumsum(q_rad, axis=-1)
    if order == 2 and start is not None:
        Q = start.root_angles_rad(q_rad)
    shape = shape_from_pose(robot, np.cos(Q), np.sin(Q), start if order == 2 else None)
    if order == 1:
        return shape
    phi = Q
    for _ in range(max_iter if passes is None else passes):
        phi_new = shape.root_angles_rad(q_rad)
        shape = shape_from_pose(robot, np.cos(phi_new), np.sin(phi_new), shape)
        if passes is None and np.all(np.abs(phi_new - phi) < tol_rad):
            return shape
        phi = phi_new
    if passes is not None:
        return shape
    raise RuntimeError(f"static_shape: second-order iteration did not converge in {max_iter} "
                       f"passes (last change {np.abs(phi_new - phi).max():.2e} rad)")


def imu_deflection(robot: RobotModel, shape: StaticShape) -> np.ndarray:
    """Eq (4) of a shape at the IMUs, dq_i (..., n) [rad] (module docstring)."""
    x = imu_stations_m(robot)
    own = shape.joint_rad + shape.slope_rad(x)
    beyond_imu = shape.tip_slope_rad() - shape.slope_rad(x)
    return own + np.concatenate([np.zeros_like(own[..., :1]), beyond_imu[..., :-1]], axis=-1)


def sag_matrix(robot: RobotModel) -> np.ndarray:
    """A (n, n) [rad]: first-order cumulative static deflection at each IMU, S = A @ cos(Q),
    S_i = theta_i - Q_i = dq_1 + .. + dq_i. Requires ``robot.mechanics``."""
    n = robot.n_links
    unit = np.eye(n)  # column k: cos Q_k = 1, every other cos Q zero
    shape = shape_from_pose(robot, unit, np.zeros((n, n)))
    return np.cumsum(imu_deflection(robot, shape), axis=-1).T


def sag_relative_sigma(robot: RobotModel, uncalibrated: float) -> float:
    """The relative 1-sigma of ``sag_matrix`` that ``robot``'s description states [-]: the largest
    of its calibration's 1-sigma of the compliance scales and of the payload relative to its mass
    (``flexsag calibrate``), none for a description of the rig as it is (``"source": "truth"``,
    ``Recording.true_robot``), ``uncalibrated`` otherwise (no calibration, or one that did not
    identify the mechanics)."""
    calibration = robot.calibration or {}
    if calibration.get("source") == "truth":
        return 0.0
    sigma = calibration.get("sigma", {})
    relative = [v for k, v in sigma.items() if k.endswith(".compliance")]
    if not relative:
        return uncalibrated
    payload = robot.mechanics.payload_kg if robot.mechanics is not None else 0.0
    if "payload_kg" in sigma and payload > 0:
        relative.append(sigma["payload_kg"] / payload)
    return float(max(relative))


def static_sag(robot: RobotModel, q_rad: np.ndarray) -> np.ndarray:
    """Cumulative first-order static deflection S (..., n) [rad] at encoder angles q (..., n)."""
    Q = np.cumsum(np.asarray(q_rad, dtype=float), axis=-1)
    return np.cos(Q) @ sag_matrix(robot).T


# -- shape fit ---------------------------------------------------------------------------------

def fit_shape(robot: RobotModel, model: StaticShape, deflection_rad: np.ndarray,
              fit: str = DEFAULT_FIT) -> StaticShape:
    """The model shape changed per link so that its eq (4) at the IMUs equals the measured
    ``deflection_rad`` (..., n) exactly. Link i's measured dq_i fixes link i's change once link
    i - 1's is known (dq_i also holds link i - 1's slope between its IMU and tip), so each fit is
    solved link by link:

    * ``joint``: the residual is a rotation at joint i (the model's bending kept): the link moves
      rigidly, the tip by the residual times the link length.
    * ``moment``: the residual is an extra moment at link i's tip, Delta M_i (as a payload or
      mass error gives), turning joint spring and beam by their compliances:
      dq_i - dq_i,model = Delta M_i (1/k_i + x_i / EI_i) + Delta M_{i-1} (L_{i-1} - x_{i-1}) / EI_{i-1}.
      Always well posed (the compliance is positive).
    * ``scale``: link i's spring rotation and bending are scaled by one factor s_i (a stiffness
      error). Ill posed where the model's own deflection of the link vanishes (a link along
      gravity with nothing distal): s_i is kept within 1 +- ``MAX_SCALE_CHANGE`` and what that
      leaves goes to the joint, as in ``joint``.
    """
    if fit not in SHAPE_FITS:
        raise ValueError(f"fit: expected one of {SHAPE_FITS}, got {fit!r}")
    deflection_rad = joint_array(robot, deflection_rad, "deflection_rad")
    if not np.all(np.isfinite(deflection_rad)):
        raise ValueError("deflection_rad: not finite (an invalid estimate cannot place the arm)")
    residual = deflection_rad - imu_deflection(robot, model)
    if fit == "joint":
        return model.plus(joint_rad=residual)
    x, L, EI = imu_stations_m(robot), model.length_m, model.EI_N_m2
    if fit == "moment":
        _, _, k, _ = _mechanics(robot)
        own, beyond = 1.0 / k + x / EI, (L - x) / EI
        moment = np.zeros_like(residual)
        for i in range(robot.n_links):
            carried = moment[..., i - 1] * beyond[i - 1] if i else 0.0
            moment[..., i] = (residual[..., i] - carried) / own[i]
        return model.plus(joint_rad=moment / k, tip_moment_N_m=moment)
    own = model.joint_rad + model.slope_rad(x)
    beyond = model.tip_slope_rad() - model.slope_rad(x)
    change, rest = np.zeros_like(residual), np.zeros_like(residual)
    for i in range(robot.n_links):
        wanted = residual[..., i] - (change[..., i - 1] * beyond[..., i - 1] if i else 0.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(own[..., i] != 0.0, wanted / own[..., i], 0.0)
        change[..., i] = np.clip(ratio, -MAX_SCALE_CHANGE, MAX_SCALE_CHANGE)
        rest[..., i] = wanted - change[..., i] * own[..., i]
    scale = 1.0 + change
    return model.scaled(scale, scale).plus(joint_rad=rest)


def fitted_shape(robot: RobotModel, q_rad: np.ndarray, deflection_rad: np.ndarray,
                 fit: str = DEFAULT_FIT, order: int = 2) -> StaticShape:
    """The shape of the arm at encoder angles q whose eq (4) at the IMUs is ``deflection_rad``:
    the mechanics' shape (``static_shape``) made consistent by ``fit_shape``."""
    return fit_shape(robot, static_shape(robot, q_rad, order), deflection_rad, fit)


def joint_array(robot: RobotModel, values, name: str) -> np.ndarray:
    """``values`` as a float array of shape (..., n), or a ``ValueError`` naming it."""
    arr = np.asarray(values, dtype=float)
    if arr.shape[-1:] != (robot.n_links,):
        raise ValueError(f"{name}: expected shape (..., {robot.n_links}), got {arr.shape}")
    return arr
