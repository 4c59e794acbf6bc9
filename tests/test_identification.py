"""The Kalman identification of the image laws' parameters from the image motion between frames."""

from __future__ import annotations

import numpy as np
import pytest

from harvestvs.camera import CameraSpec
from harvestvs.robot.kinematics import geometric_jacobian
from harvestvs.servo import identification
from harvestvs.servo import parameterization as par
from harvestvs.servo.adaptation import AdaptationConfig, AdaptiveParameter
from harvestvs.servo.controller import ControllerConfig, HybridController, Measurement, ReferenceController
from harvestvs.servo.estimates import Uncertainty, initial_estimates, pack_estimates
from harvestvs.servo.identification import CHI2_9DOF_999, FrameIdentifier
from servo_fixtures import joint_path, make_setup

KALMAN = {"gate": np.inf, "noise_adapt": 0.0}
"""The plain filter: no gate, ``R`` as declared (the defaults gate and adapt ``R``; tested apart)."""


class _Scripted:
    """A regressor that returns the next of a list of matrices (the synthetic frames' Phi)."""

    def __init__(self, phis: list[np.ndarray]) -> None:
        self.phis = iter(phis)

    def __call__(self, *_: np.ndarray) -> np.ndarray:
        return next(self.phis)


def _synthetic(rng, n=12, frames=400, sigma=0.3, cfg=KALMAN, outlier_at=None, noise_factor=1.0):
    """theta drawn from the prior, frames ``y_k - y_(k-1) = Phi_k theta + noise`` with the filter's own noise model."""
    theta0 = rng.normal(size=n)
    spread = np.full(n, 2.0)
    A = rng.normal(size=(n, n)) / np.sqrt(n)
    prior = A @ A.T + 0.5 * np.eye(n)
    truth = theta0 + np.linalg.cholesky(prior) @ rng.normal(size=n)
    param = AdaptiveParameter(theta0, np.zeros(n, int), AdaptationConfig(box=np.inf))
    phis = [rng.normal(size=(9, n)) for _ in range(frames)]
    ident = FrameIdentifier((param,), prior, spread, _Scripted(phis), **cfg)
    sd = np.sqrt(ident.noise(np.zeros(9), sigma, 0.0))
    y, t = np.zeros(9), 0.0
    ident.update(t, np.zeros(6), y, np.zeros(9), 0.1, True, sigma, 0.0)
    for k, phi in enumerate(phis):
        y = y + phi @ truth + noise_factor * sd * rng.normal(size=9) + (100.0 if k == outlier_at else 0.0)
        t += 1 / 30
        ident.update(t, np.zeros(6), y, np.zeros(9), 0.1, True, sigma, 0.0)
    return ident, param, truth, theta0, prior


def test_identifies_a_linear_model_with_consistent_innovations(rng):
    """The estimate converges on the truth, P shrinks, and the normalized innovation squared is chi^2(9) on data
    drawn from the filter's own model (mean inside its 99.9 % band over 400 frames)."""
    ident, param, truth, theta0, prior = _synthetic(rng)
    assert ident.frames == 400 and ident.rejected == 0
    assert np.linalg.norm(param.theta - truth) < 0.02 * np.linalg.norm(theta0 - truth)
    band = 3.3 * np.sqrt(2 * 9 / 400)
    assert abs(ident.nis_mean - 9) < band, ident.nis_mean
    assert np.trace(ident.P) < 1e-2 * np.trace(prior)


def test_the_gate_rejects_an_outlier_frame(rng):
    """A frame 100 px off (a detection jump) is rejected by the 99.9 % gate and leaves the estimate where it was;
    without the gate it throws the estimate."""
    gated, p_gated, truth, *_ = _synthetic(
        rng, frames=40, cfg={"gate": CHI2_9DOF_999, "noise_adapt": 0.0}, outlier_at=30
    )
    assert gated.rejected >= 1
    ungated, p_ungated, truth2, *_ = _synthetic(np.random.default_rng(1), frames=40, outlier_at=30)
    assert ungated.rejected == 0
    err_gated = np.linalg.norm(p_gated.theta - truth)
    err_ungated = np.linalg.norm(p_ungated.theta - truth2)
    assert err_gated < 0.2 * err_ungated


def test_the_noise_adapts_to_what_the_innovations_show(rng):
    """Frames three times noisier than declared: with R as declared the mean NIS is far above 9; adapting R learns
    a factor near the true variance ratio (9) and brings the mean NIS back toward 9."""
    fixed, *_ = _synthetic(rng, noise_factor=3.0)
    adapted, *_ = _synthetic(np.random.default_rng(7), noise_factor=3.0, cfg={"gate": np.inf})
    assert fixed.noise_scale == 1.0 and fixed.nis_mean > 40
    assert 5 < adapted.noise_scale < 15, adapted.noise_scale
    assert adapted.nis_mean < 0.5 * fixed.nis_mean
    calm, *_ = _synthetic(np.random.default_rng(8), noise_factor=0.5, cfg={})
    assert calm.noise_scale == 1.0  # never below the declared noise


def test_a_frame_of_fast_fruit_motion_weighs_less(rng):
    """With ``fruit_rate_error`` rho, a pair's noise holds ``(rho W theta_m)^2``: the same frame pair shrinks the
    covariance less the more of its image motion the fixed camera's fruit motion explains;
    with rho = 0, or a still fruit (``W theta_m = 0``), it is the plain filter's update."""
    nk, nm = 3, 2
    Y, W = rng.normal(size=(9, nk)), rng.normal(size=(9, nm))

    def run(rho, fruit_moves):
        pk = AdaptiveParameter(np.ones(nk), np.zeros(nk, int), AdaptationConfig(box=np.inf))
        pm = AdaptiveParameter(np.ones(nm), np.zeros(nm, int), AdaptationConfig(box=np.inf))
        phi = np.hstack([Y, W if fruit_moves else np.zeros((9, nm))])
        ident = FrameIdentifier((pk, pm), None, np.ones(nk + nm), lambda *a: phi, fruit_rate_error=rho, **KALMAN)
        z = np.zeros(9)
        ident.update(0.0, np.zeros(6), z, z, 0.1, True, 0.3, 0.0)
        ident.update(0.04, np.zeros(6), z + 5.0, z, 0.1, True, 0.3, 0.0)
        return np.trace(ident.P), np.concatenate([pk.theta, pm.theta])

    plain, th_plain = run(0.0, True)
    weighted, th_weighted = run(0.5, True)
    assert weighted > 1.05 * plain and not np.allclose(th_weighted, th_plain)
    still0, th0 = run(0.0, False)
    still, th = run(0.5, False)
    assert still == pytest.approx(still0) and np.allclose(th, th0)
    with pytest.raises(ValueError, match="fruit_rate_error"):
        FrameIdentifier((AdaptiveParameter(np.ones(2), np.zeros(2, int), AdaptationConfig()),), None, np.ones(2), lambda *a: None,
                        fruit_rate_error=-1.0)  # fmt: skip


def test_a_pair_needs_two_close_frames_and_adapt(rng):
    n = 4
    param = AdaptiveParameter(np.ones(n), np.zeros(n, int), AdaptationConfig(box=np.inf))
    ident = FrameIdentifier((param,), None, np.ones(n), lambda *a: np.ones((9, n)), **KALMAN)
    y0, q, z = np.zeros(9), np.zeros(6), np.zeros(9)
    assert not ident.update(0.0, q, y0, z, 0.1)  # first frame: nothing to pair with
    assert not ident.update(0.5, q, y0 + 1, z, 0.1)  # 0.5 s later: over max_gap
    assert not ident.update(0.53, q, y0 + 2, z, 0.1, adapt=False)  # paired, but not adapting
    assert ident.update(0.56, q, y0 + 3, z, 0.1)
    assert ident.frames == 1
    ident.reset()
    assert not ident.update(0.59, q, y0 + 4, z, 0.1)  # after a loss: a new pair starts


def test_min_pair_s_pairs_a_fast_cameras_frames_further_apart():
    """At 60 Hz with ``min_pair_s = 0.03`` each frame pairs with the one two frames before it."""
    n, seen = 4, []
    param = AdaptiveParameter(np.ones(n), np.zeros(n, int), AdaptationConfig(box=np.inf))

    def regressor(q_m, y_m, y_f_m, dq, dy_f):
        seen.append(dq[0])
        return np.ones((9, n))

    ident = FrameIdentifier((param,), None, np.ones(n), regressor, gate=np.inf, noise_adapt=0.0, min_pair_s=0.03)
    z = np.zeros(9)
    paired = [ident.update(k / 60, np.full(6, float(k)), z + k, z, 0.1) for k in range(5)]
    assert paired == [False, False, True, True, True]
    assert seen == [2.0, 2.0, 2.0]


def test_the_estimate_stays_in_the_adaptation_box(rng):
    """A frame that pulls far out of the box leaves the estimate on the box's edge."""
    n = 3
    param = AdaptiveParameter(np.ones(n), np.zeros(n, int), AdaptationConfig(box=1.0), spread=np.full(n, 0.1))
    ident = FrameIdentifier((param,), None, np.full(n, 10.0), lambda *a: np.eye(9, n), **KALMAN)
    ident.update(0.0, np.zeros(6), np.zeros(9), np.zeros(9), 0.1)
    ident.update(0.03, np.zeros(6), np.full(9, 50.0), np.zeros(9), 0.1)
    np.testing.assert_allclose(param.theta, 1.1)


def _true_controllers(rng):
    """A setup and a hybrid controller with its true estimates."""
    s = make_setup(rng)
    true = pack_estimates(s.eih, s.fixed)
    return s, true, HybridController(true, ControllerConfig())


def test_the_hybrid_identifies_and_the_reference_never_does(rng):
    _, true, hyb = _true_controllers(rng)
    assert hyb.identifier is not None
    assert HybridController(true, ControllerConfig(identify=False)).identifier is None
    assert ReferenceController(true, ControllerConfig(identify=True)).identifier is None


def test_compiled_frame_regressors_equal_the_explicit_regressors(rng):
    s, _, hyb = _true_controllers(rng)
    for _ in range(5):
        q = s.q0 + rng.normal(0, 0.1, 6)
        y, y_f = s.measure(q, s.points(0.0, np.zeros(3)))
        dq, dy_f = rng.normal(size=6), rng.normal(size=9)
        arm = par.ArmState.from_jacobian(*geometric_jacobian(q))
        explicit = np.hstack([par.Y_hybrid(arm, y, y_f, dq), par.W_hybrid(arm, y, y_f, dy_f)])
        scale = np.abs(explicit).max()
        np.testing.assert_allclose(hyb._frame_regressor(q, y, y_f, dq, dy_f), explicit, rtol=1e-10, atol=1e-13 * scale)


def test_the_frame_regressor_is_the_image_motion_between_two_frames(rng):
    """Phi(midpoints, dq, dy_f) theta_true equals the true y_1 - y_0 with the arm and the fruit moving, to the
    midpoint rule's third order: halving the interval divides the error by ~8 (a moving and a still fruit)."""
    s, true, hyb = _true_controllers(rng)
    motion = np.array([0.03, -0.02, 0.02])

    def err(h, moving=True):
        pts0, pts1 = (s.points(t, motion if moving else np.zeros(3)) for t in (1.0, 1.0 + h))
        q0, q1 = joint_path(1.0, s.q0), joint_path(1.0 + h, s.q0)
        (y0, yf0), (y1, yf1) = s.measure(q0, pts0), s.measure(q1, pts1)
        mid = (0.5 * (q0 + q1), 0.5 * (y0 + y1), 0.5 * (yf0 + yf1), q1 - q0, yf1 - yf0)
        z_hat = hyb._frame_regressor(*mid) @ np.r_[true.theta_k, true.theta_m]
        return np.linalg.norm(z_hat - (y1 - y0)), np.linalg.norm(y1 - y0)

    for moving in (True, False):
        e1, motion1 = err(1 / 30, moving)
        e2, _ = err(1 / 60, moving)
        assert motion1 > 1.0  # a frame's motion is pixels
        assert e1 < 1e-3 * motion1
        assert 5 < e1 / e2 < 12


def test_the_controller_identifies_the_cameras_from_frames(rng):
    """Frames from the true cameras, the controller starting from a perturbed calibration: the identification
    brings Q_hat closer to the true Q than the initial estimate (frames handed to the identification alone, so it is
    the Kalman filter's doing), and the gate keeps every frame of a consistent model."""
    s = make_setup(rng)
    true = pack_estimates(s.eih, s.fixed)
    est = initial_estimates(s.eih, s.fixed, np.random.default_rng(3), unc=Uncertainty())
    ctrl = HybridController(est, ControllerConfig())
    motion = np.array([0.03, -0.02, 0.02])

    def q_error():
        q = joint_path(0.0, s.q0)
        y, y_f = s.measure(q, s.points(0.0, motion))
        arm = par.ArmState.from_jacobian(*geometric_jacobian(q))
        Q = par.Q_matrix(arm, y, y_f, true.theta_k)
        return np.linalg.norm(par.Q_matrix(arm, y, y_f, ctrl.theta_k.theta) - Q) / np.linalg.norm(Q)

    before = q_error()
    for k in range(90):
        t = k / 30
        q = joint_path(t, s.q0)
        y, y_f = s.measure(q, s.points(t, motion))
        ctrl._identify(Measurement(t, q, np.zeros(6), y, y_f, np.zeros(9)), True)
    assert ctrl.identifier is not None and ctrl.identifier.frames == 89 and ctrl.identifier.rejected == 0
    assert q_error() < 0.2 * before


def test_the_cameras_noise_reaches_the_identification(rng):
    """The frame noise the identification assumes is the controller's camera's (``CameraSpec``): a noisier camera
    gives each frame less weight (the covariance shrinks less on the same frames); no camera, the floor alone."""
    s = make_setup(rng)
    est = initial_estimates(s.eih, s.fixed, np.random.default_rng(3), unc=Uncertainty())
    motion = np.array([0.03, -0.02, 0.02])
    moved = []
    for camera in (None, CameraSpec(30.0, 0.2, 1.0), CameraSpec(30.0, 2.0, 10.0)):
        ctrl = HybridController(est, ControllerConfig(), camera=camera)
        for k in range(3):
            q = joint_path(k / 30, s.q0)
            y, y_f = s.measure(q, s.points(k / 30, motion))
            ctrl._identify(Measurement(k / 30, q, np.zeros(6), y, y_f, np.zeros(9)), True)
        assert ctrl.identifier is not None and ctrl.identifier.frames == 2
        moved.append(np.trace(ctrl.identifier.P))
    assert moved[0] < moved[1] < moved[2]
    var = HybridController(est, camera=CameraSpec(30.0, 0.2, 1.0)).identifier.noise(np.full(9, 500.0), 0.2, 1.0)
    np.testing.assert_allclose(var[0::3], 2 * 0.2**2 + identification.FLOOR_PX**2)
    np.testing.assert_allclose(var[2::3], 2 * (1.0 * 0.5**2) ** 2 + identification.FLOOR_MM**2)


def test_bad_configuration_is_a_clear_error(rng):
    param = AdaptiveParameter(np.ones(3), np.zeros(3, int), AdaptationConfig())
    with pytest.raises(ValueError, match="spread"):
        FrameIdentifier((param,), None, np.ones(4), lambda *a: np.ones((9, 3)), **KALMAN)
    with pytest.raises(ValueError, match="prior covariance"):
        FrameIdentifier((param,), np.full((3, 3), np.nan), np.ones(3), lambda *a: np.ones((9, 3)), **KALMAN)


def test_the_prior_is_the_second_moment_of_the_same_draws_as_the_spread(rng):
    """Symmetric, positive semi-definite, and each variance at most the squared largest deviation (the spread)."""
    s = make_setup(rng)
    est = initial_estimates(s.eih, s.fixed, np.random.default_rng(0), spread_samples=64)
    assert est.spread is not None and est.covariance_km is not None
    for cov, spread in ((est.covariance_km, np.r_[est.spread.theta_k, est.spread.theta_m]),):
        np.testing.assert_allclose(cov, cov.T)
        assert np.linalg.eigvalsh(cov).min() > -1e-9 * np.abs(cov).max()
        assert np.all(np.diag(cov) <= spread**2 * (1 + 1e-12))
        assert np.all(np.diag(cov) > 0.05 * spread**2)  # not degenerate: the draws spread as the box does


def test_true_estimates_explain_real_frames_to_a_hundredth_of_a_pixel(rng, monkeypatch):
    """From the true cameras (and a prior that trusts them), the frame pairs of a moving arm and fruit are explained to
    the midpoint rule's error: with a 0.01 px / 0.01 mm model floor the mean normalized innovation squared stays below
    its chi^2(9) mean (evaluating the regressor at either end instead of the midpoint is off by ~0.1 px a frame)."""
    s = make_setup(rng)
    true = pack_estimates(s.eih, s.fixed)
    monkeypatch.setattr(identification, "FLOOR_PX", 0.01)
    monkeypatch.setattr(identification, "FLOOR_MM", 0.01)
    monkeypatch.setattr(identification, "PRIOR_FLOOR", 0.0)
    ctrl = HybridController(true, ControllerConfig())
    assert ctrl.identifier is not None
    ctrl.identifier.P *= 1e-12  # a prior that trusts the true estimates
    motion = np.array([0.03, -0.02, 0.02])
    for k in range(60):
        t = k / 30
        q = joint_path(t, s.q0)
        y, y_f = s.measure(q, s.points(t, motion))
        ctrl._identify(Measurement(t, q, np.zeros(6), y, y_f, np.zeros(9)), True)
    assert ctrl.identifier is not None and ctrl.identifier.tested == 59
    assert ctrl.identifier.nis_mean < 9.0, ctrl.identifier.nis_mean
