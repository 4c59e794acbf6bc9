"""Hold both arms where they are with gravity-compensated joint PD (for settling and idle arms).

tau = g(q) + c(q, dq) - Kp (q - q_ref) - Kd dq        (MuJoCo's qfrc_bias gives g + c)
"""

from __future__ import annotations

import mujoco
import numpy as np
from numba import njit

from harvestvs.sim.scene import Orchard
from harvestvs.transforms import Array

KP = np.array([400.0, 400.0, 300.0, 60.0, 60.0, 30.0])
KD = np.array([40.0, 40.0, 30.0, 4.0, 4.0, 2.0])


@njit(cache=True)
def _hold(qpos, qvel, qfrc_bias, ctrl, qadr, vadr, act, q_ref, kp, kd, lim):
    """``ctrl[act] = clip(qfrc_bias - kp (q - q_ref) - kd dq, -lim, lim)`` (in place)."""
    for j in range(qadr.shape[0]):
        v = vadr[j]
        tau = qfrc_bias[v] - kp[j] * (qpos[qadr[j]] - q_ref[j]) - kd[j] * qvel[v]
        ctrl[act[j]] = min(max(tau, -lim[j]), lim[j])


class ArmHolder:
    """Gravity-compensated PD for one arm about a fixed joint reference [rad]."""

    def __init__(self, orchard: Orchard, arm: int, q_ref: Array | None = None) -> None:
        m = orchard.model
        names = orchard.arms[arm]
        self.qadr = np.array([m.joint(j).qposadr[0] for j in names.joints])
        self.vadr = np.array([m.joint(j).dofadr[0] for j in names.joints])
        self.act = np.array([m.actuator(a).id for a in names.actuators])
        self.lim = np.ascontiguousarray(m.actuator_ctrlrange[self.act, 1])
        self.q_ref = np.ascontiguousarray(orchard.q0[arm] if q_ref is None else q_ref, dtype=float)
        self._data: mujoco.MjData | None = None
        self._args: tuple[Array, Array, Array, Array] | None = None

    def apply(self, data: mujoco.MjData) -> None:
        args = self._args
        if data is not self._data or args is None:  # the arrays of MjData, kept per data (its buffers never move)
            args = (data.qpos, data.qvel, data.qfrc_bias, data.ctrl)
            self._data, self._args = data, args
        qpos, qvel, bias, ctrl = args
        _hold(qpos, qvel, bias, ctrl, self.qadr, self.vadr, self.act, self.q_ref, KP, KD, self.lim)


def hold_arms(orchard: Orchard, data: mujoco.MjData, duration: float) -> None:
    """Step the simulation for ``duration`` [s] with both arms held at their initial pose."""
    holders = [ArmHolder(orchard, k) for k in range(2)]
    for _ in range(round(duration / orchard.model.opt.timestep)):
        for h in holders:
            h.apply(data)
        mujoco.mj_step(orchard.model, data)
