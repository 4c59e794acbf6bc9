"""The twin behind the hardware interfaces: a simulated UR5 (:class:`SimArm`) and the two RealSense-like cameras
(:class:`TwinCameras`), so the drive loop, the safety layer and the recording tools run here as on a lab's arm.

:class:`SimArm` steps the orchard one control period per :meth:`SimArm.send`: the fruit's motion, the other arm's
hold, the stems. In ``velocity`` mode it stands in for a UR's ``speedJ``: an inner loop
``tau = g(q) + c(q, dq) + Kv (dq_r - dq)`` on the true dynamics. :meth:`SimArm.brake` holds the joints stiffly
where they are (the brakes).

:class:`TwinCameras` renders both cameras at ``rate_hz``, corrupts them like the stereo camera of
``sensor`` (depth noise and holes, colour noise), quantizes depth to the device's unit (:data:`DEPTH_UNIT_M`, a
D4xx's 1 mm, as its ``z16`` stream does) and delivers each capture ``latency_frames`` frame periods later; a frame
is lost with probability ``dropout``.
"""

from __future__ import annotations

from collections import deque

import mujoco
import numpy as np
from numpy.typing import NDArray

from harvestvs.hardware.interfaces import ArmMode, JointState
from harvestvs.perception.frames import FramePair, RGBDFrame
from harvestvs.sim.apples import StemBreaker
from harvestvs.sim.holding import ArmHolder
from harvestvs.sim.motions import FruitMotion
from harvestvs.sim.render import SensorRenderer
from harvestvs.sim.scene import Orchard
from harvestvs.sim.sensors import SensorConfig
from harvestvs.sim.stereo import stereo_frame
from harvestvs.transforms import Array

DEPTH_UNIT_M = 1e-3
"""Depth unit of the ``z16`` stream [m] (a D4xx's default)."""
VELOCITY_GAIN = np.array([60.0, 60.0, 40.0, 8.0, 8.0, 4.0])
"""The velocity mode's inner loop ``Kv`` [N m s/rad]."""


def quantize_depth(depth: np.ndarray, unit: float = DEPTH_UNIT_M) -> NDArray[np.float32]:
    """Depth [m] as a ``z16`` stream carries it: whole multiples of ``unit``, 0 (no depth) beyond 65535 units."""
    z = np.rint(np.asarray(depth, np.float64) / unit)
    z[(z > 65535) | ~np.isfinite(z)] = 0
    return (z.astype(np.uint16) * np.float32(unit)).astype(np.float32)


class SimArm:
    """Arm ``arm`` of the orchard behind :class:`~harvestvs.hardware.interfaces.Arm` (module docstring)."""

    def __init__(
        self,
        orchard: Orchard,
        data: mujoco.MjData,
        arm: int,
        motion: FruitMotion | None = None,
        mode: ArmMode = "torque",
    ) -> None:
        m = orchard.model
        names = orchard.arms[arm]
        self.orchard, self.data, self.arm, self.motion, self.mode = orchard, data, arm, motion, mode
        self.dt = float(m.opt.timestep)
        self.qadr = np.array([m.joint(j).qposadr[0] for j in names.joints])
        self.vadr = np.array([m.joint(j).dofadr[0] for j in names.joints])
        self.act = np.array([m.actuator(a).id for a in names.actuators])
        self.lim = m.actuator_ctrlrange[self.act, 1].copy()
        self.other = ArmHolder(orchard, 1 - arm)
        self.breaker = StemBreaker(orchard)
        self.brakes: ArmHolder | None = None
        if motion is not None:
            motion.apply(data, float(data.time))
        mujoco.mj_forward(m, data)

    def read(self) -> JointState:
        d = self.data
        return JointState(float(d.time), d.qpos[self.qadr].copy(), d.qvel[self.vadr].copy())

    def send(self, tau: Array, dq_r: Array) -> None:
        d, m = self.data, self.orchard.model
        if self.brakes is not None:
            self.brakes.apply(d)
        else:
            if self.mode == "velocity":
                tau = d.qfrc_bias[self.vadr] + VELOCITY_GAIN * (np.asarray(dq_r, float) - d.qvel[self.vadr])
            d.ctrl[self.act] = np.clip(np.asarray(tau, float), -self.lim, self.lim)
        self.other.apply(d)
        mujoco.mj_step(m, d)
        self.breaker.update(d)
        if self.motion is not None:
            self.motion.apply(d, float(d.time))

    def brake(self) -> None:
        if self.brakes is None:
            self.brakes = ArmHolder(self.orchard, self.arm, self.data.qpos[self.qadr].copy())

    def close(self) -> None:
        pass


class TwinCameras:
    """Both cameras of the twin as a :class:`~harvestvs.hardware.interfaces.CameraSource` (module docstring)."""

    def __init__(
        self, orchard: Orchard, data: mujoco.MjData, eih_camera: str, cfg: SensorConfig, rng: np.random.Generator
    ) -> None:
        self.data, self.cfg, self.rng = data, cfg, rng
        self.model = cfg.model
        self.names = (eih_camera, "fixed_cam")
        self.renderers: list[SensorRenderer] = []
        try:
            for name in self.names:
                self.renderers.append(SensorRenderer(orchard.model, name))
        except Exception:
            self.close()
            raise
        self.nominal: dict = {}
        """The twin's cameras report no intrinsics: the config's nominal calibration applies."""
        self.dropped = 0
        self.period = 1.0 / cfg.rate_hz
        self.latency = self.model.latency_frames * self.period
        self._next = float(data.time)
        self._count = 0
        self._queue: deque[FramePair] = deque()

    def _capture(self, t: float) -> FramePair:
        m = self.model
        frames: list[RGBDFrame] = []
        for r in self.renderers:
            f = stereo_frame(r.render(self.data), m.depth_noise, m.depth_holes, m.image_noise, self.rng)
            frames.append(RGBDFrame(f.rgb, quantize_depth(f.depth), None, t, f.camera))
        return FramePair(t, frames[0], frames[1], self._count)

    def poll(self, t: float) -> FramePair | None:
        if t + 1e-9 >= self._next:
            self._next += self.period
            self._count += 1
            if self.model.dropout > 0 and self.rng.random() < self.model.dropout:
                self.dropped += 1
            else:
                self._queue.append(self._capture(t))
        if self._queue and t + 1e-9 >= self._queue[0].t_capture + self.latency:
            return self._queue.popleft()
        return None

    def close(self) -> None:
        for r in self.renderers:
            r.close()
        self.renderers.clear()
