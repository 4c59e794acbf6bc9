"""Quaternion helpers against rotation matrices: the product of quaternions is the product of rotations."""

from __future__ import annotations

import mujoco
import numpy as np

from harvestvs.transforms import quat_from_R, quat_mul, rot_x, rot_z


def _R(q):
    out = np.zeros(9)
    mujoco.mju_quat2Mat(out, np.asarray(q, float))
    return out.reshape(3, 3)


def test_quat_mul_is_the_rotation_product_and_broadcasts():
    rng = np.random.default_rng(0)
    qs = [quat_from_R(rot_z(a) @ rot_x(b)) for a, b in rng.uniform(-np.pi, np.pi, (8, 2))]
    for qa, qb in zip(qs[:4], qs[4:], strict=True):
        np.testing.assert_allclose(_R(quat_mul(qa, qb)), _R(qa) @ _R(qb), atol=1e-12)
        ref = np.zeros(4)
        mujoco.mju_mulQuat(ref, qa, qb)
        np.testing.assert_allclose(quat_mul(qa, qb), ref, atol=1e-15)
    stack = quat_mul(qs[0], np.array(qs[1:]))  # one quaternion times a stack (the bin store's stand-ins)
    assert stack.shape == (7, 4)
    np.testing.assert_allclose(stack[2], quat_mul(qs[0], qs[3]), atol=0)
