"""The estimator between camera and controller, on synthetic data with known answers (no MuJoCo)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from harvestvs.estimation.estimator import EstimatorConfig, PredictingEstimator
from harvestvs.estimation.frames import Frame
from harvestvs.estimation.fruit_filter import FruitFilter

T = 1 / 30
DT = 1e-3
Y0 = np.array([300.0, 240.0, 800.0, 340.0, 250.0, 790.0, 320.0, 200.0, 805.0])
V = np.array([40.0, -20.0, 15.0] * 3)  # px/s, px/s, mm/s


def _filter(pixel_sigma=0.2, depth_coeff=2.0, accel=0.1, **kw) -> FruitFilter:
    return FruitFilter(615.0, 1000.0, accel, T, pixel_sigma, depth_coeff, **kw)


def test_no_lag_on_a_constant_velocity_target_and_latency_is_predicted_away():
    f = _filter()
    for k in range(90):
        f.update(k * T, Y0 + V * k * T)
    t_now = 89 * T + 0.05  # 50 ms after the last capture (a late frame)
    y, dy = f.output(t_now)
    np.testing.assert_allclose(y, Y0 + V * t_now, atol=1e-3)
    np.testing.assert_allclose(dy, V, atol=1e-3)


def test_the_filter_step_is_the_textbook_kalman_filter_per_coordinate():
    """Predict ``x <- F x``, ``P <- F P F^T + Q(h)`` and update ``K = P H^T / (H P H^T + R)`` with 2x2 matrices,
    coordinate by coordinate, against the compiled step (a gated point left as predicted)."""
    rng = np.random.default_rng(7)
    f = _filter(gate=10.0)
    f.update(0.0, Y0)
    for k in range(1, 5):
        f.update(k * T, Y0 + V * k * T + rng.normal(0, 0.3, 9))
    p, v, P = f.p.copy(), f.v.copy(), f.P.copy()
    h = 0.04
    z = p + h * v + rng.normal(0, 0.5, 9)
    z[6:9] += 50.0  # point 3 far off: gated
    R, _ = f._noise(z)
    _, Sp = f._noise(p)
    f.update(f.t + h, z)
    F, H = np.array([[1.0, h], [0.0, 1.0]]), np.array([[1.0, 0.0]])
    for c in range(9):
        Q = Sp[c] * np.array([[h**3 / 3, h**2 / 2], [h**2 / 2, h]])
        x = F @ np.array([p[c], v[c]])
        Pc = F @ P[c] @ F.T + Q
        if c < 6:
            K = Pc @ H.T / (H @ Pc @ H.T + R[c])
            x = x + (K * (z[c] - x[0])).ravel()
            Pc = (np.eye(2) - K @ H) @ Pc
        np.testing.assert_allclose([f.p[c], f.v[c]], x, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(f.P[c], Pc, rtol=1e-10, atol=1e-12)
    np.testing.assert_array_equal(f.rejected, [0, 0, 1])


def test_noise_is_reduced_in_position_and_velocity():
    rng = np.random.default_rng(3)
    f = _filter(pixel_sigma=0.5, depth_coeff=2.0)
    sigma = np.array([0.5, 0.5, 2.0 * 0.8**2] * 3)
    pos_err, vel_err, diff_err, prev = [], [], [], None
    for k in range(600):
        z = Y0 + V * k * T + rng.normal(0, 1, 9) * sigma
        f.update(k * T, z)
        if k > 60:
            y, dy = f.output(k * T)
            pos_err.append(y - (Y0 + V * k * T))
            vel_err.append(dy - V)
            diff_err.append((z - prev) / T - V)
        prev = z
    pos, vel, diff = (np.std(np.array(e), axis=0) for e in (pos_err, vel_err, diff_err))
    assert np.all(pos < 0.7 * sigma), pos / sigma
    assert np.all(vel < 0.2 * diff), vel / diff  # 5x better than frame differences
    reported_pos, _ = f.std  # the reported covariance is never overconfident, never worse than one measurement
    assert np.all((reported_pos > 0.8 * pos) & (reported_pos < sigma)), (reported_pos, pos)


CAM = (615.0, 615.0, 320.0, 240.0)
MARKERS = np.array([[-0.02, 0.01, 0.80], [0.015, 0.02, 0.79], [0.0, -0.02, 0.805]])  # m, in the camera frame


def _rigid(t: float, V: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The three markers of an apple translating at ``V`` [m/s], seen by CAM (mu = 1000 mm/m): (y, y_dot) (9,)."""
    fu, fv, cu, cv = CAM
    y, dy = np.empty(9), np.empty(9)
    for i, P0 in enumerate(MARKERS):
        X, Y, Z = P0 + V * t
        y[3 * i : 3 * i + 3] = fu * X / Z + cu, fv * Y / Z + cv, 1000.0 * Z
        dy[3 * i : 3 * i + 3] = (
            (fu * V[0] * Z - fu * X * V[2]) / Z**2,
            (fv * V[1] * Z - fv * Y * V[2]) / Z**2,
            1e3 * V[2],
        )
    return y, dy


def test_one_velocity_for_the_fruit_is_exact_for_a_translation_whatever_the_camera_errors():
    """``kernels.common_velocity``: the rigid translation's rates back-projected and re-projected through a camera
    with 20 % focal, 30 px principal-point and 10 % depth-scale errors are the true rates; the markers' pixel rates
    themselves differ by several percent (perspective), so their plain mean would not be."""
    from harvestvs.estimation import _kernels as kernels

    V = np.array([0.04, -0.03, 0.05])
    y, dy = _rigid(0.3, V)
    wrong = np.array([1.2 * CAM[0], 0.85 * CAM[1], CAM[2] + 30.0, CAM[3] - 20.0])
    np.testing.assert_allclose(kernels.common_velocity(y, dy, wrong, 900.0), dy, rtol=1e-12, atol=1e-12)
    assert np.ptp(dy[0::3]) > 0.03 * np.abs(dy[0::3]).max()  # not one pixel rate


def test_one_velocity_for_the_fruit_cuts_the_rate_noise_by_root_three_without_lag():
    """``common_velocity``: the three points of a translating fruit get the rates of one rigid translation: no lag on
    a constant-velocity target (latency predicted away as before) and the rate noise down by ~sqrt(3)."""
    V = np.array([0.05, -0.02, 0.0])  # parallel to the image: the image moves at constant rates
    sigma = np.array([0.5, 0.5, 4.2 * 0.8**2] * 3)  # RealSense-like depth noise
    err = {False: [], True: []}
    for common in (False, True):
        f = _filter(pixel_sigma=0.5, depth_coeff=4.2, common_velocity=common, camera=CAM)
        noise = np.random.default_rng(5)
        for k in range(900):
            y, dy_true = _rigid(k * T, V)
            f.update(k * T, y + noise.normal(0, 1, 9) * sigma)
            if k > 60:
                err[common].append(f.output(k * T)[1] - dy_true)
    ratio = np.std(np.array(err[True]), axis=0) / np.std(np.array(err[False]), axis=0)
    assert np.all((ratio > 0.45) & (ratio < 0.7)), ratio  # 1/sqrt(3) = 0.58
    for g in (_filter(common_velocity=True, camera=CAM), _imm(common_velocity=True, camera=CAM)):
        for k in range(90):
            g.update(k * T, _rigid(k * T, V)[0])
        y, dy = g.output(89 * T + 0.05)
        y_true, dy_true = _rigid(89 * T + 0.05, V)
        np.testing.assert_allclose(y, y_true, atol=1e-3)
        np.testing.assert_allclose(dy, dy_true, atol=1e-3)


def test_normalized_innovation_squared_is_chi2_on_data_from_the_model():
    """Simulate exactly the filter's model (white-noise acceleration, Gaussian measurements): the mean NIS per
    point must lie inside the 99 % interval of a chi^2 with 3 dof averaged over the frames."""
    rng = np.random.default_rng(7)
    f = _filter(pixel_sigma=0.3, depth_coeff=3.0, accel=0.05, gate=np.inf)
    p, v = Y0.copy(), np.zeros(9)
    nis = []
    cov = np.array([[T**3 / 3, T**2 / 2], [T**2 / 2, T]])
    chol = np.linalg.cholesky(cov)
    for k in range(1500):
        R, S = f._noise(f.p if f.initialized else p)  # the densities the filter uses at this step
        if k:  # one discrete white-noise-acceleration step of the filter's own model
            w = (chol @ rng.normal(size=(2, 9))) * np.sqrt(S)
            p, v = p + T * v + w[0], v + w[1]
        f.update(k * T, p + rng.normal(0, 1, 9) * np.sqrt(R))
        if k >= 20:
            nis.append(f.last_nis)
    m = len(nis)
    lo, hi = stats.chi2.ppf([0.005, 0.995], 3 * m) / m
    mean = np.mean(np.array(nis), axis=0)
    assert np.all((lo <= mean) & (mean <= hi)), (mean, lo, hi)


def test_an_outlier_is_gated_and_a_real_jump_is_reacquired():
    f = _filter()
    for k in range(30):
        f.update(k * T, Y0)
    jump = Y0.copy()
    jump[0:3] += [60.0, 0.0, 0.0]  # point 1 seen 60 px away
    accept = f.update(30 * T, jump)
    assert not accept[0] and accept[1] and accept[2]
    np.testing.assert_allclose(f.output(30 * T)[0][:3], Y0[:3], atol=1e-6)  # the outlier did not move it
    for k in (31, 32):
        f.update(k * T, jump)
    np.testing.assert_allclose(f.output(32 * T)[0][:3], jump[:3], atol=1e-9)  # third time: it really is there


def _frame(t_capture: float, t_arrival: float, y: np.ndarray | None, y_f: np.ndarray | None = None) -> Frame:
    return Frame(t_capture, t_arrival, y, Y0 if y_f is None and y is not None else y_f)


def test_inter_frame_prediction_and_latency_compensation_track_a_moving_image_exactly():
    """The image moves at a known rate, which the 'controller' reports as dy_hat: with 50 ms latency and 30 Hz
    frames the estimate equals the true image *now* at every control step, not the image of the frame."""
    est = PredictingEstimator(EstimatorConfig(), _filter(), DT)
    latency = 0.05
    errors = []
    for k in range(1000):
        t = k * DT
        frame = None
        if k >= 50 and (k - 50) % 33 == 0:
            tc = t - latency
            frame = _frame(tc, t, Y0 + V * tc)
        obs = est.update(t, np.zeros(6), np.zeros(6), frame, V)
        if k > 60:
            assert obs.valid
            errors.append(np.abs(obs.y - (Y0 + V * t)).max())
    assert max(errors) < 1e-9


def test_coasting_through_a_dropout_burst_then_hold_then_reacquire():
    cfg = EstimatorConfig(coast_s=0.1)
    est = PredictingEstimator(cfg, _filter(), DT)
    y = Y0.copy()
    valid = []
    for k in range(600):
        t = k * DT
        frame = _frame(t, t, Y0 + V * t) if (k % 33 == 0 and not 100 <= k < 300) else None
        obs = est.update(t, np.zeros(6), np.zeros(6), frame, V)
        valid.append(obs.valid)
        if 100 <= k < 200 and obs.valid:  # coasting: the prediction keeps following the motion
            y = obs.y
            np.testing.assert_allclose(y, Y0 + V * t, atol=1e-9)
    valid_arr = np.array(valid)
    assert valid_arr[1:100].all()  # frames every 33 ms
    assert valid_arr[100:199].all()  # coasting for coast_s after the last frame (t = 99 ms)
    assert not valid_arr[205:330].any()  # then the safe hold
    assert valid_arr[330:].all()  # re-acquired at the first frame after the burst (k = 330)


def test_the_reference_controller_does_not_need_the_fixed_camera():
    hybrid = PredictingEstimator(EstimatorConfig(), _filter(), DT, needs_fixed=True)
    eih_only = PredictingEstimator(EstimatorConfig(), _filter(), DT, needs_fixed=False)
    frame = Frame(0.0, 0.0, Y0, None)
    assert not hybrid.update(0.0, np.zeros(6), np.zeros(6), frame, None).valid
    assert eih_only.update(0.0, np.zeros(6), np.zeros(6), frame, None).valid


def test_bad_estimator_config_is_a_clear_error():
    with pytest.raises(TypeError, match="kind"):
        EstimatorConfig(kind="zoh")  # type: ignore[call-arg]  # deleted (docs/decisions)
    with pytest.raises(ValueError, match="fruit_accel"):
        EstimatorConfig(fruit_accel=float("nan"))


def test_each_frame_is_handed_on_as_measured_with_the_joint_state_at_capture():
    """The measurement attached to an observation is the frame's own features with q, q_dot logged at its
    capture time (50 ms before it arrived), and the observation says it is a prediction."""
    est = PredictingEstimator(EstimatorConfig(), _filter(), DT)
    latency, seen = 0.05, []
    for k in range(300):
        t = k * DT
        q, dq = np.full(6, t), np.full(6, 10 * t)
        frame = None
        if k >= 50 and (k - 50) % 33 == 0:
            tc = t - latency
            frame = _frame(tc, t, Y0 + V * tc + 0.3)
        obs = est.update(t, q, dq, frame, V)
        assert obs.predicted
        if frame is None:
            assert obs.measurement is None
        else:
            m = obs.measurement
            assert m is not None and m.t == frame.t_capture
            np.testing.assert_array_equal(m.y, frame.y)
            np.testing.assert_allclose(m.q, np.full(6, frame.t_capture), atol=0.6 * DT)
            np.testing.assert_allclose(m.dq, np.full(6, 10 * frame.t_capture), atol=6 * DT)
            assert m.y_f is not None and m.dy_f is not None
            seen.append(k)
    assert len(seen) == 8


def test_settled_only_after_settle_s_of_valid_observations_and_again_after_a_loss():
    cfg = EstimatorConfig(coast_s=0.05, settle_s=0.2)
    est = PredictingEstimator(cfg, _filter(), DT)
    settled, valid = [], []
    for k in range(900):
        t = k * DT
        frame = _frame(t, t, Y0 + V * t) if (k % 33 == 0 and not 400 <= k < 500) else None
        obs = est.update(t, np.zeros(6), np.zeros(6), frame, V)
        settled.append(obs.settled)
        valid.append(obs.valid)
    s, v = np.array(settled), np.array(valid)
    assert not s[:200].any() and s[200:400].all()  # 0.2 s after the first frame
    assert not v[450:528].any() and v[528:].all()  # lost (coast 50 ms after k = 396), re-acquired at k = 528
    assert not s[450:728].any() and s[730:].all()  # settling again for 0.2 s
    assert not np.any(s & ~v)  # never settled while invalid


# ------------------------------------------------------------------ the two-model (IMM) fruit filter


def _imm(**kw):
    from harvestvs.estimation.fruit_filter import ImmFruitFilter

    cfg = EstimatorConfig()  # the defaults' calm constant-velocity and swinging constant-acceleration models alone
    return ImmFruitFilter(615.0, 1000.0, (cfg.fruit_accel, cfg.swing_level), T, 0.2, 4.18, **kw)


def _swing_errors(make, f_hz: float, seed: int = 4) -> tuple[float, float]:
    """RMS velocity error (u [px/s], d [mm/s]) predicted one frame ahead on a 5 cm swing seen with D435 noise."""
    rng = np.random.default_rng(seed)
    w, A, z0 = 2 * np.pi * f_hz, 50.0, 800.0
    f, eu, ed = make(), [], []
    for k in range(900):
        t = k * T
        d, u = z0 + A * np.sin(w * t), 320 + 615 * A * np.cos(w * t) / z0
        z = np.tile([u, 240.0, d], 3) + rng.normal(0, 1, 9) * np.tile([0.2, 0.2, 4.18 * (d / 1000) ** 2], 3)
        f.update(t, z)
        if k > 90:
            _, v = f.output(t + T)
            eu.append(v[0] + 615 * A * w * np.sin(w * (t + T)) / z0)
            ed.append(v[2] - A * w * np.cos(w * (t + T)))
    return float(np.sqrt(np.mean(np.square(eu)))), float(np.sqrt(np.mean(np.square(ed))))


@pytest.mark.slow
def test_imm_follows_a_fast_swing_without_losing_the_calm_case():
    """Against one calm constant-velocity model: a 0.5 Hz / 1 Hz swing is tracked with half the velocity error,
    a 0.2 Hz one (what the calm model is tuned for) no worse than 15 %."""
    cv = lambda: _filter(pixel_sigma=0.2, depth_coeff=4.18, accel=0.1)  # noqa: E731
    for f_hz, ratio in ((0.2, 1.15), (0.5, 0.6), (1.0, 0.6)):
        (cu, cd), (iu, idd) = _swing_errors(cv, f_hz), _swing_errors(_imm, f_hz)
        assert iu < ratio * cu and idd < max(ratio, 1.15) * cd, (f_hz, cu, cd, iu, idd)


def test_imm_mode_probabilities_say_which_model_fits():
    """One mode for the fruit, averaged over the last second: a still fruit is the calm model's, a 1 Hz swing the
    swinging model's."""
    still, swing = _imm(), _imm()
    rng = np.random.default_rng(2)
    mu_still, mu_swing = [], []
    for k in range(300):
        t = k * T
        still.update(t, Y0 + rng.normal(0, 0.2, 9))
        swing.update(t, Y0 + 60.0 * np.sin(2 * np.pi * 1.0 * t) + rng.normal(0, 0.2, 9))
        if k >= 270:
            mu_still.append(still.mu.copy())
            mu_swing.append(swing.mu.copy())
    calm, swinging = np.mean(mu_still, axis=0)[0], np.mean(mu_swing, axis=0)[1]
    assert still.mu.shape == (2,) and calm > 0.9 and swinging > 0.8, (calm, swinging)
    np.testing.assert_allclose([still.mu.sum(), swing.mu.sum()], 1.0)
    pos, vel = swing.std
    assert np.all(np.isfinite(pos)) and np.all(vel > 0)


def test_imm_keeps_stereo_depth_noise_out_of_a_calm_fruits_rate():
    """The pixel coordinates decide the fruit's mode for its depth too: a still fruit seen with D435 noise (0.2 px,
    2.7 mm at 0.8 m) gets a depth rate as quiet as the calm model's alone (each coordinate's own mode would let the
    swinging model's noise in wherever 2.7 mm hides a swing)."""
    sigma = np.array([0.2, 0.2, 4.18 * 0.8**2] * 3)
    spread = {}
    for name, f in (("cv", _filter(pixel_sigma=0.2, depth_coeff=4.18)), ("imm", _imm())):
        rng = np.random.default_rng(8)
        rates = []
        for k in range(600):
            f.update(k * T, Y0 + rng.normal(0, 1, 9) * sigma)
            if k >= 90:
                rates.append(f.output(k * T)[1])
        spread[name] = np.std(np.array(rates)[:, 2::3])
    assert spread["imm"] < 1.25 * spread["cv"], spread


def test_imm_has_no_lag_on_a_constant_velocity_target_and_gates_like_the_single_model():
    f = _imm()
    for k in range(90):
        f.update(k * T, Y0 + V * k * T)
    y, dy = f.output(89 * T + 0.05)
    np.testing.assert_allclose(y, Y0 + V * (89 * T + 0.05), atol=1e-3)
    np.testing.assert_allclose(dy, V, atol=1e-3)
    g = _imm()
    for k in range(30):
        g.update(k * T, Y0)
    jump = Y0.copy()
    jump[0:3] += [60.0, 0.0, 0.0]
    accept = g.update(30 * T, jump)
    assert not accept[0] and accept[1] and accept[2]
    np.testing.assert_allclose(g.output(30 * T)[0][:3], Y0[:3], atol=1e-6)
    for k in (31, 32):
        g.update(k * T, jump)
    np.testing.assert_allclose(g.output(32 * T)[0][:3], jump[:3], atol=1e-9)


def _van_loan(A: np.ndarray, G: np.ndarray, S: float, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact discretization of ``x' = A x + G w`` (``w`` white, density ``S``) over ``h``: Van Loan's ``expm`` of
    ``[[-A, G G^T S], [0, A^T]] h`` gives ``F`` and ``Q``."""
    from scipy.linalg import expm

    M = np.zeros((6, 6))
    M[:3, :3], M[:3, 3:], M[3:, 3:] = -A, S * np.outer(G, G), A.T
    E = expm(M * h)
    F = E[3:, 3:].T
    return F, F @ E[:3, 3:]


def _random_state(seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A random 3-state and a random covariance (symmetric positive definite)."""
    rng = np.random.default_rng(seed)
    x = rng.normal(size=3)
    L = rng.normal(size=(3, 3))
    return x, L @ L.T


@pytest.mark.parametrize("order", [1, 2])
def test_the_models_discretization_is_van_loans(order):
    """``ca_predict`` against the exact discretization of the continuous model (Van Loan: ``expm`` of
    ``[[-A, G G^T S], [0, A^T]] h``): the white-noise-acceleration model for order 1 (its acceleration held at 0),
    the white-noise-jerk model for order 2."""
    from harvestvs.estimation._kernels import ca_predict

    h, S = 0.033, 7.0
    A = np.diag([1.0, 1.0], 1) if order == 2 else np.diag([1.0, 0.0], 1)
    G = np.array([0.0, 0.0, 1.0]) if order == 2 else np.array([0.0, 1.0, 0.0])
    F, Q = _van_loan(A, G, S, h)
    if order == 1:
        F[2, 2] = 0.0  # a constant-velocity model's acceleration is 0, not held
    x, P = _random_state(0)
    x1, P1 = x.copy(), P.copy()
    ca_predict(x1, P1, S, h, order)
    np.testing.assert_allclose(x1, F @ x, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(P1, F @ P @ F.T + Q, rtol=1e-9, atol=1e-12)


def test_imm_has_no_lag_on_a_constant_acceleration_target_and_holds_the_acceleration_two_frames():
    """A fruit accelerating uniformly (the swinging model's case): its position and rate are predicted without lag,
    and past two frame periods without a frame the output rate is held (no parabola through a dropout)."""
    acc = np.array([300.0, -150.0, 120.0] * 3)  # px/s^2, mm/s^2
    f = _imm()
    for k in range(120):
        t = k * T
        f.update(t, Y0 + V * t + 0.5 * acc * t * t)
    assert f.mu[1] > 0.9, f.mu
    t_k = 119 * T
    for tau in (0.0, 0.5 * T, 2 * T):
        y, dy = f.output(t_k + tau)
        t = t_k + tau
        np.testing.assert_allclose(y, Y0 + V * t + 0.5 * acc * t * t, rtol=0, atol=0.1)
        np.testing.assert_allclose(dy, V + acc * t, rtol=1e-3, atol=0.5)  # the calm model keeps ~4 %
    _, dy_2 = f.output(t_k + 2 * T)
    y_4, dy_4 = f.output(t_k + 4 * T)
    np.testing.assert_allclose(dy_4, dy_2, rtol=0, atol=1e-9)  # held
    y_2, _ = f.output(t_k + 2 * T)
    np.testing.assert_allclose(y_4, y_2 + 2 * T * dy_2, rtol=0, atol=1e-9)  # and integrated, continuous
    cv = _imm(orders=(1, 1))  # both constant-velocity (estimator.swing_hz = 0): a rate that lags
    for k in range(120):
        cv.update(k * T, Y0 + V * k * T + 0.5 * acc * (k * T) ** 2)
    lag = np.abs(cv.output(t_k + T)[1] - (V + acc * (t_k + T)))
    assert np.max(lag[[0, 3, 6]]) > 5.0, lag


def test_imm_accepts_a_point_any_model_predicted():
    """Gating on the union of the models: after 2 s of a still fruit (calm mode ~1), a point 1 px off is outside the
    mixture's gate but inside the swinging model's, and is taken (the fruit may have started to swing); 3 px off
    is outside both and rejected."""
    for d, taken in ((1.0, True), (3.0, False)):
        f = _imm()
        for k in range(60):
            f.update(k * T, Y0)
        assert f.mu[0] > 0.99
        z = Y0.copy()
        z[0:2] += d
        accept = f.update(60 * T, z)
        assert f.last_nis[0] > f.gate and accept[0] == taken and accept[1:].all(), (d, f.last_nis, accept)


def test_imm_config_errors_are_clear():
    from harvestvs.estimation.fruit_filter import ImmFruitFilter

    with pytest.raises(ValueError, match="two models"):
        ImmFruitFilter(615.0, 1000.0, (0.1,), T, 0.2, 4.18)
    with pytest.raises(ValueError, match="orders"):
        ImmFruitFilter(615.0, 1000.0, (0.1, 10.0), T, 0.2, 4.18, orders=(1, 3))
    with pytest.raises(ValueError, match="swing_hz"):
        EstimatorConfig(swing_hz=-1.0)
    assert EstimatorConfig(swing_hz=0.0).swing_order == 1 and EstimatorConfig().swing_order == 2
    with pytest.raises(ValueError, match="fruit_model"):
        EstimatorConfig(fruit_model="pendulum")  # type: ignore[arg-type]


@pytest.mark.parametrize("latency", [0.0, 0.066])
def test_a_late_frame_is_carried_forward_and_its_innovation_is_unbiased_by_the_latency(latency):
    """At a frame's arrival the eye-in-hand estimate is the frame carried forward from its capture time through the
    controller's predicted rate: with that rate off by ``delta`` the estimate is off by ``delta * latency`` (not by
    ``delta`` times the time since the last frame), whatever the latency (latency compensation). Its
    ``Measurement.innovation`` (None on the first frame) is the carried-forward frame minus the prediction: ``-delta``
    times the time between captures, the same for any latency (what ``gains.image_error`` steps on)."""
    est = PredictingEstimator(EstimatorConfig(), _filter(), DT)
    delta = np.linspace(-30.0, 30.0, 9)  # px/s (and mm/s) the controller's image rate is off
    innovations = []
    for k in range(400):
        t = k * DT
        frame = None
        if k >= 70 and (k - 70) % 33 == 0:
            tc = t - latency
            frame = _frame(tc, t, Y0 + V * tc)
        obs = est.update(t, np.zeros(6), np.zeros(6), frame, V + delta)
        if obs.measurement is not None:
            innovations.append(obs.measurement.innovation)
            np.testing.assert_allclose(obs.y, Y0 + V * t + delta * latency, atol=1e-9)
    assert innovations[0] is None and len(innovations) == 10
    for inn in innovations[1:]:
        np.testing.assert_allclose(inn, -delta * 33 * DT, atol=1e-9)
    # after a loss longer than coast_s the prediction is stale: no innovation on the re-acquiring frame
    t = 400 * DT + EstimatorConfig().coast_s + 0.05
    obs = est.update(t, np.zeros(6), np.zeros(6), _frame(t, t, Y0 + V * t), V)
    assert obs.measurement is not None and obs.measurement.innovation is None


@pytest.mark.parametrize(("f_hz", "h"), [(0.5, 0.033), (2.0, 0.033), (1.0, 0.7), (0.01, 0.033)])
def test_the_harmonic_models_discretization_is_van_loans(f_hz, h):
    """``harmonic_fq`` (the swinging model of ``estimator.swing_bank_hz``: ``d^3p/dt^3 = -w^2 dp/dt`` + white jerk)
    against Van Loan's ``expm`` of the continuous model, over one frame and over a 0.7 s gap (several quadrature
    panels), and ``fq_predict`` against ``F x``, ``F P F^T + S Q``; at 0.01 Hz it is the constant-acceleration model."""
    from scipy.linalg import expm

    from harvestvs.estimation._kernels import ca_predict, fq_predict, harmonic_fq

    w, S = 2 * np.pi * f_hz, 7.0
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, -w * w, 0.0]])
    F_ref, Q_ref = _van_loan(A, np.array([0.0, 0.0, 1.0]), 1.0, h)
    F, Q = harmonic_fq(h, w)
    np.testing.assert_allclose(F, expm(A * h), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(F, F_ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(Q, Q_ref, rtol=1e-9, atol=1e-15)
    x, P = _random_state(1)
    x1, P1 = x.copy(), P.copy()
    fq_predict(x1, P1, F, Q, S)
    np.testing.assert_allclose(x1, F @ x, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(P1, F @ P @ F.T + S * Q, rtol=1e-12, atol=1e-12)
    if f_hz < 0.1:
        x2, P2 = x.copy(), P.copy()
        ca_predict(x2, P2, S, h, 2)
        np.testing.assert_allclose(x1, x2, rtol=0, atol=2 * w * w * h * np.abs(x).max())  # differs by O(w^2 h)
        np.testing.assert_allclose(P1, P2, rtol=0, atol=4 * w * w * h * np.abs(P).max())


def _banked(bank_hz: tuple[float, ...], common: bool = True):
    """The IMM with harmonic models at ``bank_hz``, built as a run builds it (``factory.fruit_filter_for``; 615 px,
    30 Hz, D435 noise)."""
    from harvestvs.camera import CameraSpec, Intrinsics, RGBDCamera
    from harvestvs.estimation.factory import fruit_filter_for

    cfg = EstimatorConfig(swing_bank_hz=bank_hz, common_velocity=common)
    return fruit_filter_for(cfg, RGBDCamera(Intrinsics(), 1000.0), CameraSpec(1.0 / T, 0.2, 4.18))


@pytest.mark.slow
def test_a_bank_of_harmonic_models_keeps_stereo_noise_out_of_a_swinging_fruits_rate():
    """A 5 cm swing seen with D435 noise (0.2 px, 4.18 mm z^2), the rate one frame ahead: with the harmonic models of
    ``SWING_BANK_HZ`` (0.25-2 Hz) it is at most a third as wrong as the two-model IMM's between 0.35 and 1 Hz, on and
    between the bank's frequencies, and the image rate no worse (10 %) where the calm model rules (0.1, 0.2 Hz); the
    depth rate of so slow a fruit is what it costs (up to 2x, docs/DECISIONS.md)."""
    from harvestvs.estimation.estimator import SWING_BANK_HZ

    for f_hz, ratio in ((0.1, 1.1), (0.2, 1.1), (0.35, 0.33), (0.5, 0.33), (0.6, 0.33), (0.85, 0.33), (1.0, 0.33)):
        (cu, cd) = _swing_errors(lambda: _imm(common_velocity=True), f_hz)
        (bu, bd) = _swing_errors(lambda: _banked(SWING_BANK_HZ), f_hz)
        assert bu < ratio * cu and bd < max(ratio, 2.0) * cd and (ratio > 1 or bd < ratio * cd), (f_hz, cu, cd, bu, bd)


def test_a_harmonic_model_predicts_a_noise_free_swing_and_wins_the_mode():
    """A noise-free 0.5 Hz swing (60 px about a centre): after 4 s the 0.5 Hz harmonic model holds most of the mode
    probability and the rate one frame ahead is within 1 % of the swing's peak rate."""
    f = _banked((0.25, 0.5, 1.0), common=False)  # the same 60 px on every coordinate is no rigid translation
    w, A = 2 * np.pi * 0.5, 60.0
    err = []
    for k in range(150):
        t = k * T
        f.update(t, Y0 + A * np.sin(w * t))
        if k >= 120:
            err.append(np.max(np.abs(f.output(t + T)[1] - A * w * np.cos(w * (t + T)))))
    assert f.mu[2] > 0.5 and np.argmax(f.mu) == 2, f.mu
    assert max(err) < 0.01 * A * w, (max(err), A * w)


def test_harmonic_bank_errors_are_clear():
    from harvestvs.estimation.fruit_filter import ImmFruitFilter

    with pytest.raises(ValueError, match="omegas"):
        ImmFruitFilter(615.0, 1000.0, (0.1, 1.0, 10.0), T, 0.2, 4.18, orders=(1, 2, 2), omegas=(0.0, -1.0, 0.0))
    with pytest.raises(ValueError, match="omegas"):
        ImmFruitFilter(615.0, 1000.0, (0.1, 1.0, 10.0), T, 0.2, 4.18, orders=(1, 2, 2), omegas=(0.0, 3.0))
    with pytest.raises(ValueError, match="harmonic"):
        ImmFruitFilter(615.0, 1000.0, (0.1, 10.0), T, 0.2, 4.18, orders=(1, 2), omegas=(3.0, 0.0))
    with pytest.raises(ValueError, match=r"swing_bank_hz\[1\]"):
        EstimatorConfig(swing_bank_hz=(0.5, -1.0))
    with pytest.raises(ValueError, match="swing_bank_noise"):
        EstimatorConfig(swing_bank_noise=0.0)
    levels = EstimatorConfig(swing_bank_hz=(0.5, 1.0), swing_bank_noise=0.1).bank_levels
    np.testing.assert_allclose(levels, [0.1 * np.pi**3 * 0.05, 0.1 * (2 * np.pi) ** 3 * 0.05])


def test_a_harmonic_models_rates_shrink_to_one_translation_where_they_differ_by_noise():
    """``imm_output`` with ``common = 2``: three points' rates that differ from one rigid translation's by about their
    noise become the translation's; rates that differ by 30 sigma (a turning apple) keep all but ``6 / chi^2`` of
    their differences (positive-part James-Stein); ``common = 0`` keeps them, ``common = 1`` is the translation."""
    from harvestvs.estimation._kernels import common_velocity, imm_output

    rng = np.random.default_rng(3)
    cam, mu = np.array([615.0, 615.0, 320.0, 240.0]), 1000.0
    x = np.zeros((1, 9, 3))
    x[0, :, 0] = [300.0, 250.0, 800.0, 330.0, 240.0, 810.0, 310.0, 270.0, 790.0]
    vt = common_velocity(x[0, :, 0].copy(), np.tile([20.0, -5.0, 30.0], 3), cam, mu)  # a translation's rates
    P = np.zeros((1, 9, 3, 3))
    P[0, :, 1, 1] = 4.0  # rate variance: sigma = 2 px/s or mm/s
    x[0, :, 1] = vt + rng.normal(0.0, 0.3, 9)  # well within the noise
    _, dy, _ = imm_output(x, P, np.ones(1), np.array([2]), cam, mu)
    np.testing.assert_allclose(dy, common_velocity(x[0, :, 0].copy(), x[0, :, 1].copy(), cam, mu), atol=1e-12)
    turn = np.array([0.0, 60.0, 0.0, 0.0, -60.0, 0.0, 60.0, 0.0, 0.0])  # the points move apart: not a translation
    x[0, :, 1] = vt + turn
    v1 = common_velocity(x[0, :, 0].copy(), x[0, :, 1].copy(), cam, mu)
    dev = x[0, :, 1] - v1
    w = 1.0 - 6.0 / np.sum(dev**2 / 4.0)
    _, dy, _ = imm_output(x, P, np.ones(1), np.array([2]), cam, mu)
    np.testing.assert_allclose(dy, v1 + w * dev, atol=1e-9)
    assert w > 0.99
    _, own, _ = imm_output(x, P, np.ones(1), np.array([0]), cam, mu)
    np.testing.assert_allclose(own, x[0, :, 1])
    _, one, _ = imm_output(x, P, np.ones(1), np.array([1]), cam, mu)
    np.testing.assert_allclose(one, v1)
