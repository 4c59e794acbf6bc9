"""UR5 (CB3) parameters: the one source of truth for every model of the arm.

Kinematics and masses/centres of mass are Universal Robots' published values
("DH parameters for calculations of kinematics and dynamics", Universal Robots support
article, UR5 table; standard Denavit-Hartenberg convention, link frame i after joint i):

    T_{i-1,i} = Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i)

UR does not publish link inertia tensors for the UR5. They are approximated here as
solid cylinders of the published mass spanning each link's housing (radius, length and
axis below, in the DH frame of that link, about its centre of mass). Torque limits are the
UR5 joint torque ratings (size-3 joints 150 N m, size-1 wrist joints 28 N m).

The rotor armature is the reflected rotor inertia ``J_rotor * N^2`` with a harmonic-drive
ratio N = 101 and rotor inertias of ~1.2e-5 kg m^2 (size 3) and ~4e-6 kg m^2 (size 1);
viscous damping is small, as in a real back-drivable strain-wave joint under torque control.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from harvestvs.transforms import Array, make_T, rot_x, rot_z

PI = float(np.pi)


@dataclass(frozen=True)
class LinkInertia:
    """Inertial parameters of one link in its DH frame.

    mass [kg]; com [m] in the DH frame of the link; inertia [kg m^2] about the com,
    axes parallel to the DH frame.
    """

    mass: float
    com: tuple[float, ...]
    inertia: tuple[tuple[float, ...], ...]

    def inertia_matrix(self) -> Array:
        return np.asarray(self.inertia, dtype=float)


def _cylinder_inertia(mass: float, radius: float, length: float, axis: int) -> tuple[tuple[float, ...], ...]:
    """Solid cylinder about its centre: axial ``m r^2 / 2``, transverse ``m (3 r^2 + L^2) / 12``."""
    axial = 0.5 * mass * radius**2
    trans = mass * (3.0 * radius**2 + length**2) / 12.0
    diag = [trans, trans, trans]
    diag[axis] = axial
    return tuple(tuple(float(diag[i]) if i == j else 0.0 for j in range(3)) for i in range(3))


_MASS = (3.7, 8.393, 2.33, 1.219, 1.219, 0.1879)
_COM = (
    (0.0, -0.02561, 0.00193),
    (0.2125, 0.0, 0.11336),
    (0.15, 0.0, 0.0265),
    (0.0, -0.0018, 0.01634),
    (0.0, 0.0018, 0.01634),
    (0.0, 0.0, -0.001159),
)
# (radius [m], length [m], axis in the DH frame) of the cylinder approximating each link
_CYL = ((0.06, 0.15, 1), (0.054, 0.425, 0), (0.04, 0.392, 0), (0.045, 0.12, 1), (0.045, 0.12, 1), (0.0375, 0.03, 2))


@dataclass(frozen=True)
class UR5Params:
    """Universal Robots UR5 parameters (SI units)."""

    d: tuple[float, ...] = (0.089159, 0.0, 0.0, 0.10915, 0.09465, 0.0823)
    a: tuple[float, ...] = (0.0, -0.425, -0.39225, 0.0, 0.0, 0.0)
    alpha: tuple[float, ...] = (PI / 2, 0.0, 0.0, PI / 2, -PI / 2, 0.0)
    links: tuple[LinkInertia, ...] = field(
        default_factory=lambda: tuple(
            LinkInertia(m, c, _cylinder_inertia(m, *cyl)) for m, c, cyl in zip(_MASS, _COM, _CYL, strict=True)
        )
    )
    torque_limit: tuple[float, ...] = (150.0, 150.0, 150.0, 28.0, 28.0, 28.0)
    """Peak joint torque [N m]."""
    velocity_limit: tuple[float, ...] = (PI, PI, PI, PI, PI, PI)
    """Joint speed limit [rad/s] (UR5: 180 deg/s on every joint)."""
    position_limit: tuple[float, ...] = (2 * PI, 2 * PI, PI, 2 * PI, 2 * PI, 2 * PI)
    """Symmetric joint range [rad]; the elbow is limited to +-pi to keep the arm out of itself."""
    armature: tuple[float, ...] = (0.12, 0.12, 0.12, 0.04, 0.04, 0.04)
    """Reflected rotor inertia [kg m^2]."""
    damping: tuple[float, ...] = (0.5, 0.5, 0.5, 0.1, 0.1, 0.1)
    """Viscous joint friction [N m s/rad]."""

    @property
    def n_joints(self) -> int:
        return len(self.d)

    def dh_fixed(self, i: int) -> Array:
        """Fixed part ``Tz(d_i) Tx(a_i) Rx(alpha_i)`` of link ``i`` (0-based) as a 4x4 transform."""
        T = make_T(np.eye(3), np.array([self.a[i], 0.0, self.d[i]]))
        T[:3, :3] = rot_x(self.alpha[i])
        return T

    def dh_joint(self, i: int, qi: float) -> Array:
        """Full DH transform ``T_{i-1,i}(q_i)``."""
        return make_T(rot_z(qi), np.zeros(3)) @ self.dh_fixed(i)


UR5 = UR5Params()
"""The default UR5 parameter set."""
