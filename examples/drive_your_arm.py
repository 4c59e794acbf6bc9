"""Drive your own arm with the hybrid controller: the control loop a lab writes, without MuJoCo.

    python examples/drive_your_arm.py [--duration S] [--seed N] [--controller hybrid|reference]

What a lab supplies, and what this script stands in for (replace the two classes marked STAND-IN):

- the arm: joint angles and rates at 1 kHz in, joint torques out (``YourArm``: a rigid UR5 integrated with
  pinocchio's forward dynamics, the same inertial model as the simulation's);
- the cameras: time-stamped frames of the target's three markers, ``y = (u, v, depth)`` per marker for the
  eye-in-hand and the fixed camera (``YourCameras``: a pinhole projection of an apple circling 5 cm at 0.2 Hz,
  with marker noise and a frame of latency at 30 Hz - what ``perception/`` makes of real RGB-D images);
- the nominal calibration it believes in: datasheet intrinsics, a CAD hand-eye and fixed-camera pose, the
  UR5's published inertial parameters (here: the truth perturbed by ``Uncertainty()``, as in the simulation).

Everything else is the library: the estimator between camera and controller (fruit filter, inter-frame prediction,
latency compensation), the desired spiral from the first measured image, the adaptive hybrid controller. The
script prints the true image error, which only a simulation knows, and whether MuJoCo was imported (never).
"""

from __future__ import annotations

import argparse
import sys
from collections import deque
from typing import Literal

import numpy as np
import pinocchio as pin

from harvestvs.camera import CameraSpec, Intrinsics, RGBDCamera
from harvestvs.estimation.estimator import EstimatorConfig
from harvestvs.estimation.factory import build_servo
from harvestvs.estimation.frames import Frame
from harvestvs.robot.kinematics import flange_pose
from harvestvs.robot.params import UR5
from harvestvs.robot.pinocchio_model import build_model
from harvestvs.servo.controller import ControllerConfig
from harvestvs.servo.estimates import Uncertainty, estimates_for, perturbed_calibration
from harvestvs.servo.trajectories import TabulatedTrajectory, spiral_from_image
from harvestvs.transforms import Array, inv_T, look_at, make_T, rot_x, rot_y, rot_z

DT = 1e-3
"""Control period [s] (1 kHz)."""
RATE_HZ, PIXEL_SIGMA, DEPTH_COEFF = 30.0, 0.2, 1.0
"""The cameras: frame rate [Hz], marker-centroid noise [px], stereo depth noise ``sigma_d = DEPTH_COEFF z^2``
[mm per m^2]; the estimator is tuned with the same numbers (a lab takes them from its camera's datasheet)."""
Q0 = np.array([1.2, -1.9, 1.7, -1.2, -1.57, 0.3])


class YourArm:
    """STAND-IN for the arm's driver: ``read()`` the joint state, ``send(tau)`` torques [N m] for the next period."""

    def __init__(self, q0: Array) -> None:
        self.model = build_model()
        self.data = self.model.createData()
        self.q, self.dq = np.asarray(q0, float).copy(), np.zeros(6)
        self._damping = np.asarray(UR5.damping)

    def read(self) -> tuple[Array, Array]:
        return self.q.copy(), self.dq.copy()

    def send(self, tau: Array) -> None:  # one period of the rigid arm (semi-implicit Euler)
        ddq = pin.aba(self.model, self.data, self.q, self.dq, np.asarray(tau) - self._damping * self.dq)
        self.dq = self.dq + DT * ddq
        self.q = self.q + DT * self.dq


class YourCameras:
    """STAND-IN for the two cameras and the detector: the frame that arrives at ``t`` (or None)."""

    def __init__(self, eih: RGBDCamera, fixed: RGBDCamera, markers: Array, rng: np.random.Generator) -> None:
        self.eih, self.fixed, self.markers, self.rng = eih, fixed, markers, rng
        self._queue: deque[tuple[float, Array, Array]] = deque()
        self._next = 0.0

    def fruit(self, t: float) -> Array:
        """The three markers [m, arm base frame] at ``t``: the apple circles 5 cm at 0.2 Hz."""
        w = 2 * np.pi * 0.2
        return self.markers + 0.05 * np.array([np.cos(w * t) - 1.0, 0.0, np.sin(w * t)])

    def look(self, t: float, q: Array, noisy: bool = True) -> tuple[Array, Array]:
        """What both cameras see now (9,) each: eye-in-hand through the flange pose, fixed in the base frame."""
        pts = self.fruit(t)
        T_cb = inv_T(flange_pose(q) @ self.eih.T_parent_cam)
        y = self.eih.project(pts @ T_cb[:3, :3].T + T_cb[:3, 3]).ravel()
        y_f = self.fixed.project_from_parent(pts).ravel()
        if noisy:
            for v in (y, y_f):
                v[0::3] += self.rng.normal(0, PIXEL_SIGMA, 3)
                v[1::3] += self.rng.normal(0, PIXEL_SIGMA, 3)
                v[2::3] += self.rng.normal(0, 1, 3) * DEPTH_COEFF * (v[2::3] / 1000.0) ** 2
        return y, y_f

    def poll(self, t: float, q: Array) -> Frame | None:
        """A frame every 1/30 s, delivered one frame period after its capture (a frame of latency)."""
        if t + 1e-9 >= self._next:
            self._next += 1.0 / RATE_HZ
            self._queue.append((t, *self.look(t, q)))
            if len(self._queue) > 1:
                tc, y, y_f = self._queue.popleft()
                return Frame(tc, t, y, y_f)
        return None


def the_truth(rng: np.random.Generator) -> tuple[RGBDCamera, RGBDCamera, Array]:
    """The true cameras (depth in mm) and the markers on a 4 cm apple 0.55 m in front of the eye-in-hand camera."""
    T_ec = make_T(rot_x(0.05) @ rot_y(-0.04) @ rot_z(0.1), np.array([0.0, -0.065, 0.025]))
    eih = RGBDCamera(Intrinsics(fu=612.0, fv=618.0, u0=318.0, v0=243.0), 1000.0, T_ec)
    T_bc = flange_pose(Q0) @ T_ec
    centre = T_bc[:3, :3] @ np.array([0.0, 0.0, 0.55]) + T_bc[:3, 3]
    eye = centre + np.array([0.3, -0.7, 0.25])
    fixed = RGBDCamera(Intrinsics(fu=605.0, fv=607.0, u0=322.0, v0=238.0), 1000.0, make_T(look_at(eye, centre), eye))
    n = T_bc[:3, 3] - centre
    n /= np.linalg.norm(n)
    e1 = np.cross(n, [0.0, 0.0, 1.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    az = np.deg2rad([90.0, 210.0, 330.0]) + rng.uniform(-0.2, 0.2)
    markers = centre + np.array([0.04 * (0.707 * n + 0.707 * (np.cos(a) * e1 + np.sin(a) * e2)) for a in az])
    return eih, fixed, markers


def run(duration: float = 10.0, seed: int = 0, controller: str = "hybrid") -> dict[str, float]:
    """The loop; returns the true image error [px] (RMS after 3 s, and the last second's) and the peak torque."""
    rng = np.random.default_rng(seed)
    eih, fixed, markers = the_truth(rng)
    arm, cams = YourArm(Q0), YourCameras(eih, fixed, markers, rng)
    # what the lab believes (never the truth): nominal cameras and arm, and how far off they may be
    unc = Uncertainty()
    cal = perturbed_calibration(eih, fixed, rng, unc=unc)
    camera = CameraSpec(RATE_HZ, PIXEL_SIGMA, DEPTH_COEFF, latency_s=1 / RATE_HZ)  # from the camera's datasheet
    kind: Literal["hybrid", "reference"] = "reference" if controller == "reference" else "hybrid"
    ctrl, estimator = build_servo(
        kind, cal, estimates_for(cal, unc, rng), camera, ControllerConfig(dt=DT), EstimatorConfig()
    )
    # the desired image: the paper's spiral from the first measured image, through the *estimated* camera
    y0, _ = cams.look(0.0, arm.q)
    desired = TabulatedTrajectory.sample(spiral_from_image(cal.eih, y0, 30.0, 4.0, 550.0, 300.0, 12.0), DT, duration)
    errors, torques, dy_hat = [], [], None
    for k in range(round(duration / DT)):
        t = k * DT
        q, dq = arm.read()
        obs = estimator.update(t, q, dq, cams.poll(t, q), dy_hat)
        ref = desired(t)
        cmd = ctrl.step(obs, ref)
        arm.send(cmd.tau)
        dy_hat = cmd.diag.dy_hat
        if not np.all(np.isfinite(arm.q)):
            break
        y_true, _ = cams.look(t, q, noisy=False)  # only a simulation can do this
        errors.append(np.sqrt(np.mean(np.sum((y_true - ref.y).reshape(3, 3)[:, :2] ** 2, axis=1))))
        torques.append(np.abs(cmd.tau).max())
    e = np.asarray(errors)
    n_s = round(1.0 / DT)
    return {
        "rms_px": float(np.sqrt(np.mean(e[3 * n_s :] ** 2))) if len(e) > 3 * n_s else float("nan"),
        "last_second_px": float(np.sqrt(np.mean(e[-n_s:] ** 2))),
        "peak_torque_nm": float(max(torques)),
        "steps": float(len(e)),
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--duration", type=float, default=10.0, help="seconds of control (default 10)")
    p.add_argument("--seed", type=int, default=0, help="the nominal calibration's error and the noise")
    p.add_argument("--controller", choices=("hybrid", "reference"), default="hybrid")
    a = p.parse_args()
    if a.duration < 4.0:
        p.error("--duration must be at least 4 s (the error is measured after 3 s)")
    r = run(a.duration, a.seed, a.controller)
    print(f"{a.controller}: true image error {r['rms_px']:.2f} px RMS after 3 s, {r['last_second_px']:.2f} px in the "
          f"last second, peak torque {r['peak_torque_nm']:.1f} N m, {r['steps']:.0f} steps")  # fmt: skip
    print(f"MuJoCo imported: {'yes' if 'mujoco' in sys.modules else 'no'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
