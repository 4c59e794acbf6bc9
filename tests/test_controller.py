"""Controllers without MuJoCo: convergence, the compiled step against the readable one, safe behaviour."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from harvestvs.servo import _kernels as kernels
from harvestvs.servo.adaptation import AdaptationConfig
from harvestvs.servo.controller import (
    ControllerConfig,
    HybridController,
    Observation,
    ReferenceController,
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

    setup, ctrl, y, y_f = _frames_setup(rng, image_error="tracking")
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


def test_the_blend_steps_the_image_laws_on_the_faded_tracking_error_plus_the_innovation(rng):
    """``gains.image_error = "blend"`` (the default): a frame steps theta_k / theta_m as the tracking law does, with
    ``w (y_c - y_d(t_c)) + innovation`` (``w = 1 / (1 + |q_dot_c|^2 / BLEND_SPEED^2)``) for ``y_c - y_d(t_c)``; a
    frame without an innovation does not step them."""
    from harvestvs.robot.fast import FastKinematics
    from harvestvs.servo import parameterization as par
    from harvestvs.servo.controller import BLEND_SPEED, Measurement

    setup, ctrl, y, y_f = _frames_setup(rng)
    dt = ctrl.cfg.dt
    q_c, dq_c = setup.q0 - 0.004, np.array([0.05, -0.1, 0.2, 0.0, 0.1, -0.2])
    refs = {k: TrajectorySample(y + 3.0 + 0.1 * k, np.zeros(9), np.zeros(9)) for k in range(90)}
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
        ctrl.step(_predicted(k * dt, setup.q0, np.full(6, 0.3), y + 5.0, y_f, frames.get(k)), refs[k])
    assert ctrl.frames_used == 1 and th_k0 is not None and th_m0 is not None
    w = 1.0 / (1.0 + dq_c @ dq_c / BLEND_SPEED**2)
    e = w * (y + 1.0 - refs[76].y) + inn  # y_d at the capture time 0.076 s = step 76
    arm_c = par.ArmState.from_jacobian(*FastKinematics()(q_c))
    dk, dm = par.hybrid_adaptation_directions(arm_c, y + 1.0, y_f, dq_c, np.zeros(9), ctrl.K1 * e)
    h = (0.076 - 0.043) / (1.0 + dq_c @ dq_c / ctrl.cfg.normalize_speed**2)
    p, pm = ctrl.theta_k, ctrl.theta_m
    np.testing.assert_allclose(p.theta, np.clip(th_k0 + h * p.gain * dk, p.lo, p.hi), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(pm.theta, np.clip(th_m0 + h * pm.gain * dm, pm.lo, pm.hi), rtol=1e-12, atol=1e-15)
    assert not np.allclose(p.theta, th_k0)
    with pytest.raises(ValueError, match="image_error must be tracking or blend"):
        ControllerConfig(image_error="innov")  # type: ignore[arg-type]


def test_frames_law_waits_for_settling_and_skips_gaps(rng, monkeypatch):
    from harvestvs.servo.controller import Measurement

    def run(settled, gap, **cfg):
        setup, ctrl, y, y_f = _frames_setup(rng, **cfg)
        ref = TrajectorySample(y + 4.0, np.zeros(9), np.zeros(9))
        th_d0 = ctrl.theta_d.theta.copy()
        dq = np.full(6, 0.1)
        for t_c in (0.0, gap, 2 * gap):
            t = t_c + 0.001
            m = Measurement(t_c, setup.q0, dq, y + 1.0, y_f, np.zeros(9), np.full(9, 0.5))  # with its innovation
            ctrl.step(_predicted(t, setup.q0, dq, y, y_f, m, settled=settled), ref)
        return ctrl, th_d0

    ctrl, th_d0 = run(True, 0.033)
    assert ctrl.frames_used == 2
    ctrl, th_d0 = run(False, 0.033)
    assert ctrl.frames_used == 0 and np.allclose(ctrl.theta_k.normalized, 0.0)
    assert not np.allclose(ctrl.theta_d.theta, th_d0)  # the dynamic law is not held back by settling
    ctrl, _ = run(True, 0.2)  # frames 0.2 s apart (a loss in between): no step
    assert ctrl.frames_used == 0
    from harvestvs.servo import controller

    monkeypatch.setattr(controller, "MAX_FRAME_GAP_S", 0.5)  # the gap is the module's constant
    ctrl, _ = run(True, 0.2)
    assert ctrl.frames_used == 2


def test_steps_law_and_measured_observations_adapt_every_step(rng):
    """A plain measured observation (not an estimator's prediction) adapts at every step, with the step normalized by
    the joint speed."""
    for cfg, predicted in (({}, False),):
        setup, ctrl, y, y_f = _frames_setup(rng, **cfg)
        ref = TrajectorySample(y + 4.0, np.zeros(9), np.zeros(9))
        dq = np.full(6, 0.2)
        obs = Observation(0.0, setup.q0, dq, y, y_f, np.zeros(9), predicted=predicted)
        th0 = ctrl.theta_k.theta.copy()
        ctrl.step(obs, ref)
        assert not np.allclose(ctrl.theta_k.theta, th0)
        assert ctrl.frames_used == 0


def _same_laws(kind):
    """The stock laws as subclasses that change nothing: a controller given them runs the readable step."""
    from harvestvs.servo import laws

    names = {"kinematic": laws.KinematicLaw, "mapping": laws.MappingLaw, "dynamic": laws.DynamicLaw}
    if kind == "reference":
        names = {"eye_in_hand": laws.EyeInHandLaw, "dynamic": laws.DynamicLaw}
    return {name: type(f"Same{cls.__name__}", (cls,), {}) for name, cls in names.items()}


def _twins(kind, seed, **cfg):
    """The same controller twice: the compiled step (the stock laws) and the readable step (the same laws, subclassed)."""
    setup = make_setup(np.random.default_rng(seed))
    est = initial_estimates(setup.eih, setup.fixed, np.random.default_rng(seed + 1))
    config = dataclasses.replace(ControllerConfig(), **cfg)
    fast, slow = make_controller(kind, est, config), make_controller(kind, est, config, laws=_same_laws(kind))
    assert fast.compiled and not slow.compiled
    return setup, fast, slow


def _estimates(ctrl):
    laws = ("kinematic", "mapping", "dynamic") if ctrl.kind == "hybrid" else ("eye_in_hand", "dynamic")
    return np.concatenate([getattr(ctrl, name).theta for name in laws])


@pytest.mark.parametrize(
    ("kind", "cfg"),
    [("hybrid", {}), ("reference", {}), ("hybrid", {"identify": False}),
     ("hybrid", {"torque_limit": (20.0, 20.0, 8.0, 2.0, 2.0, 2.0)}),
     ("hybrid", {"freeze_when_saturated": False, "torque_limit": (20.0, 20.0, 8.0, 2.0, 2.0, 2.0)}),
     ("reference", {"normalize_speed": float("inf"), "deadzone_px": 0.0}),
     ("hybrid", {"kinematic": AdaptationConfig(gamma=3.0), "dynamic": AdaptationConfig(gamma=0.2, box=0.5)}),
     ("hybrid", {"image_error": "tracking"})],
)  # fmt: skip
def test_the_compiled_step_equals_the_readable_control_law(kind, cfg):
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
                inn = None if k % 99 == 0 else np.full(9, 0.3)  # now and then a frame without an innovation
                m = Measurement(t - 0.004, arm.q - 0.001, arm.dq.copy(), y + 0.5, y_f, dy_f, inn)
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


def test_the_step_is_chosen_once_by_the_laws_the_controller_is_given(rng, monkeypatch):
    """The stock laws run the compiled step; a law class a user gives runs the readable step (its methods are
    called); the laws cannot be swapped after the controller is built (the step would not follow)."""
    from harvestvs.servo import _kernels
    from harvestvs.servo.laws import KinematicLaw

    setup = make_setup(rng)
    est = initial_estimates(setup.eih, setup.fixed, rng)
    y, y_f = setup.measure(setup.q0, setup.points(0.0, STILL))
    obs, ref = (
        Observation(0.0, setup.q0, np.zeros(6), y, y_f, np.zeros(9)),
        TrajectorySample(y + 3.0, np.zeros(9), np.zeros(9)),
    )
    calls, mine = [], []
    compiled = _kernels.servo_step
    monkeypatch.setattr(_kernels, "servo_step", lambda *a: calls.append(1) or compiled(*a))

    class Mine(KinematicLaw):
        def direction(self, *a):
            mine.append(1)
            return 2.0 * super().direction(*a)

    stock = HybridController(est)
    stock.step(obs, ref)
    assert stock.compiled and len(calls) == 1
    user = HybridController(est, kinematic=Mine)
    user.step(obs, ref)
    assert not user.compiled and len(calls) == 1 and mine == [1] and isinstance(user.kinematic, Mine)
    with pytest.raises(AttributeError):
        stock.kinematic = Mine(est.theta_k, stock.cfg.kinematic)  # type: ignore[misc]
    with pytest.raises(ValueError, match="has no law 'mapping'"):
        make_controller("reference", est, laws={"mapping": Mine})


def test_the_secondary_task_acts_in_the_image_tasks_null_space_and_keeps_joints_off_their_limits():
    """``joint_reference``'s null-space task: the wrist's counter-rotation since the start posture (q4 - q6; planted as
    the near-null direction, as at q5 ~ 0) is undone at ~``null_gain``; the image rate ``Q dq_r`` barely changes; a
    joint past 85 % of its limit is pulled back only as far as the image lets it. A joint within 97 % of its limit is
    never driven further out."""
    rng = np.random.default_rng(5)
    Q = rng.normal(size=(9, 6)) * 100.0
    n = np.array([0.0, 0.0, 0.0, 1.0, 0.0, -1.0]) / np.sqrt(2)  # the counter-rotation
    Q -= np.outer(Q @ n, n) * (1 - 1e-4)  # Q n ~ 1e-4 of what it was: a wrist at its singularity
    y_dot_r = rng.normal(size=9) * 10.0
    lim, vlim = np.full(6, 2 * np.pi), np.full(6, 10.0)

    def ref(q, q_rest, gain):
        dq_r, _, _ = kernels.joint_reference(Q, y_dot_r, 1e-3, vlim, np.zeros(6), True, 1e-3, 0.01, q, q_rest.copy(),
                                             gain, lim)  # fmt: skip
        return dq_r

    rest = np.zeros(6)
    base = ref(0.5 * n, rest, 0.0)
    with_task = ref(0.5 * n, rest, 2.0)
    # init=True sets q_rest to q: the drift is measured from a rest given by hand
    dq_r, _, _ = kernels.joint_reference(Q, y_dot_r, 1e-3, vlim, np.zeros(6), False, 1e-3, 0.01, 0.5 * n, rest.copy(),
                                         2.0, lim)  # fmt: skip
    pull = dq_r - base
    assert pull @ n == pytest.approx(-2.0 * 0.5, rel=0.02)  # back toward the rest at null_gain
    assert np.linalg.norm(Q @ pull) < 1e-3 * np.linalg.norm(Q @ base)  # the image does not feel it
    near = np.array([0.9 * lim[0], 0, 0, 0, 0, 0])  # joint 1 past 85 %: a direction the image sees
    dq_near, _, _ = kernels.joint_reference(Q, y_dot_r, 1e-3, vlim, np.zeros(6), False, 1e-3, 0.01, near, near.copy(),
                                            2.0, lim)  # fmt: skip
    assert abs(dq_near[0] - base[0]) < 0.05 * 2.0 * 10 * 0.05 * lim[0]  # hardly: the image task wins
    np.testing.assert_allclose(with_task, base, atol=1e-9)  # on init the rest is the posture itself: no pull
    # at the stop: the joint's reference never goes further out (the others unchanged)
    q = np.zeros(6)
    q[2] = 0.98 * lim[2] * np.sign(base[2])  # where the image task drives it outward
    assert ref(q, q, 0.0)[2] == pytest.approx(base[2], rel=1e-12)  # no secondary task: no stop either
    out = ref(q, q, 1e-9)
    assert abs(base[2]) > 1e-3 and out[2] == 0.0
    np.testing.assert_allclose(np.delete(out, 2), np.delete(base, 2), rtol=1e-6)
    q[2] = -q[2]  # at the other stop the same reference drives it inward: left alone
    assert ref(q, q, 1e-9)[2] == pytest.approx(base[2], rel=1e-6)
