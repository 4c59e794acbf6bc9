"""The harvest layer without MuJoCo: approach trajectory, joint paths and their torque law, IK for the phases,
the planner, and the phase machine's failure handling."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from harvestvs.camera import CameraSpec, Intrinsics, RGBDCamera
from harvestvs.estimation.estimator import EstimatorConfig
from harvestvs.estimation.factory import make_estimator
from harvestvs.harvest.agent import STRAIGHT, ArmInput, Phase, PickAgent, PickRecord, Target, retry_views
from harvestvs.harvest.config import PickConfig
from harvestvs.harvest.correction import FixedCameraCorrection
from harvestvs.harvest.motion import JointPath, JointTracker
from harvestvs.harvest.planner import Planner
from harvestvs.harvest.reach import IK_TOL, VIEW_POSTURE, aim_camera, along_tool, cup_down, flange_pose, solve_ik
from harvestvs.robot.dynamics import theta_d_from
from harvestvs.robot.kinematics import geometric_jacobian
from harvestvs.robot.params import UR5
from harvestvs.robot.pinocchio_model import build_model, inverse_dynamics
from harvestvs.robot.tool import SUCTION_CUP
from harvestvs.servo.controller import make_controller
from harvestvs.servo.estimates import Calibration, pack_estimates
from harvestvs.servo.trajectories import ApproachSpiral
from harvestvs.transforms import make_T
from harvestvs.validation import FieldError

CAM = RGBDCamera(Intrinsics.d435i(), 1000.0, make_T(np.eye(3), np.array([0.0, -0.065, 0.025])))


def _spiral() -> tuple[ApproachSpiral, np.ndarray]:
    x = np.array([[0.01, 0.02, 0.40], [-0.02, 0.0, 0.41], [0.015, -0.02, 0.405]])
    y0 = CAM.project(x).ravel()
    return ApproachSpiral.to_image(CAM, y0, CAM.project(np.array([0.0, 0.06, 0.3])), 2.0, 12.0, 1.5), y0


def test_approach_spiral_starts_on_the_first_image_and_ends_on_the_goal():
    traj, y0 = _spiral()
    np.testing.assert_allclose(traj(0.0).y, y0, atol=1e-9)
    end = traj(2.0)
    c = CAM.back_project(end.y.reshape(3, 3)).mean(axis=0)
    np.testing.assert_allclose(c, [0.0, 0.06, 0.3], atol=1e-9)  # centroid exactly at the goal
    np.testing.assert_allclose(traj(2.5).y, end.y, atol=1e-12)  # at rest afterwards
    assert np.allclose(traj(2.5).dy, 0.0) and np.allclose(traj(2.5).ddy, 0.0)
    # the spiral really circles: mid-way the centroid is off the straight line between start and goal
    mid = CAM.project(CAM.back_project(traj(0.7).y.reshape(3, 3)).mean(axis=0))[:2]
    a, b = np.asarray(traj.start_px), np.asarray(traj.goal_px)
    ab = (b - a) / np.linalg.norm(b - a)
    d = mid - a
    assert abs(ab[0] * d[1] - ab[1] * d[0]) > 2.0


@pytest.mark.parametrize("t", [0.3, 0.9, 1.6])
def test_approach_spiral_derivatives_match_finite_differences(t):
    traj, _ = _spiral()
    h = 1e-5
    fd = (traj(t + h).y - traj(t - h).y) / (2 * h)
    fdd = (traj(t + h).dy - traj(t - h).dy) / (2 * h)
    np.testing.assert_allclose(traj(t).dy, fd, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(traj(t).ddy, fdd, rtol=1e-4, atol=1e-3)


def test_approach_spiral_rejects_bad_timing():
    traj, _ = _spiral()
    with pytest.raises(ValueError, match="positive"):
        ApproachSpiral(CAM, traj.offsets, traj.start_px, traj.goal_px, 400.0, 300.0, 0.0)


def test_joint_path_respects_the_speed_limit_and_its_derivatives():
    q0, q1 = np.zeros(6), np.array([1.0, -0.5, 0.3, 0.0, 2.0, -1.0])
    path = JointPath.plan(np.vstack([q0, q1]), 1.0, joint_speed=2.0)
    ts = np.linspace(1.0, path.t_end, 400)
    dq = np.array([path(t)[1] for t in ts])
    assert np.max(np.abs(dq)) <= 2.0 + 1e-9
    assert np.max(np.abs(dq)) > 1.9  # and uses it
    np.testing.assert_allclose(path(1.0)[0], q0)
    np.testing.assert_allclose(path(path.t_end + 1)[0], q1)
    t, h = 1.0 + 0.37 * path.duration, 1e-6
    np.testing.assert_allclose(path(t)[1], (path(t + h)[0] - path(t - h)[0]) / (2 * h), atol=1e-6)
    np.testing.assert_allclose(path(t)[2], (path(t + h)[1] - path(t - h)[1]) / (2 * h), atol=1e-4)
    with pytest.raises(ValueError, match="finite"):
        JointPath.plan(np.array([[np.nan] * 6]), 0.0, 1.0)


def test_joint_tracker_on_the_path_is_inverse_dynamics():
    """On track (q = q_d, dq = dq_d) the law reduces to Y_d(q, dq, dq_d, ddq_d) theta_d = M ddq_d + C dq_d + g."""
    path = JointPath.plan(np.vstack([VIEW_POSTURE, VIEW_POSTURE + 0.4]), 0.0, 1.5)
    tracker = JointTracker(theta_d_from(UR5))
    tracker.lim = np.full(6, np.inf)
    model = build_model(UR5)
    data = model.createData()
    for t in (0.1, 0.3, 0.5):
        q, dq, ddq = path(t)
        np.testing.assert_allclose(tracker(path, t, q, dq), inverse_dynamics(model, data, q, dq, ddq), atol=1e-8)
    q, dq, _ = path(0.3)
    pushed = tracker(path, 0.3, q + 0.01, dq)
    assert np.all(np.sign(pushed - tracker(path, 0.3, q, dq))[:3] < 0)  # pulled back toward the path


def test_aim_camera_puts_the_camera_in_front_of_the_point():
    p = np.array([0.1, 0.78, 0.15])
    q = aim_camera(p, 0.42, np.asarray(CAM.T_parent_cam), VIEW_POSTURE)
    assert q is not None
    T = flange_pose(q) @ np.asarray(CAM.T_parent_cam)
    np.testing.assert_allclose(T[:3, 3], p - [0, 0.42, 0], atol=1e-5)
    np.testing.assert_allclose(T[:3, 2], [0, 1, 0], atol=1e-5)  # optical axis at the wall
    assert T[2, 1] < -0.99  # image down is world down
    assert aim_camera(np.array([0.0, 2.5, 0.0]), 0.4, np.asarray(CAM.T_parent_cam), VIEW_POSTURE) is None


def test_along_tool_moves_the_lip_on_a_straight_line():
    q = aim_camera(np.array([0.0, 0.78, 0.1]), 0.42, np.asarray(CAM.T_parent_cam), VIEW_POSTURE)
    assert q is not None
    path = along_tool(q, 0.2, SUCTION_CUP.T_flange_lip)
    assert path is not None
    T0 = flange_pose(path[0])
    for qi in path:
        T = flange_pose(qi)
        d = T[:3, 3] - T0[:3, 3]
        np.testing.assert_allclose(np.cross(d, T0[:3, 2]), 0.0, atol=1e-5)  # along the tool axis
        np.testing.assert_allclose(T[:3, :3], T0[:3, :3], atol=1e-5)
    assert np.linalg.norm(flange_pose(path[-1])[:3, 3] - T0[:3, 3]) == pytest.approx(0.2, abs=1e-5)


def _numpy_tool_ik(T_target, q, T_e_tool, iters):
    """The damped least-squares loop the compiled kernel implements, in numpy (pinocchio-matched kinematics)."""
    err = np.inf
    for _ in range(iters):
        T_be = flange_pose(q)
        J = geometric_jacobian(q, UR5)[1]
        T = T_be @ T_e_tool
        Rerr = T_target[:3, :3] @ T[:3, :3].T
        e = np.r_[T_target[:3, 3] - T[:3, 3], 0.5 * np.array([Rerr[2, 1] - Rerr[1, 2], Rerr[0, 2] - Rerr[2, 0],
                                                               Rerr[1, 0] - Rerr[0, 1]])]  # fmt: skip
        err = float(np.linalg.norm(e))
        if err < 1e-9:
            break
        Jt = J.copy()
        Jt[:3] = J[:3] + np.cross(J[3:].T, T[:3, 3] - T_be[:3, 3]).T
        dq = Jt.T @ np.linalg.solve(Jt @ Jt.T + 1e-6 * np.eye(6), e)
        n = float(np.linalg.norm(dq))
        q = q + (dq * 0.3 / n if n > 0.3 else dq)
    return q, err


def test_compiled_tool_ik_is_the_numpy_loop_and_reaches_the_pose():
    rng = np.random.default_rng(7)
    tool = SUCTION_CUP.T_flange_lip
    for _ in range(6):
        q0 = rng.uniform(-2.0, 2.0, 6)
        target = flange_pose(q0 + rng.normal(0.0, 0.2, 6)) @ tool
        q, err = solve_ik(target, q0, tool, iters=150)
        q_ref, err_ref = _numpy_tool_ik(target, q0.copy(), tool, 150)
        np.testing.assert_allclose(q, q_ref, atol=1e-9)
        assert err == pytest.approx(err_ref, rel=1e-6, abs=1e-12)
        assert err < IK_TOL
        np.testing.assert_allclose(flange_pose(q) @ tool, target, atol=1e-5)
    far = make_T(np.eye(3), np.array([0.0, 2.5, 0.0]))  # out of the UR5's reach (0.85 m)
    assert solve_ik(far, VIEW_POSTURE, tool, iters=150)[1] > 0.5


def test_cup_down_points_the_cup_at_the_ground():
    q = cup_down(np.array([0.05, 0.37, 0.2]), VIEW_POSTURE, SUCTION_CUP.T_flange_lip)
    assert q is not None
    T = flange_pose(q) @ SUCTION_CUP.T_flange_lip
    np.testing.assert_allclose(T[:3, 3], [0.05, 0.37, 0.2], atol=1e-5)
    np.testing.assert_allclose(T[:3, 2], [0, 0, -1], atol=1e-5)


def test_planner_dedupes_updates_and_keeps_the_arms_apart():
    pl = Planner(min_separation=0.3)
    I4 = np.eye(4)
    new = pl.add_detections(np.array([[-0.2, 0, 1.0], [0.1, 0, 1.0], [0.5, 0, 1.1], [np.nan, 0, 1]]), I4, stop=0)
    assert [f is not None for f in new] == [True, True, True, False]
    again = pl.add_detections(np.array([[-0.17, 0.01, 1.0]]), I4, stop=1)
    assert again == [None] and pl.fruits[0].p_row[0] == pytest.approx(-0.17)  # the latest look wins
    ids = [f.id for f in pl.fruits]
    assert pl.next_for(0, 0.0, None, ids).id == 0  # left arm: x < 0
    assert pl.next_for(1, 0.0, None, ids).id == 1  # right arm: lowest x first (the way the base travels)
    assert pl.next_for(1, 0.0, 0.0, ids).id == 2  # fruit 1 is too near the other arm's target
    assert pl.next_for(1, 0.0, 0.3, ids) is None
    assert pl.waiting_for(1, 0.0, ids) and not pl.waiting_for(0, 0.0, [1, 2])


def _affine_camera_error(p: np.ndarray) -> np.ndarray:
    """What a fixed camera 2 m away with 20 % focal, 25 % depth scale, 6 deg and 3 cm errors does to base points:
    an affine map (module docstring of harvest.correction)."""
    R = Rotation.from_euler("xyz", [6, -4, 5], degrees=True).as_matrix()
    cam = np.array([0.0, -0.35, 2.4])
    S = np.diag([1.2, 0.8, 1.25])  # scales along the camera's axes, depth last
    x = p - cam
    return cam + np.array([0.03, -0.02, 0.01]) + x @ (R @ S).T


def test_the_fixed_camera_correction_learns_an_affine_error_from_seals_and_leaves_out_a_wrong_fruit():
    rng = np.random.default_rng(3)
    truth = np.column_stack([rng.uniform(-0.6, 0.6, 12), rng.uniform(0.55, 0.8, 12), rng.uniform(0.85, 1.3, 12)])
    est = _affine_camera_error(truth)
    assert np.linalg.norm(est - truth, axis=1).min() > 0.15  # the paper's uncertainty: tens of cm off
    corr = FixedCameraCorrection()
    np.testing.assert_array_equal(corr(est[0]), est[0])  # nothing learnt: the estimate as it is
    for i in range(3):
        assert corr.learn(est[i], truth[i] + rng.normal(0, 0.005, 3))
    assert corr.used == 3 and np.all(corr.A == 0)  # the median offset only
    for i in range(3, 8):
        assert corr.learn(est[i], truth[i] + rng.normal(0, 0.005, 3))
    held_out = np.linalg.norm(corr(est[8:]) - truth[8:], axis=1)
    assert held_out.max() < 0.04, held_out  # fruit it never saw: within a cup's reach
    # the cup sealed on a neighbour 0.2 m away: refused, the fit unchanged
    b = corr.b.copy()
    assert not corr.learn(est[9], truth[9] + np.array([0.2, 0.0, 0.05]))
    np.testing.assert_array_equal(corr.b, b)
    assert not corr.learn(est[9], np.array([np.nan, 0.0, 1.0]))
    assert not corr.learn(est[9], est[9] + 1.0)  # more than any camera here is off


def test_the_planner_moves_every_estimate_by_what_a_harvested_fruit_taught():
    pl = Planner(min_separation=0.3)
    T = np.eye(4)
    T[:3, 3] = [2.4, 0.0, 0.0]  # the row frame <- this stop's base
    bias = np.array([-0.10, 0.07, -0.03])
    truth_b = np.array([[-0.3, 0.6, 1.0], [-0.1, 0.65, 0.9], [0.2, 0.6, 1.2]])
    fruits = pl.add_detections(truth_b + bias, T, stop=2)
    np.testing.assert_allclose(pl.estimate(fruits[1]), truth_b[1] + bias + T[:3, 3])
    assert pl.learn(fruits[0], truth_b[0] + T[:3, 3])  # sealed where it hangs: the row frame
    for f, p in zip(fruits, truth_b, strict=True):
        np.testing.assert_allclose(pl.estimate(f), p + T[:3, 3], atol=1e-9)
    # a look at a later stop is corrected as it is registered: the same fruit, not a new one
    T2 = T.copy()
    T2[0, 3] += 1.2
    assert pl.add_detections(truth_b[2:] + bias - [1.2, 0, 0], T2, stop=3) == [None]
    off = Planner(min_separation=0.3, learn=False)
    f = off.add_detections(truth_b[:1] + bias, T, stop=0)[0]
    assert not off.learn(f, truth_b[0] + T[:3, 3])


def test_a_fruit_registered_twice_is_merged_once_the_correction_brings_its_looks_together():
    """The uncorrected camera's error depends on where in its view a fruit is, so the looks of one apple from two stops
    land apart and it is registered twice; once the seals teach the affine correction, the two lie within
    ``same_fruit_m`` and the later one is a ``duplicate``, whatever became of the first (harvested, active or pending),
    never attempted; a neighbour 9 cm away stays."""
    rng = np.random.default_rng(4)
    train = np.column_stack([rng.uniform(-0.6, 0.6, 6), rng.uniform(0.55, 0.8, 6), rng.uniform(0.85, 1.3, 6)])
    apple, neighbour = np.array([0.5, 0.6, 1.0]), np.array([0.59, 0.6, 1.0])
    T1 = np.eye(4)
    T1[0, 3] = 1.2  # the next stop: the base 1.2 m further along the row
    for status in ("harvested", "active", "pending"):
        pl = Planner(min_separation=0.3)
        fruits = pl.add_detections(_affine_camera_error(np.vstack([train, apple, neighbour])), np.eye(4), stop=0)
        twin = pl.add_detections(_affine_camera_error(apple[None] - T1[:3, 3]), T1, stop=1)[0]
        assert twin is not None and twin.status == "pending"  # the two looks: more than same_fruit_m apart
        first, near = fruits[6], fruits[7]
        first.status = status
        for f, p in zip(fruits[:6], train, strict=True):
            assert pl.learn(f, p)
            f.status = "harvested"
        assert np.linalg.norm(twin.p_row - first.p_row) < pl.same_fruit_m
        assert twin.status == "skipped" and twin.reason == "duplicate"
        assert near.status == "pending" and first.status == status


# -- the phase machine --------------------------------------------------------------------------------
def _agent(**pick: float) -> PickAgent:
    fixed = RGBDCamera(Intrinsics.d435i(), 1000.0, make_T(np.eye(3), np.array([0.0, -0.5, 1.0])))
    cal = Calibration(CAM, fixed)
    ctrl = make_controller("hybrid", pack_estimates(CAM, fixed))
    cfg = PickConfig(**pick)  # type: ignore[arg-type]
    new_estimator = lambda: make_estimator(EstimatorConfig(), cal, CameraSpec(30.0), 1e-3)  # noqa: E731
    return PickAgent(1, ctrl, cal, new_estimator, cfg, VIEW_POSTURE, 1e-3)


def _follow(agent: PickAgent, t0: float, t1: float, holding: bool = False, until: str | None = None) -> float:
    """Step the machine with the arm exactly on its path and no camera frames (to ``t1``, or until an event named
    ``until`` is logged)."""
    t = t0
    while t < t1 and not (until is not None and agent.events and agent.events[-1][3] == until):
        path = agent._path
        q, dq, _ = path(t) if path is not None else (VIEW_POSTURE, np.zeros(6), None)
        agent.step(ArmInput(t, q, dq, None, holding))
        t += 1e-3
    return t


def test_agent_reports_unreachable_without_starting():
    agent = _agent()
    assert agent.assign(Target(0, np.array([0.0, 3.0, 0.0])), 0.0, VIEW_POSTURE) == "unreachable"
    assert agent.phase is Phase.IDLE and agent.target is None


def test_agent_gives_up_on_a_fruit_it_never_sees():
    agent = _agent(lost_s=0.2, retries=1)
    assert agent.assign(Target(3, np.array([0.05, 0.78, 0.1])), 0.0, VIEW_POSTURE) is None
    assert agent.phase is Phase.VIEW
    _follow(agent, 0.0, 12.0)
    assert agent.phase is Phase.IDLE
    (rec,) = agent.records
    assert (rec.outcome, rec.reason, rec.attempts) == ("skipped", "not_in_view", 2)
    assert [e[3] for e in agent.events].count("failed") == 2


@pytest.mark.parametrize("outward", [-1.0, 1.0])
def test_retries_look_from_above_then_from_the_side_away_from_the_other_arm(outward):
    above, away, toward = retry_views(outward)
    p = np.array([0.05, 0.78, 0.1])
    eye = [p - 0.42 * d / np.linalg.norm(d) for d in (above, away, toward)]
    assert eye[0][2] > p[2] + 0.1  # from above
    assert np.sign(eye[1][0] - p[0]) == outward and np.sign(eye[2][0] - p[0]) == -outward
    agent = _agent(lost_s=0.2, retries=2)
    agent.retry_views = retry_views(outward)
    agent.assign(Target(3, p), 0.0, VIEW_POSTURE)
    cams = []
    t = 0.0
    while len(cams) < 3 and t < 20.0:
        t = _follow(agent, t, t + 0.05)
        if agent.phase is Phase.APPROACH and (not cams or cams[-1][0] != agent.record.attempts):
            q = agent._path(t)[0]
            cams.append((agent.record.attempts, (flange_pose(q) @ np.asarray(CAM.T_parent_cam))[:3, 3]))
    assert [a for a, _ in cams] == [1, 2, 3]
    assert cams[1][1][2] > cams[0][1][2] + 0.1  # the first retry from above
    assert np.sign(cams[2][1][0] - p[0]) == outward  # the second from the outer side


def test_a_fruit_out_of_reach_straight_ahead_is_approached_from_above():
    agent = _agent()
    p = np.array([0.205, 0.827, -0.081])  # low, at the edge of the workspace (rendered seed 0, apple 17)
    assert aim_camera(p, 0.42, np.asarray(CAM.T_parent_cam), VIEW_POSTURE) is None  # no straight view
    assert agent.assign(Target(1, p), 0.0, VIEW_POSTURE) is None
    q_view = agent._path.waypoints[-1]
    cam = (flange_pose(q_view) @ np.asarray(CAM.T_parent_cam))[:3, 3]
    assert cam[2] > p[2] + 0.1  # the camera looks down at it
    lip = flange_pose(q_view) @ agent.tool.T_flange_lip
    np.testing.assert_allclose(lip[:3, 2], agent.retry_views[0] / np.linalg.norm(agent.retry_views[0]), atol=1e-3)
    assert len(agent._plan) == 1  # one way in: every retry uses it


def test_agent_retries_a_missed_grasp_then_skips_it():
    agent = _agent(retries=1)
    agent.target = Target(5, np.array([0.05, 0.78, 0.1]))
    agent.record = PickRecord(5, 1, 0.0, attempts=1)
    q = aim_camera(agent.target.p_b, 0.42, np.asarray(CAM.T_parent_cam), VIEW_POSTURE)
    y = CAM.project(np.array([[0.0, 0.06, 0.3], [0.01, 0.05, 0.3], [-0.01, 0.05, 0.3]])).ravel()
    agent._begin_grasp(0.0, q, y)
    assert agent.phase is Phase.GRASP and agent._vacuum
    _follow(agent, 0.0, 8.0)  # never a seal: the move ends, the grasp is missed, a second attempt starts
    fails = [(e[3], e[4]) for e in agent.events if e[3] == "failed"]
    assert fails[0] == ("failed", "missed_grasp")
    events = [e[3] for e in agent.events]
    assert "approach" in events  # the retry went back to the view and approach
    assert events.count("search") == 1  # ... looked from farther once, where nothing showed either
    (rec,) = agent.records  # ... and with no camera frames there the fruit is skipped, the arm idle
    assert rec.attempts == 2 and rec.outcome == "skipped" and agent.phase is Phase.IDLE


def test_agent_time_budget_bounds_a_fruit():
    agent = _agent(apple_budget_s=1.0)
    agent.assign(Target(1, np.array([0.05, 0.78, 0.1])), 0.0, VIEW_POSTURE)
    _follow(agent, 0.0, 4.0)
    assert agent.records[0].reason == "time_budget" and agent.phase is Phase.IDLE


def test_agent_freezes_adaptation_outside_the_approach():
    agent = _agent()
    assert agent.ctrl.adapt is False
    agent._enter(Phase.APPROACH, 0.0)
    assert agent.ctrl.adapt is True
    agent._enter(Phase.GRASP, 0.1)
    assert agent.ctrl.adapt is False


def test_pick_config_checks_its_geometry():
    with pytest.raises(FieldError, match="view_distance"):
        PickConfig(view_distance=0.3, approach_depth_mm=320.0)


def test_a_sensor_asked_again_after_a_pause_resumes_its_frame_rate():
    """An idle arm's camera is not read for seconds; when the next approach asks again, frames come at the camera
    rate (not a burst catching up on the missed ones)."""
    from harvestvs.sim.config import SceneConfig
    from harvestvs.sim.scene import build_orchard
    from harvestvs.sim.sensors import FeatureSensor, SensorConfig

    orchard = build_orchard(SceneConfig(n_trees=1, apples_per_tree=1))
    data = orchard.make_data()
    sensor = FeatureSensor(orchard, 1, 0, SensorConfig(rate_hz=30.0), np.random.default_rng(0))
    assert sensor.update(data, 0.0) is not None
    times = [t for t in np.arange(5.0, 6.0, 1e-3) if sensor.update(data, float(t)) is not None]
    assert 29 <= len(times) <= 31
    assert np.min(np.diff(times)) > 0.03


def test_along_tool_stops_where_the_arm_cannot_follow():
    q = aim_camera(np.array([0.0, 0.78, 0.1]), 0.42, np.asarray(CAM.T_parent_cam), VIEW_POSTURE)
    assert q is not None
    assert along_tool(q, 2.0, SUCTION_CUP.T_flange_lip) is None  # 2 m is out of reach, and all of it was asked
    part = along_tool(q, 2.0, SUCTION_CUP.T_flange_lip, min_length=0.2)
    assert part is not None
    reached = np.linalg.norm(flange_pose(part[-1])[:3, 3] - flange_pose(q)[:3, 3])
    assert 0.2 <= reached < 1.5


def test_joint_path_through_waypoints_spends_time_by_length():
    a, b, c = np.zeros(6), np.full(6, 0.1), np.full(6, 1.1)
    direct = JointPath.plan(np.vstack([a, c]), 0.0, 2.0)
    via = JointPath.plan(np.vstack([a, b, c]), 0.0, 2.0)
    assert via.duration == pytest.approx(direct.duration)  # b lies on the way: no extra time
    np.testing.assert_allclose(via.knots, [0.0, 0.1 / 1.1, 1.0])
    ts = np.linspace(0.0, via.duration, 300)
    assert np.max(np.abs([via(t)[1] for t in ts])) <= 2.0 + 1e-9
    np.testing.assert_allclose(via(via.duration)[0], c)


# -- the uncalibrated harvest: taught grasp image, seal, search, hand-over -------------------------------------------
def test_the_grasp_image_is_a_point_on_the_flange_axis_at_the_approach_depth():
    """``grasp_image``: back-projected through the same camera, the image is on the flange's z axis, ``flange_z`` out,
    at the approach depth; through a camera believed 8 deg off, the point it means is centimetres beside the axis (why
    the harvest teaches it with the true camera)."""
    from harvestvs.harvest.agent import grasp_image

    cam = RGBDCamera(Intrinsics.d435i(), 1000.0, make_T(Rotation.from_euler("x", 4, degrees=True).as_matrix(),
                                                        np.array([0.0, -0.065, 0.025])))  # fmt: skip
    g = grasp_image(cam, 320.0)
    assert g.image[2] == pytest.approx(320.0)
    x_c = cam.back_project(g.image.reshape(1, 3))[0]
    T = np.asarray(cam.T_parent_cam)
    p_e = T[:3, :3] @ x_c + T[:3, 3]
    np.testing.assert_allclose(p_e[:2], 0.0, atol=1e-9)
    assert p_e[2] == pytest.approx(g.flange_z, abs=1e-9)
    wrong = RGBDCamera(Intrinsics.d435i(), 1000.0, make_T(Rotation.from_euler("x", 12, degrees=True).as_matrix(),
                                                          np.array([0.0, -0.065, 0.025])))  # fmt: skip
    x_w = cam.back_project(grasp_image(wrong, 320.0).image.reshape(1, 3))[
        0
    ]  # what the wrong belief aims the true camera at
    assert np.linalg.norm((T[:3, :3] @ x_w + T[:3, 3])[:2]) > 0.03


def test_a_seal_records_where_the_fruit_is_from_the_kinematics_alone():
    agent = _agent()
    agent.target = Target(5, np.array([0.05, 0.78, 0.1]))
    agent.record = PickRecord(5, 1, 0.0, attempts=1)
    q = aim_camera(agent.target.p_b, 0.42, np.asarray(CAM.T_parent_cam), VIEW_POSTURE)
    agent._enter(Phase.GRASP, 0.0, JointPath(np.vstack([q, q]), 0.0, 0.5))
    agent.step(ArmInput(0.01, q, np.zeros(6), None, True))  # the vacuum sensor reports a seal
    T = flange_pose(q) @ agent.tool.T_flange_lip
    np.testing.assert_allclose(agent.record.p_b_sealed, T[:3, 3] + agent.cfg.fruit_radius * T[:3, 2])
    assert agent.phase is Phase.PULL


def test_the_search_looks_from_farther_and_hands_over_a_fruit_in_the_other_half():
    """Not in view from the view pose: the arm looks from ``search_distance`` along the attempt's direction; seen there
    in its own half, the target moves to where that image puts it and the view is aimed again; seen in the other arm's
    half, the fruit is handed over and the arm goes idle; no search where the flange would be in the other half."""
    p = np.array([0.05, 0.78, 0.1])
    for mine in (None, lambda p: p[0] < 0.1):  # the other arm's half beyond x = 0.1 (the flange stays this side)
        agent = _agent(lost_s=0.2)
        agent.mine = mine
        assert agent.assign(Target(3, p), 0.0, VIEW_POSTURE) is None
        t = _follow(agent, 0.0, 4.0, until="search")
        assert [e[3] for e in agent.events].count("search") == 1
        q_far = agent._path.waypoints[-1]
        T_c = flange_pose(q_far) @ np.asarray(CAM.T_parent_cam)
        np.testing.assert_allclose(T_c[:3, 2], STRAIGHT, atol=2e-3)  # the first attempt's direction
        assert np.linalg.norm(T_c[:3, 3] - p) == pytest.approx(agent.cfg.search_distance, abs=2e-3)
        # the fruit shows 10 cm from where it was thought to be
        truth = p + np.array([0.10, 0.0, -0.03])
        x_c = np.linalg.inv(T_c) @ np.append(truth, 1.0)
        y = CAM.project(np.array([x_c[:3] + d for d in ([0, 0, 0], [0.01, 0, 0], [0, 0.01, 0])])).ravel()
        agent._aim_again(t, q_far, y)
        if mine is None:
            assert agent.phase is Phase.VIEW and np.linalg.norm(agent.target.p_b - truth) < 0.03
        else:
            (rec,) = agent.records
            assert rec.outcome == "handed_over" and agent.phase is Phase.IDLE
            assert np.linalg.norm(rec.p_b_found - truth) < 0.03
    agent = _agent(lost_s=0.2)
    agent.mine = lambda p: False  # every search pose's flange in the other half: no search
    assert agent.assign(Target(3, p), 0.0, VIEW_POSTURE) is None
    _follow(agent, 0.0, 4.0)
    assert "search" not in [e[3] for e in agent.events]


def test_an_arm_that_keeps_losing_its_fruit_restores_its_servo():
    """``SERVO_FAILURES`` approaches in a row lost from view: the servo's estimates go back to ``theta0`` (the
    identification to its prior), logged as ``servo_restored``; a failure of another kind starts the count again."""
    from harvestvs.harvest.agent import SERVO_FAILURES

    agent = _agent()
    ctrl = agent.ctrl
    start = [p.theta.copy() for p in ctrl._params()]
    for p in ctrl._params():
        p.packed[0] = p.packed[4] + 0.1 * p.packed[5]  # learnt something (wrong)
    ctrl.identifier.P *= 0.01

    def fail(t: float, reason: str) -> None:
        agent.target = Target(5, np.array([0.05, 0.78, 0.1]))
        agent.record = PickRecord(5, 1, 0.0, attempts=1)
        agent._fail(t, VIEW_POSTURE, reason)

    for k in range(SERVO_FAILURES - 1):
        fail(float(k), "lost_from_view")
    fail(10.0, "missed_grasp")  # another kind: the count starts again
    for k in range(SERVO_FAILURES - 1):
        fail(20.0 + k, "approach_not_converged")
    assert "servo_restored" not in [e[3] for e in agent.events]
    assert not np.allclose(ctrl.theta_k.theta, start[0])
    fail(30.0, "lost_from_view")
    assert [e[3] for e in agent.events].count("servo_restored") == 1
    for p, before in zip(ctrl._params(), start, strict=True):
        np.testing.assert_array_equal(p.theta, before)  # theta0: what it was built with
    np.testing.assert_array_equal(ctrl.identifier.P, ctrl.identifier._P0)
