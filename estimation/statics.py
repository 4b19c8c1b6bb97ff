"""Static sag of a planar serial arm of Euler-Bernoulli links on torsional joints, closed form.

Small deflections, first order: the gravity moments are taken on the undeformed pose (link i
at absolute angle Q_i = q_1 + .. + q_i from the base x axis, gravity along -y). Along link j,
at distance s from its joint, the moment of everything distal (counter-clockwise positive) is

    M_j(s) = -g [cos Q_j (mu_j (L_j - s)^2 / 2 + W_j (L_j - s)) + G_j],

with W_j the mass beyond the link's tip (the next joint's motor, the distal links, the payload)
and G_j = sum_{k>j} cos Q_k (mu_k L_k^2 / 2 + W_k L_k) its first moment about that tip. The joint
spring turns link j by M_j(0) / k_j and the link's slope grows by the integral of M_j / EI_j.
The cumulative static deflection at IMU i, S_i = theta_i - Q_i, sums both over the links up to
i, taking link i's slope at the IMU. Everything is linear in cos Q_k:

    S = A @ cos(Q),   A (n, n) from ``sag_matrix``.

Mass layout as in ``Mechanics`` (DESIGN.md ``mechanics``): a joint's motor at the root of its
link (so at the tip of the previous one), the payload a point mass at the last link's tip.
Checked against the simulated plant's Ritz model in the tests (cantilever closed forms, and the
plant's own static equilibrium).
"""

from __future__ import annotations

import numpy as np

from estimation.robot import RobotModel


def distal_masses_kg(robot: RobotModel) -> np.ndarray:
    """W_j: mass beyond the tip of each link [kg] (n,)."""
    mech = robot.mechanics
    n = robot.n_links
    link_mass = np.array([m.mass_per_length_kg_m for m in mech.links]) * robot.link_lengths_m
    tip = np.array([mech.joints[j + 1].mass_kg for j in range(n - 1)] + [mech.payload_kg])
    carried = tip + link_mass
    return tip + np.concatenate([np.cumsum(carried[::-1])[::-1][1:], [0.0]])


def sag_matrix(robot: RobotModel) -> np.ndarray:
    """A (n, n) [rad]: cumulative static deflection at each IMU S = A @ cos(Q) (module docstring).

    Requires ``robot.mechanics``."""
    if robot.mechanics is None:
        raise ValueError("sag_matrix: the robot model has no mechanics")
    mech, n, g = robot.mechanics, robot.n_links, robot.gravity_m_s2
    L = robot.link_lengths_m
    mu = np.array([m.mass_per_length_kg_m for m in mech.links])
    EI = np.array([m.EI_N_m2 for m in mech.links])
    k = np.array([j.stiffness_N_m_rad for j in mech.joints])
    W = distal_masses_kg(robot)
    x_imu = L + robot.imu_positions_m[:, 0]
    # own[j] multiplies cos Q_j in G_{j-1}: the first moment of link j and what it carries
    own = mu * L**2 / 2.0 + W * L
    # rotation of link j at distance x from its joint per unit cos Q_j (own moment) and per unit
    # G_j (the distal links' moment), joint spring included
    def own_term(j: int, x: float) -> float:
        Lj = L[j]
        integral = mu[j] * (Lj**3 - (Lj - x) ** 3) / 6.0 + W[j] * (Lj**2 - (Lj - x) ** 2) / 2.0
        return -g * (integral / EI[j] + (mu[j] * Lj**2 / 2.0 + W[j] * Lj) / k[j])

    def distal_term(j: int, x: float) -> float:
        return -g * (x / EI[j] + 1.0 / k[j])

    A = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1):
            x = x_imu[j] if j == i else L[j]
            A[i, j] += own_term(j, x)
            A[i, j + 1:] += distal_term(j, x) * own[j + 1:]
    return A


def static_sag(robot: RobotModel, q_rad: np.ndarray) -> np.ndarray:
    """Cumulative static deflection S (..., n) [rad] at encoder angles q (..., n)."""
    Q = np.cumsum(np.asarray(q_rad, dtype=float), axis=-1)
    return np.cos(Q) @ sag_matrix(robot).T
