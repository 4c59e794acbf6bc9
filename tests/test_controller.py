"""Controllers without MuJoCo: convergence, the Lyapunov function of the square variant, safe behaviour."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from harvestvs.servo.adaptation import AdaptationConfig
from harvestvs.servo.controller import (
    ControllerConfig,
    HybridController,
    Observation,
    ReferenceController,
    at_frame_rate,
    make_controller,
)
from harvestvs.servo.estimates import initial_estimates, pack_estimates
from harvestvs.servo.trajectories import StaticSetpoint, TrajectorySample
from servo_fixtures import RigidArm, make_setup

STILL = np.zeros(3)


def _goal(setup, q_goal):
    y, _ = setup.measure(q_goal, setup.points(0.0, STILL))
    return y


def _simulate(ctrl, setup, arm, ref, seconds, dt, record=None):
    for k in range(round(seconds / dt)):
        y, y_f = setup.measure(arm.q, setup.points(0.0, STILL))
        obs = Observation(k * dt, arm.q.copy(), arm.dq.copy(), y, y_f, np.zeros(9))
        cmd = ctrl.step(obs, ref(k * dt))
        if record is not None:
            record(ctrl, cmd, arm, y)
        arm.step(cmd.tau)
    y, _ = setup.measure(arm.q, setup.points(0.0, STILL))
    return y


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["hybrid", "reference"])
def test_short_closed_loop_converges_from_perturbed_estimates(rng, kind):
    setup = make_setup(rng)
    est = initial_estimates(setup.eih, setup.fixed, np.random.default_rng(3))
    ctrl = make_controller(kind, est, ControllerConfig())
    arm = RigidArm(setup.q0)
    goal = _goal(setup, setup.q0 + np.array([0.03, -0.02, 0.02, 0.03, -0.03, 0.04]))
    y0, _ = setup.measure(arm.q, setup.points(0.0, STILL))
    e0 = np.linalg.norm((y0 - goal).reshape(3, 3)[:, :2], axis=1).max()
    y = _simulate(ctrl, setup, arm, StaticSetpoint(goal), 3.0, 1e-3)
    e = np.linalg.norm((y - goal).reshape(3, 3)[:, :2], axis=1).max()
    assert e0 > 15.0
    assert e < 0.12 * e0 and e < 2.0  # pixels, from > 15 px
    assert np.all(np.abs(y - goal)[2::3] < 1.0)  # mm


@pytest.mark.slow
def test_lyapunov_function_decreases_in_the_ideal_square_case(rng):
    """Square variant, exact sensing, no safeguard active: V = 1/2 s^T H s + 1/2 dz^T K1z dz + 1/2 sum dtheta^T Psi dtheta
    is non-increasing and falls (the rigorous version of the paper's claim, spec section 5)."""
    setup = make_setup(rng)
    true = pack_estimates(setup.eih, setup.fixed)
    est = initial_estimates(setup.eih, setup.fixed, np.random.default_rng(5))
    est = dataclasses.replace(est, theta_d=true.theta_d)  # dynamics exact: isolates the kinematic laws
    inf = float("inf")
    from harvestvs.servo.adaptation import AdaptationConfig

    cfg = ControllerConfig(
        square=True, dt=2e-4, ddq_r_tau=4e-4, pinv_damping=1e-9, deadzone_px=0.0, speed_limit=(inf,) * 6,
        torque_limit=(inf,) * 6, kinematic=AdaptationConfig(box=inf), mapping=AdaptationConfig(box=inf),
        dynamic=AdaptationConfig(gamma=0.5, box=inf),
    )  # fmt: skip
    ctrl = HybridController(est, cfg)
    arm = RigidArm(setup.q0, dt=cfg.dt)
    goal = _goal(setup, setup.q0 + np.array([0.02, -0.02, 0.01, 0.02, -0.02, 0.02]))
    th_true = {"theta_k": true.theta_k, "theta_m": true.theta_m, "theta_d": true.theta_d}
    V: list[float] = []
    V_track: list[float] = []

    def record(c, cmd, a, y):
        if c.L is None:
            return
        dz = c.L @ (y - goal)
        s = cmd.diag.s
        v = 0.5 * s @ a.H() @ s + 0.5 * dz @ c.K1z @ dz
        V_track.append(float(v))
        for name, th in th_true.items():
            p = getattr(c, name)
            v += 0.5 * np.sum((p.theta - th) ** 2 / p.gain)
        V.append(float(v))

    _simulate(ctrl, setup, arm, StaticSetpoint(goal), 0.6, cfg.dt, record)
    Va, Vt = np.asarray(V), np.asarray(V_track)
    assert np.diff(Va).max() <= 1e-6 * Va[0]  # non-increasing, up to time-discretization error
    assert Va[-1] < Va[0] - 0.5 * Vt[0]  # and it falls: most of the tracking energy is gone
    assert Vt[-1] < 0.05 * Vt[0]


def _obs(setup, **kw):
    y, y_f = setup.measure(setup.q0, setup.points(0.0, STILL))
    base = {"t": 0.0, "q": setup.q0, "dq": np.zeros(6), "y": y, "y_f": y_f, "dy_f": np.zeros(9)}
    base.update(kw)
    return Observation(**base)


@pytest.mark.parametrize("bad", ["nan", "zero_depth", "invalid", "missing_fixed"])
def test_lost_feature_holds_freezes_adaptation_and_flags(rng, bad):
    setup = make_setup(rng)
    est = initial_estimates(setup.eih, setup.fixed, rng)
    ctrl = HybridController(est)
    good = _obs(setup)
    ref = TrajectorySample(good.y + 20.0, np.zeros(9), np.zeros(9))
    ctrl.step(good, ref)  # a normal step first
    th = (ctrl.theta_k.theta.copy(), ctrl.theta_m.theta.copy(), ctrl.theta_d.theta.copy())
    y = good.y.copy()
    kw: dict = {"dq": np.full(6, 0.1)}
    if bad == "nan":
        y[4] = np.nan
        kw["y"] = y
    elif bad == "zero_depth":
        y[2] = 0.0
        kw["y"] = y
    elif bad == "invalid":
        kw["valid"] = False
    else:
        kw["y_f"] = None
    cmd = ctrl.step(_obs(setup, **kw), ref)
    assert not cmd.diag.features_ok and not cmd.diag.adapting
    assert np.all(np.isfinite(cmd.tau))
    np.testing.assert_array_equal(ctrl.theta_k.theta, th[0])
    np.testing.assert_array_equal(ctrl.theta_m.theta, th[1])
    np.testing.assert_array_equal(ctrl.theta_d.theta, th[2])
    # the hold torque is estimated gravity minus damping: opposing the joint motion relative to gravity
    tau_still = ctrl.step(_obs(setup, dq=np.zeros(6), valid=False), ref).tau
    assert np.all((cmd.tau - tau_still) * 0.1 < 0)


def test_saturation_freezes_adaptation_and_clips(rng):
    setup = make_setup(rng)
    est = initial_estimates(setup.eih, setup.fixed, rng)
    ctrl = HybridController(est, ControllerConfig(torque_limit=(1.0,) * 6))
    good = _obs(setup, dq=np.full(6, 0.5))
    th = ctrl.theta_k.theta.copy()
    cmd = ctrl.step(good, TrajectorySample(good.y + 40.0, np.zeros(9), np.zeros(9)))
    assert cmd.diag.saturated and not cmd.diag.adapting
    assert np.all(np.abs(cmd.tau) <= 1.0)
    np.testing.assert_array_equal(ctrl.theta_k.theta, th)


def test_estimates_stay_in_their_box_under_sustained_error(rng):
    """Sustained error with adaptation running (no saturation freeze): estimates move, reach their box and stay in it."""
    setup = make_setup(rng)
    est = initial_estimates(setup.eih, setup.fixed, rng)
    fast = AdaptationConfig(gamma=200.0)
    cfg = ControllerConfig(
        freeze_when_saturated=False, kinematic=fast, mapping=fast, dynamic=AdaptationConfig(gamma=200.0)
    )
    for ctrl in (HybridController(est, cfg), ReferenceController(est, cfg)):
        obs = _obs(setup, dq=np.array([0.5, -0.4, 0.3, 0.6, -0.5, 0.4]), dy_f=np.full(9, 30.0))
        ref = TrajectorySample(obs.y + 80.0, np.zeros(9), np.zeros(9))
        adapting = [ctrl.step(obs, ref).diag.adapting for _ in range(3000)]
        assert all(adapting)
        for name in ("theta_k", "theta_m", "theta_e", "theta_d"):
            p = getattr(ctrl, name, None)
            if p is not None:
                assert not np.allclose(p.theta, p.theta0), f"{name} never moved"
                assert p.at_bound > 0, f"{name} never reached its box: the projection is not exercised"
                assert np.all(p.theta >= p.lo - 1e-12) and np.all(p.theta <= p.hi + 1e-12)


def test_bad_joint_state_and_config_are_clear_errors(rng):
    setup = make_setup(rng)
    ctrl = HybridController(pack_estimates(setup.eih, setup.fixed))
    ref = TrajectorySample(np.zeros(9), np.zeros(9), np.zeros(9))
    with pytest.raises(ValueError, match="joint state"):
        ctrl.step(_obs(setup, q=np.full(6, np.nan)), ref)
    with pytest.raises(ValueError, match="K2"):
        ControllerConfig(K2=(1.0, 2.0))
    with pytest.raises(ValueError, match="unknown controller"):
        make_controller("pid", pack_estimates(setup.eih, setup.fixed))  # type: ignore[arg-type]


def test_sigma_modification_pulls_the_estimate_back_to_its_initial_value():
    from harvestvs.servo.adaptation import AdaptiveParameter

    theta0 = np.array([1.0, -2.0, 3.0])
    plain = AdaptiveParameter(theta0, np.zeros(3, int), AdaptationConfig(gamma=1.0))
    leaky = AdaptiveParameter(theta0, np.zeros(3, int), AdaptationConfig(gamma=1.0, leak=5.0))
    push = np.array([1.0, 1.0, -1.0])
    for _ in range(200):  # a constant push for 0.2 s
        plain.step(push, 1e-3)
        leaky.step(push, 1e-3)
    moved_plain = np.abs(plain.theta - theta0)
    moved_leaky = np.abs(leaky.theta - theta0)
    assert np.all(moved_leaky < 0.7 * moved_plain) and np.all(moved_leaky > 0)
    for _ in range(2000):  # no push: the leaky estimate relaxes to theta(0) (time constant 1/leak), the plain stays
        plain.step(np.zeros(3), 1e-3)
        leaky.step(np.zeros(3), 1e-3)
    np.testing.assert_allclose(leaky.theta, theta0, atol=1e-3 * np.abs(theta0).max())
    np.testing.assert_allclose(np.abs(plain.theta - theta0), moved_plain)


# ------------------------------------------------------------- image laws driven by measured frames


def _frames_setup(rng, **cfg):
    setup = make_setup(rng)
    est = initial_estimates(setup.eih, setup.fixed, np.random.default_rng(7))
    ctrl = HybridController(est, ControllerConfig(deadzone_px=0.0, **cfg))
    y, y_f = setup.measure(setup.q0, setup.points(0.0, STILL))
    return setup, ctrl, y, y_f


def _predicted(t, q, dq, y, y_f, measurement=None, settled=True):
    return Observation(t, q, dq, y, y_f, np.zeros(9), predicted=True, measurement=measurement, settled=settled)


def test_frames_law_steps_once_per_frame_with_the_capture_time_state(rng):
    """adapt_on="frames": a predicted observation alone never moves theta_k / theta_m; a frame moves them by
    exactly (t_c - t_prev) / (1 + |q_dot_c|^2 / v^2) * Psi^-1 Y(q_c, y_c, y_f, q_dot_c)^T K1 (y_c - y_d(t_c)),
    with the joint state *of the frame* and y_d at its capture time (not the observation's)."""
    from harvestvs.robot.fast import FastKinematics
    from harvestvs.servo import parameterization as par
    from harvestvs.servo.controller import Measurement

    setup, ctrl, y, y_f = _frames_setup(rng)
    dt = ctrl.cfg.dt
    q_now, dq_now = setup.q0 + 0.01, np.full(6, 0.3)
    q_c, dq_c = setup.q0 - 0.004, np.array([0.05, -0.1, 0.2, 0.0, 0.1, -0.2])
    refs = {k: TrajectorySample(y + 3.0 + 0.1 * k, np.zeros(9), np.zeros(9)) for k in range(60)}
    first = Measurement(0.010, q_c, dq_c, y, y_f, np.zeros(9))
    y_c = y + np.tile([2.0, -1.5, 0.8], 3)
    second = Measurement(0.043, q_c, dq_c, y_c, y_f, np.zeros(9))
    th_k0 = None
    for k in range(60):
        t = k * dt
        m = first if k == 20 else second if k == 53 else None
        if k == 53:
            th_k0, th_m0 = ctrl.theta_k.theta.copy(), ctrl.theta_m.theta.copy()
        ctrl.step(_predicted(t, q_now, dq_now, y + 5.0, y_f, m), refs[k])
        if k == 52:
            assert ctrl.frames_used == 0  # the first frame only starts the clock; no step between frames
    assert th_k0 is not None and ctrl.frames_used == 1
    arm_c = par.ArmState.from_jacobian(*FastKinematics()(q_c))
    e = y_c - refs[43].y  # y_d at the capture time 0.043 s = step 43
    dk, dm = par.hybrid_adaptation_directions(arm_c, y_c, y_f, dq_c, np.zeros(9), ctrl.K1 * e)
    h = (0.043 - 0.010) / (1.0 + dq_c @ dq_c / ctrl.cfg.normalize_speed**2)
    p = ctrl.theta_k
    expect_k = np.clip(th_k0 + h * p.gain * dk, p.lo, p.hi)
    np.testing.assert_allclose(ctrl.theta_k.theta, expect_k, rtol=1e-12, atol=1e-15)
    assert not np.allclose(ctrl.theta_k.theta, th_k0)
    pm = ctrl.theta_m
    np.testing.assert_allclose(ctrl.theta_m.theta, np.clip(th_m0 + h * pm.gain * dm, pm.lo, pm.hi), rtol=1e-12)


@pytest.mark.parametrize("fused", [True, False])
def test_the_innovation_option_steps_the_laws_on_the_estimators_innovation(rng, fused):
    """image_error="innovation": a frame steps theta_k / theta_m exactly as the tracking law but with
    ``innovation_gain * Measurement.innovation`` for ``y_c - y_d(t_c)``; a frame without one does not step."""
    from harvestvs.robot.fast import FastKinematics
    from harvestvs.servo import parameterization as par
    from harvestvs.servo.controller import Measurement

    setup, ctrl, y, y_f = _frames_setup(rng, image_error="innovation", innovation_gain=2.0)
    ctrl.fused = fused
    dt = ctrl.cfg.dt
    q_c, dq_c = setup.q0 - 0.004, np.array([0.05, -0.1, 0.2, 0.0, 0.1, -0.2])
    ref = TrajectorySample(y + 3.0, np.zeros(9), np.zeros(9))
    inn = np.tile([0.7, -0.4, 1.5], 3)
    frames = {
        20: Measurement(0.010, q_c, dq_c, y, y_f, np.zeros(9), None),  # starts the clock
        53: Measurement(0.043, q_c, dq_c, y + 1.0, y_f, np.zeros(9), None),  # no innovation: no step
        86: Measurement(0.076, q_c, dq_c, y + 1.0, y_f, np.zeros(9), inn),
    }
    th_k0 = th_m0 = None
    for k in range(90):
        if k == 86:
            assert ctrl.frames_used == 0
            th_k0, th_m0 = ctrl.theta_k.theta.copy(), ctrl.theta_m.theta.copy()
        ctrl.step(_predicted(k * dt, setup.q0, np.full(6, 0.3), y + 5.0, y_f, frames.get(k)), ref)
    assert ctrl.frames_used == 1 and th_k0 is not None and th_m0 is not None
    arm_c = par.ArmState.from_jacobian(*FastKinematics()(q_c))
    dk, dm = par.hybrid_adaptation_directions(arm_c, y + 1.0, y_f, dq_c, np.zeros(9), ctrl.K1 * (2.0 * inn))
    h = (0.076 - 0.043) / (1.0 + dq_c @ dq_c / ctrl.cfg.normalize_speed**2)
    p, pm = ctrl.theta_k, ctrl.theta_m
    np.testing.assert_allclose(p.theta, np.clip(th_k0 + h * p.gain * dk, p.lo, p.hi), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(pm.theta, np.clip(th_m0 + h * pm.gain * dm, pm.lo, pm.hi), rtol=1e-12, atol=1e-15)
    assert not np.allclose(p.theta, th_k0)
    with pytest.raises(ValueError, match='innovation needs adapt_on = "frames"'):
        ControllerConfig(image_error="innovation", adapt_on="steps")
    with pytest.raises(ValueError, match="image_error must be tracking, innovation or both"):
        ControllerConfig(image_error="innov")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match='both needs adapt_on = "frames"'):
        ControllerConfig(image_error="both", adapt_on="steps")


@pytest.mark.parametrize("fused", [True, False])
def test_both_steps_the_laws_on_the_tracking_error_plus_the_innovation(rng, fused):
    """image_error="both": ``e = (y_c - y_d(t_c)) + innovation_gain * innovation``; a frame without an innovation
    steps on the tracking error alone."""
    from harvestvs.robot.fast import FastKinematics
    from harvestvs.servo import parameterization as par
    from harvestvs.servo.controller import Measurement

    setup, ctrl, y, y_f = _frames_setup(rng, image_error="both", innovation_gain=2.0)
    ctrl.fused = fused
    dt = ctrl.cfg.dt
    q_c, dq_c = setup.q0 - 0.004, np.array([0.05, -0.1, 0.2, 0.0, 0.1, -0.2])
    refs = {k: TrajectorySample(y + 3.0 + 0.1 * k, np.zeros(9), np.zeros(9)) for k in range(90)}
    inn = np.tile([0.7, -0.4, 1.5], 3)
    frames = {
        20: Measurement(0.010, q_c, dq_c, y, y_f, np.zeros(9), None),  # starts the clock
        53: Measurement(0.043, q_c, dq_c, y + 1.0, y_f, np.zeros(9), None),  # tracking error alone
        86: Measurement(0.076, q_c, dq_c, y + 1.0, y_f, np.zeros(9), inn),
    }
    th_k0 = None
    for k in range(90):
        if k == 86:
            assert ctrl.frames_used == 1
            th_k0 = ctrl.theta_k.theta.copy()
        ctrl.step(_predicted(k * dt, setup.q0, np.full(6, 0.3), y + 5.0, y_f, frames.get(k)), refs[k])
    assert ctrl.frames_used == 2 and th_k0 is not None
    arm_c = par.ArmState.from_jacobian(*FastKinematics()(q_c))
    e = (y + 1.0 - refs[76].y) + 2.0 * inn  # y_d at the capture time 0.076 s = step 76
    dk, _ = par.hybrid_adaptation_directions(arm_c, y + 1.0, y_f, dq_c, np.zeros(9), ctrl.K1 * e)
    h = (0.076 - 0.043) / (1.0 + dq_c @ dq_c / ctrl.cfg.normalize_speed**2)
    p = ctrl.theta_k
    np.testing.assert_allclose(p.theta, np.clip(th_k0 + h * p.gain * dk, p.lo, p.hi), rtol=1e-12, atol=1e-15)


def test_frames_law_waits_for_settling_and_skips_gaps(rng):
    from harvestvs.servo.controller import Measurement

    def run(settled, gap, **cfg):
        setup, ctrl, y, y_f = _frames_setup(rng, **cfg)
        ref = TrajectorySample(y + 4.0, np.zeros(9), np.zeros(9))
        th_d0 = ctrl.theta_d.theta.copy()
        dq = np.full(6, 0.1)
        for t_c in (0.0, gap, 2 * gap):
            t = t_c + 0.001
            m = Measurement(t_c, setup.q0, dq, y + 1.0, y_f, np.zeros(9))
            ctrl.step(_predicted(t, setup.q0, dq, y, y_f, m, settled=settled), ref)
        return ctrl, th_d0

    ctrl, th_d0 = run(True, 0.033)
    assert ctrl.frames_used == 2
    ctrl, th_d0 = run(False, 0.033)
    assert ctrl.frames_used == 0 and np.allclose(ctrl.theta_k.normalized, 0.0)
    assert not np.allclose(ctrl.theta_d.theta, th_d0)  # the dynamic law is not held back by settling
    ctrl, _ = run(True, 0.2)  # frames 0.2 s apart (a loss in between): no step
    assert ctrl.frames_used == 0
    ctrl, _ = run(True, 0.2, max_frame_gap_s=0.5)
    assert ctrl.frames_used == 2


def test_steps_law_and_measured_observations_adapt_every_step(rng):
    """adapt_on="steps" (the paper's continuous law) and a plain measured observation adapt at every step,
    with the step normalized by the joint speed."""
    for cfg, predicted in (({"adapt_on": "steps"}, True), ({}, False)):
        setup, ctrl, y, y_f = _frames_setup(rng, **cfg)
        ref = TrajectorySample(y + 4.0, np.zeros(9), np.zeros(9))
        dq = np.full(6, 0.2)
        obs = Observation(0.0, setup.q0, dq, y, y_f, np.zeros(9), predicted=predicted)
        th0 = ctrl.theta_k.theta.copy()
        ctrl.step(obs, ref)
        assert not np.allclose(ctrl.theta_k.theta, th0)
        assert ctrl.frames_used == 0


def _twins(kind, seed, **cfg):
    """The same controller twice: the fused compiled step and the step-by-step form (``fused = False``)."""
    setup = make_setup(np.random.default_rng(seed))
    est = initial_estimates(setup.eih, setup.fixed, np.random.default_rng(seed + 1))
    config = dataclasses.replace(ControllerConfig(), **cfg)
    fast, slow = make_controller(kind, est, config), make_controller(kind, est, config)
    assert fast.fused
    slow.fused = False
    return setup, fast, slow


def _estimates(ctrl):
    laws = ("kinematic", "mapping", "dynamic") if ctrl.kind == "hybrid" else ("eye_in_hand", "dynamic")
    return np.concatenate([getattr(ctrl, name).theta for name in laws])


@pytest.mark.parametrize(
    ("kind", "cfg"),
    [("hybrid", {}), ("reference", {}), ("hybrid", {"adapt_on": "steps", "diag_every": 1}),
     ("hybrid", {"torque_limit": (20.0, 20.0, 8.0, 2.0, 2.0, 2.0)}),
     ("hybrid", {"freeze_when_saturated": False, "torque_limit": (20.0, 20.0, 8.0, 2.0, 2.0, 2.0)}),
     ("reference", {"normalize_speed": float("inf"), "deadzone_px": 0.0}),
     ("hybrid", {"kinematic": AdaptationConfig(leak=2.0), "dynamic": AdaptationConfig(gamma=0.5, leak=1.0)})],
)  # fmt: skip
def test_the_fused_step_equals_the_step_by_step_control_law(kind, cfg):
    """Closed loop on the rigid arm with measured, predicted (with and without a frame), unsettled and lost
    observations: the compiled one-call step gives the same torques, diagnostics and estimates."""
    from harvestvs.servo.controller import Measurement

    setup, fast, slow = _twins(kind, 5, **cfg)
    arm = RigidArm(setup.q0)
    goal = _goal(setup, setup.q0 + np.array([0.03, -0.02, 0.02, 0.03, -0.03, 0.04]))
    t_prev_frame, saturated, held = None, False, False
    for k in range(400):
        t = k * 1e-3
        y, y_f = setup.measure(arm.q, setup.points(t, np.array([0.0, 0.02 * np.sin(3 * t), 0.0])))
        dy_f = np.full(9, 2.0 * np.cos(3 * t))
        phase = (k // 50) % 4
        if phase == 0:  # measured
            obs = Observation(t, arm.q.copy(), arm.dq.copy(), y, y_f, dy_f)
        elif phase == 3 and k % 50 in (10, 11, 12):  # lost features
            bad = y.copy()
            bad[2 if k % 2 else 0] = np.nan if k % 3 else -1.0
            obs = Observation(t, arm.q.copy(), arm.dq.copy(), bad, y_f, dy_f, valid=k % 50 != 12)
        else:  # predicted, a frame every 33 steps, unsettled in phase 2
            m = None
            if k % 33 == 0:
                m = Measurement(t - 0.004, arm.q - 0.001, arm.dq.copy(), y + 0.5, y_f, dy_f)
                t_prev_frame = t
            obs = Observation(t, arm.q.copy(), arm.dq.copy(), y + 0.2, y_f, dy_f, predicted=True, measurement=m,
                              settled=phase != 2)  # fmt: skip
        fast.adapt = slow.adapt = k < 300 or k >= 350  # a phase layer freezing adaptation for a while
        ref = StaticSetpoint(goal)(t)
        a, b = fast.step(obs, ref), slow.step(obs, ref)
        saturated, held = saturated or a.diag.saturated, held or not a.diag.features_ok
        np.testing.assert_allclose(a.tau, b.tau, rtol=1e-9, atol=1e-9)
        for name in Diagnostics_fields():
            va, vb = getattr(a.diag, name), getattr(b.diag, name)
            np.testing.assert_allclose(np.asarray(va, float), np.asarray(vb, float), rtol=1e-9, atol=1e-9,
                                       equal_nan=True, err_msg=f"{name} at step {k}")  # fmt: skip
        np.testing.assert_allclose(_estimates(fast), _estimates(slow), rtol=1e-10, atol=1e-12)
        arm.step(a.tau)
    assert t_prev_frame is not None and fast.frames_used == slow.frames_used
    assert fast.frames_used > 0 or cfg  # the default exercises the frames law
    assert held and (saturated or "torque_limit" not in cfg)  # holding (and saturation) were exercised
    frozen = "torque_limit" in cfg and cfg.get("freeze_when_saturated", True)  # saturated throughout: frozen
    assert frozen != (not np.allclose(_estimates(fast), _estimates(_twins(kind, 5, **cfg)[1])))  # estimates moved


def Diagnostics_fields():
    from harvestvs.servo.controller import Diagnostics

    return Diagnostics._fields


def test_a_subclassed_law_or_the_square_variant_runs_step_by_step(rng, monkeypatch):
    from harvestvs.servo import _kernels
    from harvestvs.servo.laws import KinematicLaw

    setup = make_setup(rng)
    est = initial_estimates(setup.eih, setup.fixed, rng)
    y, y_f = setup.measure(setup.q0, setup.points(0.0, STILL))
    obs, ref = (
        Observation(0.0, setup.q0, np.zeros(6), y, y_f, np.zeros(9)),
        TrajectorySample(y + 3.0, np.zeros(9), np.zeros(9)),
    )
    calls = []
    fused = _kernels.servo_step
    monkeypatch.setattr(_kernels, "servo_step", lambda *a: calls.append(1) or fused(*a))

    class Mine(KinematicLaw):
        def direction(self, *a):
            return 2.0 * super().direction(*a)

    ctrl = HybridController(est)
    ctrl.step(obs, ref)
    assert len(calls) == 1
    ctrl.kinematic = Mine(est.theta_k, ctrl.cfg.kinematic)  # a law swapped in: its equations must run
    ctrl.step(obs, ref)
    make_controller("hybrid", est, ControllerConfig(square=True)).step(obs, ref)
    assert len(calls) == 1
    # a stock class with a patched method (a user trying a variant in place) also runs step by step
    stock_direction = KinematicLaw.direction
    monkeypatch.setattr(KinematicLaw, "direction", lambda self, *a: 2.0 * stock_direction(self, *a))
    patched = HybridController(est)
    patched.step(obs, ref)
    assert len(calls) == 1
    monkeypatch.undo()
    unpatched = HybridController(est)
    unpatched.step(obs, ref)
    assert unpatched.fused and not unpatched._patched


def test_at_frame_rate_scales_K1_with_the_camera_rate():
    """Below ``K1_frame_rate_hz``: ``K1 * rate / K1_frame_rate_hz`` (a scalar and a 9-entry K1), idempotent; at or
    above it and with 0: unchanged; bad rates are errors."""
    k9 = (4e-4, 4e-4, 2e-4) * 3
    cfg = ControllerConfig(K1=k9, K1_frame_rate_hz=30.0)
    at15 = at_frame_rate(cfg, 15.0)
    np.testing.assert_allclose(at15.K1, np.asarray(k9) / 2, rtol=1e-15)
    assert at15.K1_frame_rate_hz == 15.0 and at15.K2 == cfg.K2 and at15.lam == cfg.lam
    assert at_frame_rate(at15, 15.0) == at15  # applied twice: the same
    fast = ControllerConfig(K1=2e-4, K1_frame_rate_hz=30.0)
    assert at_frame_rate(fast, 60.0) is fast  # a faster camera: never stiffer than tuned
    assert at_frame_rate(fast, 10.0).K1 == pytest.approx(2e-4 / 3, rel=1e-15)  # a scalar K1
    off = ControllerConfig(K1=3e-4, K1_frame_rate_hz=0.0)
    assert at_frame_rate(off, 15.0) is off  # 0: K1 as given at every rate
    default = ControllerConfig()
    assert default.K1_frame_rate_hz == 0 and at_frame_rate(default, 15.0) is default  # the default: the spec's K1
    for bad in (0.0, -30.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="frame rate"):
            at_frame_rate(cfg, bad)
    # the controller applies what it is given: half the rate, half the stiffness
    setup = make_setup(np.random.default_rng(0))
    est = initial_estimates(setup.eih, setup.fixed, np.random.default_rng(1))
    c30 = HybridController(est, at_frame_rate(cfg, 30.0))
    c15 = HybridController(est, at_frame_rate(cfg, 15.0))
    np.testing.assert_allclose(c30.K1, 2 * c15.K1, rtol=1e-15)
