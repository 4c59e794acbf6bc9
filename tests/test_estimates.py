"""Initial estimates from perturbed physical parameters."""

from __future__ import annotations

import numpy as np
import pytest

from harvestvs.robot.kinematics import geometric_jacobian
from harvestvs.servo import parameterization as par
from harvestvs.servo.controller import ControllerConfig, HybridController, ReferenceController
from harvestvs.servo.estimates import Uncertainty, initial_estimates, pack_estimates, perturb_camera
from harvestvs.servo.geometry import hybrid_jacobians
from harvestvs.transforms import rotation_angle
from servo_fixtures import make_setup


def test_perturbation_stays_within_the_stated_uncertainty(rng):
    s = make_setup(rng)
    unc = Uncertainty()
    for _ in range(20):
        cam = perturb_camera(s.eih, rng, unc)
        assert abs(cam.intrinsics.fu / s.eih.intrinsics.fu - 1) <= unc.intrinsics
        assert abs(cam.depth_scale / s.eih.depth_scale - 1) <= unc.intrinsics
        dR = cam.T_parent_cam[:3, :3].T @ s.eih.T_parent_cam[:3, :3]
        assert rotation_angle(dR) <= np.deg2rad(unc.rotation_deg) + 1e-12
        assert np.all(np.abs(cam.T_parent_cam[:3, 3] - s.eih.T_parent_cam[:3, 3]) <= unc.translation_m)


def test_perturbed_Q_hat_keeps_the_direction_of_the_true_Q(rng):
    """Perturbed physical parameters give a Q_hat whose joint-to-image map points the right way."""
    s = make_setup(rng)
    y, y_f = s.measure(s.q0, s.points(0.0, np.zeros(3)))
    arm = par.ArmState.from_jacobian(*geometric_jacobian(s.q0))
    Q, _ = hybrid_jacobians(s.geom, s.q0, y, y_f)
    true = pack_estimates(s.eih, s.fixed)
    np.testing.assert_allclose(par.Q_matrix(arm, y, y_f, true.theta_k), Q, rtol=1e-10, atol=1e-10)
    for seed in range(10):
        est = initial_estimates(s.eih, s.fixed, np.random.default_rng(seed))
        Qh = par.Q_matrix(arm, y, y_f, est.theta_k)
        # Q_hat^# Q has a positive-definite symmetric part: q_dot = Q_hat^# y_dot_r moves the image the right way
        G = np.linalg.solve(Qh.T @ Qh, Qh.T) @ Q
        assert np.linalg.eigvalsh(0.5 * (G + G.T)).min() > 0.05
        assert np.linalg.norm(Qh - Q) / np.linalg.norm(Q) < 0.6
        assert not np.allclose(est.theta_k, true.theta_k)


@pytest.mark.parametrize(
    "unc", [Uncertainty(), Uncertainty(intrinsics=0.5, rotation_deg=20.0, translation_m=0.1, inertial=1.0)]
)
def test_true_parameters_lie_inside_the_adaptation_boxes_of_the_declared_uncertainty(rng, unc):
    """The projection argument (V_dot <= 0) needs the true theta inside the box: the boxes are sized from the
    uncertainty the estimate declares, checked on seeds the defaults were never tuned on."""
    s = make_setup(rng)
    true = pack_estimates(s.eih, s.fixed)
    cfg = ControllerConfig()
    inside = {name: [] for name in ("theta_k", "theta_m", "theta_e", "theta_d")}
    for seed in range(300, 308):
        est = initial_estimates(s.eih, s.fixed, np.random.default_rng(seed), unc=unc)
        ctrls = (HybridController(est, cfg), ReferenceController(est, cfg))
        for name in inside:
            p = getattr(ctrls[0], name, None) or getattr(ctrls[1], name)
            truth = getattr(true, name)
            inside[name].append(np.mean((truth >= p.lo) & (truth <= p.hi)))
    for name, fractions in inside.items():
        assert min(fractions) >= 0.95, f"{name}: only {min(fractions):.0%} of the true entries inside the box"
        assert np.mean(fractions) >= 0.99, f"{name}: {np.mean(fractions):.1%} of the true entries inside on average"


def test_wider_uncertainty_gives_wider_boxes(rng):
    s = make_setup(rng)
    small = initial_estimates(s.eih, s.fixed, np.random.default_rng(1), unc=Uncertainty(0.1, 2.0, 0.01, 0.2))
    large = initial_estimates(s.eih, s.fixed, np.random.default_rng(1), unc=Uncertainty(0.5, 20.0, 0.1, 0.9))
    assert small.spread is not None and large.spread is not None
    for name in ("theta_k", "theta_m", "theta_e", "theta_d"):
        assert np.median(getattr(large.spread, name)) > 2 * np.median(getattr(small.spread, name))
    zero = initial_estimates(s.eih, s.fixed, np.random.default_rng(1), unc=Uncertainty(0.0, 0.0, 0.0, 0.0))
    assert zero.spread is not None and all(np.all(getattr(zero.spread, n) == 0) for n in ("theta_k", "theta_d"))
