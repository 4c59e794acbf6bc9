"""The adaptive laws, one object each: what the law outputs (its part of the control law) and how it updates.

Paper eq15-eq20 with the dimensions of ``shared/spec/CONTROL_SPEC.md`` (section in brackets); ``K1_e`` is
the weighted image error ``K1 (y - y_d)`` and ``s = q_dot - q_dot_r``:

    KinematicLaw   Q_hat = [Y(q, y, y_f, e_1) theta_k ... Y(e_6) theta_k]           eq15/eq16 [spec 3, 5]
                   theta_k_dot = +Psi_k^-1 Y(q, y, y_f, q_dot)^T K1_e                    eq18 [spec 5]
    MappingLaw     J_hat y_f_dot = W(q, y, y_f, y_f_dot) theta_m                         eq15 [spec 3, 5]
                   theta_m_dot = +Psi_m^-1 W(q, y, y_f, y_f_dot)^T K1_e                  eq19 [spec 5]
    DynamicLaw     Y_d(q, q_dot, q_dot_r, q_ddot_r) theta_d                              eq16 [spec 4, 5]
                   theta_d_dot = -Psi_d^-1 Y_d^T s                                       eq17 [spec 5]
    EyeInHandLaw   Q_hat = [Y_eih(q, y, e_j) theta_e]_j,  theta_e_dot = +Psi_e^-1 Y_eih(q, y, q_dot)^T K1_e   [spec 6]

``direction(...)`` is the law's right-hand side without the gain; ``update(direction, dt)`` applies the gain
``Psi^-1 = gamma diag(s)^2`` and the box projection (:class:`AdaptiveParameter`). *When* a law steps (dead-zone,
frozen while saturated, holding or settling, once per frame) is the controller's business
(:mod:`harvestvs.servo.controller`). To try another law, subclass it and give the class to the controller
(``HybridController(..., kinematic=MyLaw)``, ``examples/custom_law.py``): it then runs its readable step, which calls
these objects. With the stock classes it runs a compiled step that hard-codes their equations (``servo._kernels``):
an edit of a method *here* must go into the kernel too (``tests/test_controller.py`` holds the two forms equal).
"""

from __future__ import annotations

import numpy as np

from harvestvs.servo import parameterization as image_models
from harvestvs.servo.adaptation import (
    AdaptationConfig,
    AdaptiveParameter,
    dynamics_groups,
    eih_groups,
    hybrid_k_groups,
    hybrid_m_groups,
)
from harvestvs.servo.parameterization import ArmState
from harvestvs.transforms import Array


class _Law:
    def __init__(self, theta0: Array, groups: Array, cfg: AdaptationConfig, spread: Array | None) -> None:
        self.param = AdaptiveParameter(theta0, groups, cfg, spread)

    @property
    def theta(self) -> Array:
        """The current estimate."""
        return self.param.theta

    def update(self, direction: Array, dt: float) -> None:
        """``theta += dt Psi^-1 direction``, projected onto the box (spec 5, safeguards)."""
        self.param.step(direction, dt)


class KinematicLaw(_Law):
    """``theta_k`` (117): the eye-in-hand camera and hand-eye products ``B_ka``, ``B_ka N_bc`` (spec 3)."""

    def __init__(self, theta0: Array, cfg: AdaptationConfig, spread: Array | None = None) -> None:
        super().__init__(theta0, hybrid_k_groups(), cfg, spread)

    def Q_hat(self, arm: ArmState, y: Array, y_f: Array) -> Array:
        """``Q_hat = [Y(q, y, y_f, e_j) theta_k]_j`` (9x6)  (eq15, spec 3 Property 1)."""
        return image_models.Q_matrix(arm, y, y_f, self.param.theta)

    def direction(self, arm: ArmState, y: Array, y_f: Array, dq: Array, K1_e: Array) -> Array:
        """``Y(q, y, y_f, q_dot)^T K1_e`` (117,)  (eq18, spec 5: phi = q_dot)."""
        return image_models.Y_hybrid_T_dot_fast(arm, y, y_f, dq, K1_e)


class MappingLaw(_Law):
    """``theta_m`` (81): the camera-to-camera mapping ``B_ka G_bc`` (spec 3)."""

    def __init__(self, theta0: Array, cfg: AdaptationConfig, spread: Array | None = None) -> None:
        super().__init__(theta0, hybrid_m_groups(), cfg, spread)

    def J_hat_times(self, arm: ArmState, y: Array, y_f: Array, dy_f: Array) -> Array:
        """``J_hat y_f_dot = W(q, y, y_f, y_f_dot) theta_m`` (9,)  (eq15, spec 3 Property 2)."""
        return image_models.J_times(arm, y, y_f, self.param.theta, dy_f)

    def direction(self, arm: ArmState, y: Array, y_f: Array, dy_f: Array, K1_e: Array) -> Array:
        """``W(q, y, y_f, y_f_dot)^T K1_e`` (81,)  (eq19, spec 5)."""
        return image_models.W_hybrid_T_dot_fast(arm, y, y_f, dy_f, K1_e)


class EyeInHandLaw(_Law):
    """``theta_e`` (45): the reference controller's identifiable eye-in-hand combinations (spec 6)."""

    def __init__(self, theta0: Array, cfg: AdaptationConfig, spread: Array | None = None) -> None:
        super().__init__(theta0, eih_groups(), cfg, spread)

    def Q_hat(self, arm: ArmState, y: Array) -> Array:
        """``Q_hat = [Y_eih(q, y, e_j) theta_e]_j`` (9x6)  (spec 6)."""
        return image_models.Q_eih_matrix(arm, y, self.param.theta)

    def direction(self, arm: ArmState, y: Array, dq: Array, K1_e: Array) -> Array:
        """``Y_eih(q, y, q_dot)^T K1_e`` (45,)  (spec 6)."""
        return image_models.Y_eih_T_dot(arm, y, dq, K1_e)


class DynamicLaw(_Law):
    """``theta_d`` (72): link inertial parameters, rotor armature and viscous damping (spec 4)."""

    def __init__(self, theta0: Array, cfg: AdaptationConfig, spread: Array | None = None) -> None:
        super().__init__(theta0, dynamics_groups(), cfg, spread)

    def feedforward(self, Yd: Array) -> Array:
        """``Y_d(q, q_dot, q_dot_r, q_ddot_r) theta_d`` (6,) [N m]  (eq16, spec 4)."""
        return np.asarray(Yd @ self.param.theta)

    def direction(self, Yd: Array, s: Array) -> Array:
        """``-Y_d^T s`` (72,)  (eq17, spec 5)."""
        return np.asarray(-(Yd.T @ s))
