"""Benchmark rows for the controller's model pieces (issue: models): per-call medians [us]."""

from __future__ import annotations

import sys
from collections.abc import Iterator

import numpy as np

from run import median_time  # type: ignore[import-not-found]


def rows(quick: bool) -> Iterator[tuple[str, float, str, str]]:
    sys.path.insert(0, "tests")
    from harvestvs.robot.dynamics import DynamicsRegressor, pinocchio_models, pinocchio_regressor, theta_d_from
    from harvestvs.robot.fast import FastKinematics
    from harvestvs.robot.pinocchio_model import PinocchioKinematics
    from harvestvs.servo import parameterization as par
    from servo_fixtures import make_setup  # type: ignore[import-not-found]

    rng = np.random.default_rng(0)
    s = make_setup(rng)
    y, y_f = s.measure(s.q0, s.points(0.0, np.zeros(3)))
    th_k, th_m = par.theta_k_from(s.geom), par.theta_m_from(s.geom)
    th_d = theta_d_from()
    fk, Yd = FastKinematics(), DynamicsRegressor()
    q, dq, dqr, ddqr = s.q0, rng.normal(size=6), rng.normal(size=6), rng.normal(size=6)
    dyf = rng.normal(size=9)
    T, J = fk(q)
    arm = par.ArmState.from_jacobian(T, J)
    n = 500 if quick else 3000

    def step() -> None:
        T, J = fk(q)
        a = par.ArmState.from_jacobian(T, J)
        par.Q_matrix(a, y, y_f, th_k)
        par.J_times(a, y, y_f, th_m, dyf)
        Yd(q, dq, dqr, ddqr) @ th_d

    pk = PinocchioKinematics()
    models = pinocchio_models()
    tests = [
        ("model: flange pose + Jacobian (compiled)", lambda: fk(q)),
        ("model: flange pose + Jacobian (pinocchio, reference)", lambda: pk(q)),
        ("model: Q_hat from theta_k (9x6)", lambda: par.Q_matrix(arm, y, y_f, th_k)),
        ("model: J_hat dy_f from theta_m", lambda: par.J_times(arm, y, y_f, th_m, dyf)),
        ("model: Y_d(q, dq, dq_r, ddq_r) theta_d (compiled)", lambda: Yd(q, dq, dqr, ddqr) @ th_d),
        (
            "model: Y_d theta_d (pinocchio regressors, reference)",
            lambda: pinocchio_regressor(models, q, dq, dqr, ddqr) @ th_d,
        ),
        ("model: all of one control step", step),
    ]
    for name, fn in tests:
        fn()
        yield (name, 1e6 * median_time(fn, n), "us/call", "target: all <= 40 us" if "all" in name else "median")

    from harvestvs.harvest.reach import VIEW_POSTURE, cup_down
    from harvestvs.robot.tool import SUCTION_CUP

    def drop_pose() -> None:
        cup_down(np.array([0.1, 0.45, -0.1]), VIEW_POSTURE, SUCTION_CUP.T_flange_lip)

    drop_pose()
    yield ("reach: one cup-down drop pose (12 headings x IK starts)", 1e3 * median_time(drop_pose, 3 if quick else 10),
           "ms/call", "a harvest episode solves 2 x pick.drop_spots of them at the start")  # fmt: skip
