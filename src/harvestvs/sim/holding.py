"""Hold both arms where they are with gravity-compensated joint PD (for settling and idle arms).

tau = g(q) + c(q, dq) - Kp (q - q_ref) - Kd dq        (MuJoCo's qfrc_bias gives g + c)
"""

from __future__ import annotations

import mujoco
import numpy as np

from harvestvs.sim.scene import Orchard
from harvestvs.transforms import Array

KP = np.array([400.0, 400.0, 300.0, 60.0, 60.0, 30.0])
KD = np.array([40.0, 40.0, 30.0, 4.0, 4.0, 2.0])


class ArmHolder:
    """Gravity-compensated PD for one arm about a fixed joint reference [rad]."""

    def __init__(self, orchard: Orchard, arm: int, q_ref: Array | None = None) -> None:
        m = orchard.model
        names = orchard.arms[arm]
        self.qadr = np.array([m.joint(j).qposadr[0] for j in names.joints])
        self.vadr = np.array([m.joint(j).dofadr[0] for j in names.joints])
        self.act = np.array([m.actuator(a).id for a in names.actuators])
        self.lim = m.actuator_ctrlrange[self.act, 1]
        self.q_ref = np.asarray(orchard.q0[arm] if q_ref is None else q_ref, dtype=float)

    def apply(self, data: mujoco.MjData) -> None:
        q, dq = data.qpos[self.qadr], data.qvel[self.vadr]
        tau = data.qfrc_bias[self.vadr] - KP * (q - self.q_ref) - KD * dq
        data.ctrl[self.act] = np.clip(tau, -self.lim, self.lim)


def hold_arms(orchard: Orchard, data: mujoco.MjData, duration: float) -> None:
    """Step the simulation for ``duration`` [s] with both arms held at their initial pose."""
    holders = [ArmHolder(orchard, k) for k in range(2)]
    for _ in range(round(duration / orchard.model.opt.timestep)):
        for h in holders:
            h.apply(data)
        mujoco.mj_step(orchard.model, data)
