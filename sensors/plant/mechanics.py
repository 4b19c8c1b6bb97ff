"""Mechanical parameters of the simulated flexible arm, and the default rig.

Default rig (``paper_mechanics``): the paper's three 1.5 m links as an aluminium square hollow
section 80 x 80 x 4 mm (EN AW-6060 T66, E = 69 GPa, rho = 2700 kg/m^3): A = 1216 mm^2,
I = 1.174e6 mm^4, so EI = 8.10e4 N m^2 and 3.28 kg/m. Joints: motor + planetary gearbox
(ratio 160) of 8 / 7 / 6 kg with torsional stiffness 6.0e4 / 4.0e4 / 2.5e4 N m/rad (typical
for precision planetary gearboxes of the torque class each joint needs), motor rotor inertias
1.5e-4 / 1.0e-4 / 0.6e-4 kg m^2, viscous friction 20 / 10 / 5 N m s/rad at the joint, 5 kg
payload, 1.5 % structural damping.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from estimation.robot import JointMechanics, LinkMechanics, Mechanics


def _square_tube(side_m: float, wall_m: float, E_Pa: float, rho_kg_m3: float) -> tuple[float, float]:
    """(EI [N m^2], mass per length [kg/m]) of a square hollow section."""
    inner = side_m - 2 * wall_m
    area = side_m**2 - inner**2
    second_moment = (side_m**4 - inner**4) / 12.0
    return E_Pa * second_moment, rho_kg_m3 * area


PROFILE_EI_N_M2, PROFILE_MASS_KG_M = _square_tube(0.080, 0.004, 69e9, 2700.0)
"""Aluminium square hollow section 80 x 80 x 4 mm."""


@dataclass(frozen=True)
class ArmMechanics:
    """Everything the plant needs about the arm's mechanics (SI units, joint-side values)."""

    link_lengths_m: tuple[float, ...] = (1.5, 1.5, 1.5)
    EI_N_m2: tuple[float, ...] = (PROFILE_EI_N_M2,) * 3
    """Bending stiffness of each link [N m^2]."""
    mass_per_length_kg_m: tuple[float, ...] = (PROFILE_MASS_KG_M,) * 3
    joint_mass_kg: tuple[float, ...] = (8.0, 7.0, 6.0)
    """Motor + gearbox mass of joint i, at the root of link i [kg]."""
    joint_stiffness_N_m_rad: tuple[float, ...] = (6.0e4, 4.0e4, 2.5e4)
    """Gearbox torsional stiffness between encoder (motor side) and link [N m/rad]."""
    gear_ratio: tuple[float, ...] = (160.0, 160.0, 160.0)
    motor_inertia_kg_m2: tuple[float, ...] = (1.5e-4, 1.0e-4, 0.6e-4)
    """Rotor inertia on the motor shaft [kg m^2]; reflected: J N^2."""
    joint_friction_N_m_s_rad: tuple[float, ...] = (20.0, 10.0, 5.0)
    """Viscous friction at the joint (motor side) [N m s/rad]."""
    payload_kg: float = 5.0
    """Point mass at the tip of the last link [kg]."""
    damping_ratio: float = 0.015
    """Structural damping: the first bending mode of each link and each gearbox spring."""
    gravity_m_s2: float = 9.81
    ritz_terms: int = 3
    """Power-series terms per link, (x/L)^2 .. (x/L)^(m+1); 3 makes tip force, tip moment and
    uniform load statically exact."""
    quadrature_points: int = 6
    """Gauss points per link for the distributed mass."""
    extra: dict = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        n = len(self.link_lengths_m)
        for name in ("EI_N_m2", "mass_per_length_kg_m", "joint_mass_kg", "joint_stiffness_N_m_rad",
                     "gear_ratio", "motor_inertia_kg_m2", "joint_friction_N_m_s_rad"):
            values = getattr(self, name)
            if len(values) != n:
                raise ValueError(f"{name}: expected {n} values, got {len(values)}")
            if any(not math.isfinite(v) or v < 0 for v in values):
                raise ValueError(f"{name}: expected non-negative finite values, got {values}")
        for name in ("link_lengths_m", "EI_N_m2", "mass_per_length_kg_m", "joint_stiffness_N_m_rad"):
            if any(v <= 0 for v in getattr(self, name)):
                raise ValueError(f"{name}: expected positive values, got {getattr(self, name)}")
        if self.payload_kg < 0 or not 0 <= self.damping_ratio < 1:
            raise ValueError("payload_kg must be >= 0 and damping_ratio in [0, 1)")

    @property
    def n_links(self) -> int:
        return len(self.link_lengths_m)

    @property
    def reflected_motor_inertia_kg_m2(self) -> tuple[float, ...]:
        """Rotor inertia seen at the joint, J N^2 [kg m^2]."""
        return tuple(j * r**2 for j, r in zip(self.motor_inertia_kg_m2, self.gear_ratio, strict=True))

    def distal_inertia_kg_m2(self, i: int) -> float:
        """Rigid inertia about joint i (0-based) of links i.., distal joint masses and payload,
        arm stretched straight [kg m^2]."""
        total, start = 0.0, 0.0
        for k in range(i, self.n_links):
            L, mu = self.link_lengths_m[k], self.mass_per_length_kg_m[k]
            total += mu * ((start + L) ** 3 - start**3) / 3.0
            if k > i:
                total += self.joint_mass_kg[k] * start**2
            start += L
        return total + self.payload_kg * start**2

    @classmethod
    def from_robot(cls, robot) -> ArmMechanics:
        """The mechanics a recording's robot model carries (DESIGN.md ``mechanics`` plus the
        plant's extra keys; rotor data default to the rig's when absent)."""
        m = robot.mechanics
        if m is None:
            raise ValueError("robot model has no mechanics")
        n = robot.n_links
        default = cls()
        extra = dict(m.extra)

        def per_joint(key: str, fallback: tuple[float, ...]) -> tuple[float, ...]:
            values = extra.get(key, fallback[:n] if len(fallback) >= n else (fallback[0],) * n)
            return tuple(float(v) for v in values)

        return cls(
            link_lengths_m=tuple(float(x) for x in robot.link_lengths_m),
            EI_N_m2=tuple(link.EI_N_m2 for link in m.links),
            mass_per_length_kg_m=tuple(link.mass_per_length_kg_m for link in m.links),
            joint_mass_kg=tuple(j.mass_kg for j in m.joints),
            joint_stiffness_N_m_rad=tuple(j.stiffness_N_m_rad for j in m.joints),
            gear_ratio=per_joint("gear_ratio", default.gear_ratio),
            motor_inertia_kg_m2=per_joint("motor_inertia_kg_m2", default.motor_inertia_kg_m2),
            joint_friction_N_m_s_rad=per_joint("joint_friction_N_m_s_rad", default.joint_friction_N_m_s_rad),
            payload_kg=m.payload_kg,
            damping_ratio=float(extra.get("damping_ratio", default.damping_ratio)),
            gravity_m_s2=robot.gravity_m_s2)

    def with_payload(self, payload_kg: float) -> ArmMechanics:
        return replace(self, payload_kg=payload_kg)

    def stiff(self, factor: float) -> ArmMechanics:
        """The same arm with links and gearboxes ``factor`` times stiffer (rigid limit checks)."""
        return replace(self, EI_N_m2=tuple(v * factor for v in self.EI_N_m2),
                       joint_stiffness_N_m_rad=tuple(v * factor for v in self.joint_stiffness_N_m_rad))

    def to_recording(self) -> Mechanics:
        """The DESIGN.md ``mechanics`` block (plus the plant's extra parameters)."""
        return Mechanics(
            links=tuple(LinkMechanics(e, m) for e, m in zip(self.EI_N_m2, self.mass_per_length_kg_m,
                                                            strict=True)),
            joints=tuple(JointMechanics(m, k) for m, k in zip(self.joint_mass_kg,
                                                              self.joint_stiffness_N_m_rad, strict=True)),
            payload_kg=self.payload_kg,
            extra={"gear_ratio": list(self.gear_ratio),
                   "motor_inertia_kg_m2": list(self.motor_inertia_kg_m2),
                   "joint_friction_N_m_s_rad": list(self.joint_friction_N_m_s_rad),
                   "damping_ratio": self.damping_ratio, **self.extra})


def paper_mechanics(payload_kg: float = 5.0) -> ArmMechanics:
    """The default rig (module docstring) with the given payload."""
    return ArmMechanics(payload_kg=payload_kg)
